//! `learner eval` end to end through the built binary: a tiny `none` run is trained, resumed,
//! and evaluated with the Table 1 protocol (2 trials per group instead of 20, to stay short).

use std::path::Path;
use std::process::Command;

const TINY: &str = r#"
task = "l-a2"
method = "none"
seed = 4
total_steps = 150
checkpoint_every = 0

[sac]
hidden = [16, 16]
batch_size = 16
learning_starts = 50
buffer_capacity = 1000
cuda = false
"#;

fn learner(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(args)
        .output()
        .expect("running the learner binary");
    assert!(
        out.status.success(),
        "learner {args:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The rows of the four groups: (success rate, avg steps or None, trials).
fn group_rows(md: &str) -> Vec<(f64, Option<f64>, u32)> {
    md.lines()
        .filter(|l| {
            ["| 1 |", "| 2 |", "| 3 |", "| 4 |"]
                .iter()
                .any(|p| l.starts_with(p))
        })
        .map(|l| {
            let cells: Vec<&str> = l.split('|').map(str::trim).collect();
            // cells: "", group, distance, pitch, trials, rate, steps, collisions, ""
            let trials = cells[4].parse().unwrap();
            let rate = cells[5].parse().unwrap();
            let steps = cells[6].parse().ok();
            (rate, steps, trials)
        })
        .collect()
}

#[test]
fn tiny_run_trains_resumes_and_evaluates_four_groups() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("learner.toml");
    std::fs::write(&cfg, TINY).unwrap();
    let run = dir.path().join("run");
    let run_s = run.to_str().unwrap();
    let cfg_s = cfg.to_str().unwrap();
    learner(&[
        "train",
        "--config",
        cfg_s,
        "--out",
        run_s,
        "--quiet",
        "--threads",
        "1",
    ]);
    // The final checkpoint is most likely mid-episode; resuming must start a new episode
    // (the environment's snapshot holds Algorithm 1's state, not the simulator's).
    learner(&[
        "train",
        "--config",
        cfg_s,
        "--out",
        run_s,
        "--quiet",
        "--threads",
        "1",
        "--resume",
        "--steps",
        "180",
    ]);
    let stdout = learner(&[
        "eval",
        "--run",
        run_s,
        "--episodes-per-group",
        "2",
        "--threads",
        "1",
    ]);
    let md = std::fs::read_to_string(Path::new(run_s).join("eval.md")).unwrap();
    assert!(stdout.contains(&md), "the table is printed as written");
    assert!(md.contains("l-a2 / none / seed 4"), "{md}");
    assert!(
        md.contains("(180 training steps)"),
        "newest checkpoint: {md}"
    );
    let rows = group_rows(&md);
    assert_eq!(rows.len(), 4, "{md}");
    for (rate, steps, trials) in &rows {
        assert_eq!(*trials, 2);
        assert!((0.0..=1.0).contains(rate), "{md}");
        assert_eq!(
            steps.is_some(),
            *rate > 0.0,
            "avg steps only of successes: {md}"
        );
    }
    // l-a2 starts 25-45 mm, 10-30 deg: split at the paper's 30 mm and 20 deg.
    assert!(md.contains("| 1 | 25-30 | 10-20 |"), "{md}");
    assert!(md.contains("| 4 | 30-45 | 20-30 |"), "{md}");

    // Custom output path, written atomically (no temp file left behind).
    let other = dir.path().join("table.md");
    learner(&[
        "eval",
        "--run",
        run_s,
        "--episodes-per-group",
        "1",
        "--out",
        other.to_str().unwrap(),
        "--threads",
        "1",
    ]);
    assert_eq!(
        group_rows(&std::fs::read_to_string(&other).unwrap()).len(),
        4
    );
    assert!(!dir.path().join(".table.md.tmp").exists());
}

#[test]
fn eval_without_checkpoint_names_the_directory() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("config.toml"), TINY).unwrap();
    std::fs::write(dir.path().join("controller.toml"), "").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(["eval", "--run", dir.path().to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("checkpoints"), "{err}");
}
