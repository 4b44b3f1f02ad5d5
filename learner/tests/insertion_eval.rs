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

/// `learner <args>`, which must succeed.
fn learner_ok(args: &[&str]) -> std::process::Output {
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
    out
}

/// `learner <args>`, which must succeed; its stdout.
fn learner(args: &[&str]) -> String {
    String::from_utf8_lossy(&learner_ok(args).stdout).into_owned()
}

/// `learner <args>`, which must succeed; its stderr.
fn learner_stderr(args: &[&str]) -> String {
    String::from_utf8_lossy(&learner_ok(args).stderr).into_owned()
}

/// `learner <args>`, which must fail; its stderr.
fn learner_fails(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(args)
        .output()
        .expect("running the learner binary");
    assert!(!out.status.success(), "learner {args:?} succeeded");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// `learner train --config <config> --out <run> --quiet --threads 1` and `extra`, which must
/// succeed.
fn train_ok(config: &Path, run: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec![
        "train",
        "--config",
        config.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
        "--quiet",
        "--threads",
        "1",
    ];
    args.extend_from_slice(extra);
    learner_ok(&args)
}

/// [`train_ok`]'s stdout.
fn train(config: &Path, run: &Path, extra: &[&str]) -> String {
    String::from_utf8_lossy(&train_ok(config, run, extra).stdout).into_owned()
}

/// `learner eval --run <run> --episodes-per-group 2 --threads 1 --out <out>` and `extra`; its
/// stdout.
fn eval_two_per_group(run: &Path, out: &Path, extra: &[&str]) -> String {
    let mut args = vec![
        "eval",
        "--run",
        run.to_str().unwrap(),
        "--episodes-per-group",
        "2",
        "--threads",
        "1",
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    learner(&args)
}

/// Trains a `TINY` run of `steps` steps into `<dir>/run` and returns that directory.
fn train_tiny(dir: &Path, steps: &str) -> std::path::PathBuf {
    let cfg = dir.join("learner.toml");
    std::fs::write(&cfg, TINY).unwrap();
    let run = dir.join("run");
    train(&cfg, &run, &["--steps", steps]);
    run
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

/// Removes the lines of `keys` (`max_subgoal_rotation_deg`, `after_steps`) from a run's
/// config.toml, as one written before the keys existed.
fn drop_keys(config: &Path, keys: &[&str]) {
    let legacy: String = std::fs::read_to_string(config)
        .unwrap()
        .lines()
        .filter(|l| !keys.iter().any(|k| l.starts_with(k)))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(config, legacy).unwrap();
}

/// `learner train --resume --config <run>/config.toml` (how `learner serve` resumes) reads the
/// run's own config as a run's: one from before the bound on the subgoal's rotation and the
/// stall retreat existed goes on without either, while a new run takes the default 5 deg and
/// the default retreat after 20 stalled steps.
#[test]
fn resuming_a_run_from_before_the_rotation_bound_keeps_it_unbounded() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("learner.toml");
    std::fs::write(&cfg, TINY).unwrap();
    let run = dir.path().join("run");
    train(&cfg, &run, &["--steps", "60"]);
    let config = run.join("config.toml");
    let line = |text: &str, key: &str| text.lines().find(|l| l.starts_with(key)).map(str::to_owned);
    let written = std::fs::read_to_string(&config).unwrap();
    assert_eq!(
        line(&written, "max_subgoal_rotation_deg").as_deref(),
        Some("max_subgoal_rotation_deg = 5.0")
    );
    assert_eq!(
        line(&written, "after_steps").as_deref(),
        Some("after_steps = 20")
    );
    assert_eq!(
        line(&written, "in_training").as_deref(),
        Some("in_training = false")
    );
    drop_keys(
        &config,
        &["max_subgoal_rotation_deg", "after_steps", "in_training"],
    );
    train(&config, &run, &["--resume", "--steps", "90"]);
    let resumed = std::fs::read_to_string(&config).unwrap();
    assert_eq!(
        line(&resumed, "max_subgoal_rotation_deg").as_deref(),
        Some("max_subgoal_rotation_deg = 0.0"),
        "{resumed}"
    );
    assert_eq!(
        line(&resumed, "after_steps").as_deref(),
        Some("after_steps = 0"),
        "{resumed}"
    );
    // A run from before `in_training` existed had its retreat in training.
    assert_eq!(
        line(&resumed, "in_training").as_deref(),
        Some("in_training = true"),
        "{resumed}"
    );
}

/// A `TINY` run whose retreat fires on any step in contact (after 1 step, no progress asked for,
/// no height condition), in training or not; its run directory and what train printed to stderr.
fn train_with_eager_retreat(dir: &Path, in_training: bool) -> (std::path::PathBuf, String) {
    let cfg = dir.join(format!("eager-{in_training}.toml"));
    let retreat = format!(
        "\n[retreat]\nafter_steps = 1\nwindow_steps = 1\nprogress_mm = 100.0\n\
         min_height_mm = -1000.0\nforce_n = 0.0\nin_training = {in_training}\n"
    );
    std::fs::write(&cfg, format!("{TINY}{retreat}")).unwrap();
    let run = dir.join(format!("run-{in_training}"));
    let stderr = String::from_utf8_lossy(&train_ok(&cfg, &run, &[]).stderr).into_owned();
    (run, stderr)
}

/// The `retreats` column of a run's episodes.csv.
fn training_retreats(run: &Path) -> Vec<u32> {
    let mut reader = csv::Reader::from_path(run.join("episodes.csv")).unwrap();
    let column = reader
        .headers()
        .unwrap()
        .iter()
        .position(|c| c == "retreats")
        .unwrap();
    reader
        .records()
        .map(|r| r.unwrap()[column].parse().unwrap())
        .collect()
}

/// `retreat.in_training = false` (the default): the same training retreats in its episodes with
/// `true` and never without it, while `learner eval` of either run backs stalls off, and the
/// table says the run trained without it.
#[test]
fn the_retreat_can_be_left_to_evaluation() {
    let dir = tempfile::tempdir().unwrap();
    let (with, with_said) = train_with_eager_retreat(dir.path(), true);
    let (without, without_said) = train_with_eager_retreat(dir.path(), false);
    assert!(
        with_said.contains("stall retreat: after 1 stalled steps, in training and `learner eval`"),
        "{with_said}"
    );
    assert!(
        without_said.contains("stall retreat: after 1 stalled steps in `learner eval` only"),
        "{without_said}"
    );
    let trained_with = training_retreats(&with);
    assert!(
        trained_with.iter().sum::<u32>() > 0,
        "the eager retreat fires in training: {trained_with:?}"
    );
    let trained_without = training_retreats(&without);
    assert!(!trained_without.is_empty());
    assert!(
        trained_without.iter().all(|&n| n == 0),
        "{trained_without:?}"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(without.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["stall_retreats"]["retreats"].as_u64(), Some(0));
    let config = std::fs::read_to_string(without.join("config.toml")).unwrap();
    assert!(
        config.contains("after_steps = 1") && config.contains("in_training = false"),
        "{config}"
    );

    let retreats_per_group = |md: &str| -> u32 {
        let line = md
            .lines()
            .find(|l| l.starts_with("Stall retreats per group"))
            .unwrap_or_else(|| panic!("no retreats line: {md}"));
        line.trim_end_matches('.')
            .rsplit(':')
            .next()
            .unwrap()
            .split('/')
            .map(|n| n.trim().parse::<u32>().unwrap())
            .sum()
    };
    // Each run's evaluation names the retreat (and, for the run without it in training, that)
    // and backs stalls off.
    for (run, name, note) in [
        (
            &without,
            "without.md",
            "; stall retreat: after 1 stalled steps (trained with none).",
        ),
        (&with, "with.md", "; stall retreat: after 1 stalled steps."),
    ] {
        let out = dir.path().join(name);
        eval_two_per_group(run, &out, &["--checkpoint", "last"]);
        let md = std::fs::read_to_string(out).unwrap();
        assert!(md.contains(note), "{md}");
        assert!(retreats_per_group(&md) > 0, "{md}");
    }
}

#[test]
fn tiny_run_trains_resumes_and_evaluates_four_groups() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("learner.toml");
    std::fs::write(&cfg, TINY).unwrap();
    let run = dir.path().join("run");
    let run_s = run.to_str().unwrap();
    train(&cfg, &run, &[]);
    // The final checkpoint is most likely mid-episode; resuming must start a new episode
    // (the environment's snapshot holds Algorithm 1's state, not the simulator's).
    train(&cfg, &run, &["--resume", "--steps", "180"]);
    let stdout = learner(&[
        "eval",
        "--run",
        run_s,
        "--episodes-per-group",
        "2",
        "--threads",
        "1",
        "--checkpoint",
        "last",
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

    // Every episode names the start-pose group it started in, and the summary counts them.
    let csv = std::fs::read_to_string(run.join("episodes.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let column = header.iter().position(|c| *c == "start_group").unwrap();
    let groups: Vec<u32> = lines
        .map(|l| l.split(',').nth(column).unwrap().parse().unwrap())
        .collect();
    assert!(
        !groups.is_empty() && groups.iter().all(|g| (1..=4).contains(g)),
        "{groups:?}"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    let by_group = summary["training_by_start_group"].as_array().unwrap();
    for (g, entry) in by_group.iter().enumerate() {
        let logged = groups.iter().filter(|&&x| x == g as u32 + 1).count() as u64;
        assert_eq!(entry["episodes"].as_u64(), Some(logged), "{entry}");
    }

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

/// Once 20 episodes are logged, and until a validation check runs, the run keeps its best policy
/// by training success under `best/`;
/// `learner eval` evaluates it by default and the end of training with `--checkpoint last`.
#[test]
fn the_best_checkpoint_is_kept_and_evaluated_by_default() {
    let dir = tempfile::tempdir().unwrap();
    // `none` on l-a2 collides within a few steps: 400 steps are more than 20 episodes. Default
    // validation checks wait for a training window of 50 %, which this run never reaches, so its
    // best stays the best training window's.
    let run = train_tiny(dir.path(), "400");
    let run_s = run.to_str().unwrap();
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    assert_eq!(
        summary["best_chosen_by"], "training_success_rate_20",
        "{summary}"
    );
    assert_eq!(summary["validation_checks"].as_u64(), Some(0), "{summary}");
    let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(
        config.contains("[validation]\nepisodes = 20"),
        "on by default: {config}"
    );
    let best_step = summary["best_step"].as_u64().expect("a best checkpoint");
    assert!(best_step <= 400, "{summary}");
    let best_dirs: Vec<_> = std::fs::read_dir(run.join("best"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert_eq!(best_dirs, vec![format!("step-{best_step:012}")]);
    // The best checkpoint was written right after the episode that set the rate: its step is
    // an episode's end step, and no earlier full window had a higher rate.
    let csv = std::fs::read_to_string(run.join("episodes.csv")).unwrap();
    let rows: Vec<(u64, u64, f64)> = csv
        .lines()
        .skip(1)
        .map(|l| {
            let c: Vec<&str> = l.split(',').collect();
            (
                c[0].parse().unwrap(),
                c[1].parse().unwrap(),
                c[7].parse().unwrap(),
            )
        })
        .collect();
    assert!(rows.len() >= 20, "{} episodes", rows.len());
    let best_rate = summary["best_success_rate_20"].as_f64().unwrap();
    let at_best = rows
        .iter()
        .find(|r| r.1 == best_step)
        .expect("an episode end");
    assert!(
        at_best.0 >= 20 && at_best.2 == best_rate,
        "{at_best:?} {summary}"
    );
    assert!(rows.iter().filter(|r| r.0 >= 20).all(|r| r.2 <= best_rate));

    let md = learner(&[
        "eval",
        "--run",
        run_s,
        "--episodes-per-group",
        "1",
        "--threads",
        "1",
    ]);
    assert!(
        md.contains(&format!(
            "({best_step} training steps, the best training success rate)"
        )),
        "{md}"
    );
    let md = learner(&[
        "eval",
        "--run",
        run_s,
        "--episodes-per-group",
        "1",
        "--threads",
        "1",
        "--checkpoint",
        "last",
    ]);
    assert!(md.contains("(400 training steps)"), "{md}");
}

/// Before 20 episodes there is no best policy: the default evaluates the last checkpoint, and
/// asking for the best is refused with the way out.
#[test]
fn without_a_best_checkpoint_eval_takes_the_last() {
    let dir = tempfile::tempdir().unwrap();
    let run = train_tiny(dir.path(), "20");
    let run_s = run.to_str().unwrap();
    assert!(!run.join("best").exists());
    let md = learner(&[
        "eval",
        "--run",
        run_s,
        "--episodes-per-group",
        "1",
        "--threads",
        "1",
    ]);
    assert!(md.contains("(20 training steps)"), "{md}");
    let err = learner_fails(&["eval", "--run", run_s, "--checkpoint", "best"]);
    assert!(
        err.contains("no best checkpoint") && err.contains("--checkpoint last"),
        "{err}"
    );
}

#[test]
fn eval_without_checkpoint_names_the_directory() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("config.toml"), TINY).unwrap();
    std::fs::write(dir.path().join("controller.toml"), "").unwrap();
    let err = learner_fails(&["eval", "--run", dir.path().to_str().unwrap()]);
    assert!(err.contains("checkpoints"), "{err}");
}

/// The columns of `episodes.csv` but the wall clock, which differs between two runs.
fn episodes_without_wall_time(run: &Path) -> Vec<String> {
    let csv = std::fs::read_to_string(run.join("episodes.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let wall = header.iter().position(|c| *c == "wall_s").unwrap();
    lines
        .map(|l| {
            let mut c: Vec<&str> = l.split(',').collect();
            c.remove(wall);
            c.join(",")
        })
        .collect()
}

/// With `[validation]` the best checkpoint is chosen by validation checks on a simulator of their
/// own: the training episodes are those of the same run without validation, the checks are
/// logged in `validation.csv` at the configured spacing, the best is the first check's policy
/// (a `none` run never inserts, so no later check beats it), `learner eval` says how it was
/// chosen, and a resume drops the checks of the steps it rolled back. The checks draw stochastic
/// actions, from a noise stream of their own: training's draws are left alone.
#[test]
fn validation_chooses_the_best_checkpoint_without_changing_training() {
    let dir = tempfile::tempdir().unwrap();
    let plain = train_tiny(dir.path(), "400");
    let validated_cfg = dir.path().join("validated.toml");
    std::fs::write(
        &validated_cfg,
        format!(
            "{TINY}\n[validation]\nepisodes = 4\nmin_training_success = 0.0\nevery_episodes = 5\npolicy = \"stochastic\"\n"
        ),
    )
    .unwrap();
    let run = dir.path().join("validated");
    let stdout = train(&validated_cfg, &run, &["--steps", "400"]);
    assert!(stdout.contains("in validation at step"), "{stdout}");
    assert_eq!(
        episodes_without_wall_time(&run),
        episodes_without_wall_time(&plain),
        "validation changed the training episodes"
    );

    let checks = std::fs::read_to_string(run.join("validation.csv")).unwrap();
    let rows: Vec<Vec<String>> = checks
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(str::to_owned).collect())
        .collect();
    assert!(rows.len() >= 3, "{checks}");
    let episodes: Vec<u64> = rows.iter().map(|r| r[0].parse().unwrap()).collect();
    assert_eq!(
        episodes[0], 20,
        "first check after the first full window: {checks}"
    );
    assert!(episodes.windows(2).all(|w| w[1] - w[0] >= 5), "{checks}");
    for r in &rows {
        assert_eq!(r[3], "4", "4 trials per check: {checks}");
        let groups: u32 = (6..10).map(|i| r[i].parse::<u32>().unwrap()).sum();
        assert_eq!(groups.to_string(), r[4], "group successes add up: {checks}");
    }
    let best_flags: Vec<&str> = rows.iter().map(|r| r[12].as_str()).collect();
    assert_eq!(best_flags[0], "true", "{checks}");
    assert!(best_flags[1..].iter().all(|b| *b == "false"), "{checks}");

    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["best_chosen_by"], "validation", "{summary}");
    let best_step = summary["best_step"].as_u64().unwrap();
    assert_eq!(best_step.to_string(), rows[0][1], "{summary} {checks}");
    assert_eq!(
        summary["validation_checks"].as_u64(),
        Some(rows.len() as u64)
    );
    let md = learner(&[
        "eval",
        "--run",
        run.to_str().unwrap(),
        "--episodes-per-group",
        "1",
        "--threads",
        "1",
    ]);
    assert!(
        md.contains(&format!(
            "({best_step} training steps, the best validation success rate)"
        )),
        "{md}"
    );

    // A check logged after the checkpoint a resume starts from is dropped.
    let mut edited = checks.clone();
    edited.push_str("999,999999,1.0,4,4,1.0,1,1,1,1,0,0.1,true\n");
    std::fs::write(run.join("validation.csv"), edited).unwrap();
    train(&validated_cfg, &run, &["--resume", "--steps", "450"]);
    let resumed = std::fs::read_to_string(run.join("validation.csv")).unwrap();
    assert!(!resumed.contains("999,999999"), "{resumed}");
    assert!(resumed.starts_with(&checks), "{resumed}");
}

/// `--policy stochastic` draws the actions, seeded by each trial: the same seed gives the same
/// table, and the report names the policy.
#[test]
fn a_stochastic_evaluation_is_reproducible_and_named() {
    let dir = tempfile::tempdir().unwrap();
    let run = train_tiny(dir.path(), "150");
    let eval = |out: &str| {
        let out = dir.path().join(out);
        eval_two_per_group(&run, &out, &["--policy", "stochastic"]);
        std::fs::read_to_string(out).unwrap()
    };
    let (first, second) = (eval("a.md"), eval("b.md"));
    assert!(first.contains("; stochastic policy, 2 trials"), "{first}");
    assert_eq!(group_rows(&first), group_rows(&second));
    assert_eq!(
        first.replace("b.md", "a.md"),
        second.replace("b.md", "a.md")
    );
}

/// `--trace` writes every trial step by step: a reset row and one row per step, the end on the
/// last row only, and the ends agree with the table's successes, collisions and steps.
#[test]
fn a_trace_has_every_step_of_every_trial_and_agrees_with_the_table() {
    let dir = tempfile::tempdir().unwrap();
    let run = train_tiny(dir.path(), "150");
    let (md_path, trace_path) = (dir.path().join("t.md"), dir.path().join("trace.csv"));
    let stdout = eval_two_per_group(&run, &md_path, &["--trace", trace_path.to_str().unwrap()]);
    assert!(stdout.contains("trace ("), "{stdout}");
    // The plot next to it: a complete PNG of the three panels.
    let png = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(dir.path().join("trace.png")).unwrap(),
    ));
    let info = png.read_info().unwrap();
    assert_eq!((info.info().width, info.info().height), (1000, 1100));
    let md = std::fs::read_to_string(&md_path).unwrap();
    let mut reader = csv::Reader::from_path(&trace_path).unwrap();
    let header: Vec<String> = reader
        .headers()
        .unwrap()
        .iter()
        .map(str::to_owned)
        .collect();
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let (group, trial, step, end) = (col("group"), col("trial"), col("step"), col("end"));
    let (goal_mm, kp_pos, s_rz) = (col("goal_mm"), col("kp_pos"), col("s_rz"));
    let rows: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();

    // (group, trial) -> (last step, end)
    let mut trials: Vec<((u32, u32), (u32, String))> = Vec::new();
    for r in &rows {
        let key: (u32, u32) = (r[group].parse().unwrap(), r[trial].parse().unwrap());
        let s: u32 = r[step].parse().unwrap();
        let goal: f64 = r[goal_mm].parse().unwrap();
        assert!(goal.is_finite() && goal >= 0.0, "{r:?}");
        if s == 0 {
            assert!(
                trials.last().is_none_or(|(_, (_, e))| !e.is_empty()),
                "the previous trial ended: {r:?}"
            );
            assert!(
                r[kp_pos].is_empty() && r[end].is_empty(),
                "no action at the reset: {r:?}"
            );
            trials.push((key, (0, String::new())));
            continue;
        }
        let (k, (last, e)) = trials.last_mut().expect("a reset row first");
        assert_eq!(*k, key, "rows of one trial stay together");
        assert!(e.is_empty(), "no row after a trial's end: {r:?}");
        assert_eq!(s, *last + 1, "steps are consecutive");
        for c in [kp_pos, s_rz] {
            let a: f64 = r[c].parse().unwrap();
            assert!((-1.0..=1.0).contains(&a), "{r:?}");
        }
        *last = s;
        *e = r[end].to_owned();
    }
    assert_eq!(trials.len(), 8, "2 trials in each of 4 groups");
    for (g, (rate, mean_steps, n)) in group_rows(&md).into_iter().enumerate() {
        let mine: Vec<&(u32, String)> = trials
            .iter()
            .filter(|((tg, _), _)| *tg == g as u32 + 1)
            .map(|(_, v)| v)
            .collect();
        assert_eq!(mine.len() as u32, n);
        let successes: Vec<u32> = mine
            .iter()
            .filter(|(_, e)| e == "success")
            .map(|(s, _)| *s)
            .collect();
        assert_eq!(
            successes.len() as f64 / f64::from(n),
            rate,
            "group {}: {md}",
            g + 1
        );
        if let Some(m) = mean_steps {
            let mine = successes.iter().sum::<u32>() as f64 / successes.len() as f64;
            assert!((mine - m).abs() < 0.051, "group {}: {mine} vs {m}", g + 1);
        }
        for (_, e) in &mine {
            assert!(
                ["success", "collision", "time_limit"].contains(&e.as_str()),
                "{e}"
            );
        }
    }
    let collisions = trials.iter().filter(|(_, (_, e))| e == "collision").count();
    let all = md.lines().find(|l| l.starts_with("| all |")).unwrap();
    let table_collisions: usize = all
        .split('|')
        .map(str::trim)
        .nth(7)
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(collisions, table_collisions, "{md}");
}

/// `TINY` with ADMP from 2 demonstrations and a tiny skill policy.
fn tiny_admp() -> String {
    TINY.replace("method = \"none\"", "method = \"admp\"\ndemonstrations = 2")
        + "\n[hgcil]\nhidden = [16, 16]\nmax_epochs = 2\nfinetune_steps = 5\n"
}

/// Trains a `tiny_admp` run (with `extra` flags) into `<dir>/run` and returns that directory.
fn train_tiny_admp(dir: &Path, extra: &[&str]) -> std::path::PathBuf {
    let cfg = dir.join("admp.toml");
    std::fs::write(&cfg, tiny_admp()).unwrap();
    let run = dir.join("run");
    train(&cfg, &run, extra);
    run
}

/// The trace's rows that carry an action, as name -> value maps of the given columns.
fn action_rows(trace: &Path, columns: &[&str]) -> Vec<Vec<f64>> {
    let mut reader = csv::Reader::from_path(trace).unwrap();
    let header: Vec<String> = reader
        .headers()
        .unwrap()
        .iter()
        .map(str::to_owned)
        .collect();
    let idx: Vec<usize> = columns
        .iter()
        .map(|c| header.iter().position(|h| h == c).unwrap())
        .collect();
    let step = header.iter().position(|h| h == "step").unwrap();
    reader
        .records()
        .map(Result::unwrap)
        .filter(|r| &r[step] != "0")
        .map(|r| idx.iter().map(|&i| r[i].parse().unwrap()).collect())
        .collect()
}

/// `--nominal` puts the nominal controller in the policy's place: every step of every trial
/// sends no motion offset, the base gains and S = 0.95 (0.9 at action scale), and the table
/// says who acted.
#[test]
fn the_nominal_controller_sends_the_same_action_at_every_step() {
    let dir = tempfile::tempdir().unwrap();
    let run = train_tiny(dir.path(), "150");
    let columns = [
        "a_x", "a_y", "a_z", "a_rx", "a_ry", "a_rz", "kp_pos", "kp_force", "s_x", "s_y", "s_z",
        "s_rx", "s_ry", "s_rz",
    ];
    let (md_path, trace) = (dir.path().join("n.md"), dir.path().join("n.csv"));
    eval_two_per_group(
        &run,
        &md_path,
        &["--nominal", "--trace", trace.to_str().unwrap()],
    );
    let md = std::fs::read_to_string(&md_path).unwrap();
    assert!(md.contains("; the nominal controller ("), "{md}");
    let rows = action_rows(&trace, &columns);
    assert!(rows.len() >= 8, "8 trials of at least one step each");
    for row in &rows {
        for (c, v) in columns.iter().zip(row) {
            let want = if c.starts_with("s_") { 0.9 } else { 0.0 };
            assert!((v - want).abs() < 1e-6, "{c} = {v}, not {want}");
        }
    }
    // The policy's own evaluation of the same checkpoint does not send that action throughout.
    let policy_trace = dir.path().join("p.csv");
    eval_two_per_group(
        &run,
        &dir.path().join("p.md"),
        &["--trace", policy_trace.to_str().unwrap()],
    );
    assert_ne!(action_rows(&policy_trace, &columns), rows);
    // `none` learns no DMP parameters: a vector for them is refused, by name.
    let zero = ["0"; 12].join(",");
    let err = learner_fails(&[
        "eval",
        "--run",
        run.to_str().unwrap(),
        "--nominal",
        "--dmp",
        &zero,
    ]);
    assert!(
        err.contains("method none") && err.contains("no DMP"),
        "{err}"
    );
}

/// `--dmp` freezes the given vector for every trial: the table names it, and the subgoals the
/// trajectory gives differ from those of another vector from the same starts. A malformed
/// vector is refused with the component at fault.
#[test]
fn a_given_dmp_vector_shapes_every_trial() {
    let dir = tempfile::tempdir().unwrap();
    let run = train_tiny_admp(dir.path(), &[]);
    let held_back = "-1,0,0,0,0,0,0.8,0,1,0,-0.5,0";
    let zero = ["0"; 12].join(",");
    let subgoals = |name: &str, dmp: &str| {
        let (md, trace) = (
            dir.path().join(format!("{name}.md")),
            dir.path().join(format!("{name}.csv")),
        );
        eval_two_per_group(
            &run,
            &md,
            &[
                "--nominal",
                "--dmp",
                dmp,
                "--trace",
                trace.to_str().unwrap(),
            ],
        );
        let md = std::fs::read_to_string(md).unwrap();
        (md, action_rows(&trace, &["sub_x_mm", "sub_z_mm"]))
    };
    let (md, held) = subgoals("held", held_back);
    assert!(
        md.contains(
            "DMP parameters: given [-1.000, 0.000, 0.000, 0.000, 0.000, 0.000, 0.800, 0.000, \
             1.000, 0.000, -0.500, 0.000]"
        ),
        "{md}"
    );
    let (md_zero, plain) = subgoals("zero", &zero);
    assert!(
        md_zero.contains("DMP parameters: given [0.000, 0.000"),
        "{md_zero}"
    );
    // The first step of the first trial starts from the same pose in both: its subgoal differs
    // only through the DMP vector.
    assert_ne!(held[0], plain[0], "the vector moves the first subgoal");

    for (bad, says) in [
        ("0,0,0", "3 components"),
        ("0,0,0,0,0,0,0,0,0,0,0,", "component 12 (``)"),
        ("0,0,0,0,0,0,0,0,0,0,0,1.5", "component 12 is 1.5"),
    ] {
        let err = learner_fails(&["eval", "--run", run.to_str().unwrap(), "--dmp", bad]);
        assert!(err.contains(says), "{bad}: {err}");
    }
}

/// An ADMP run keeps the skill policies it trained, with their inputs, under `skill/`;
/// `learner eval` loads them instead of training its own, and trains again (replacing them)
/// once the run's config asks for other ones.
#[test]
fn eval_loads_the_skill_policies_the_run_trained() {
    let dir = tempfile::tempdir().unwrap();
    let run = train_tiny_admp(dir.path(), &["--steps", "60"]);
    let skill = run.join("skill");
    for file in ["inputs.json", "member-0.json", "member-0.safetensors"] {
        assert!(skill.join(file).is_file(), "{file} missing");
    }
    let run_s = run.to_str().unwrap();
    let eval = |name: &str| {
        let out = dir.path().join(name);
        let stderr = learner_stderr(&[
            "eval",
            "--run",
            run_s,
            "--episodes-per-group",
            "1",
            "--threads",
            "1",
            "--nominal",
            "--out",
            out.to_str().unwrap(),
        ]);
        (stderr, std::fs::read_to_string(out).unwrap())
    };
    let (stderr, loaded) = eval("loaded.md");
    assert!(stderr.contains("skill policies loaded from"), "{stderr}");

    // Another skill seed: eval trains the policies it asks for and keeps those instead.
    let inputs = std::fs::read_to_string(skill.join("inputs.json")).unwrap();
    let config = run.join("config.toml");
    let text = std::fs::read_to_string(&config).unwrap();
    std::fs::write(&config, format!("skill_seed = 77\n{text}")).unwrap();
    let (stderr, _) = eval("retrained.md");
    assert!(!stderr.contains("skill policies loaded"), "{stderr}");
    let replaced = std::fs::read_to_string(skill.join("inputs.json")).unwrap();
    assert_ne!(replaced, inputs);
    assert!(replaced.contains("\"seed\":77"), "{replaced}");
    let (stderr, again) = eval("again.md");
    assert!(stderr.contains("skill policies loaded from"), "{stderr}");
    assert!(group_rows(&again).len() == 4 && group_rows(&loaded).len() == 4);
}

/// `--max-subgoal-rotation-deg` bounds the rotation from the pose to the subgoal with the run's
/// own skill policies: the trace's subgoals turn by less than without it (`0`), the table names
/// the bound (by default the run's, 5 deg) and, where they differ, the one the run trained
/// with, a run from before the bound existed is evaluated without one, and an out-of-range
/// bound is refused.
#[test]
fn a_bound_on_the_subgoal_rotation_is_applied_and_named() {
    let dir = tempfile::tempdir().unwrap();
    let run = train_tiny_admp(dir.path(), &["--steps", "60"]);
    let largest_rotation = |name: &str, extra: &[&str]| {
        let (md, trace) = (
            dir.path().join(format!("{name}.md")),
            dir.path().join(format!("{name}.csv")),
        );
        let mut args = vec!["--nominal", "--trace", trace.to_str().unwrap()];
        args.extend_from_slice(extra);
        eval_two_per_group(&run, &md, &args);
        let largest = action_rows(&trace, &["sub_deg"])
            .iter()
            .map(|r| r[0])
            .fold(0.0, f64::max);
        (std::fs::read_to_string(md).unwrap(), largest)
    };
    let (default_md, _) = largest_rotation("default", &[]);
    assert!(
        default_md
            .contains("; subgoal rotation bound: 5 deg; stall retreat: after 20 stalled steps (trained with none)."),
        "{default_md}"
    );
    let (free_md, free) = largest_rotation("free", &["--max-subgoal-rotation-deg", "0"]);
    assert!(
        free_md.contains("; subgoal rotation bound: none (trained with 5 deg); stall retreat"),
        "{free_md}"
    );
    let (bounded_md, bounded) = largest_rotation("bounded", &["--max-subgoal-rotation-deg", "0.2"]);
    assert!(
        bounded_md
            .contains("; subgoal rotation bound: 0.2 deg (trained with 5 deg); stall retreat"),
        "{bounded_md}"
    );
    assert!(
        free > 0.4,
        "the tiny policy's subgoals turn by {free} deg at most"
    );
    assert!(bounded < free, "bounded {bounded} deg, free {free} deg");
    // A run whose config.toml predates the key trained without a bound, and is evaluated so.
    drop_keys(&run.join("config.toml"), &["max_subgoal_rotation_deg"]);
    let (legacy_md, legacy_largest) = largest_rotation("legacy", &[]);
    assert!(!legacy_md.contains("subgoal rotation bound"), "{legacy_md}");
    assert_eq!(legacy_largest, free);
    let err = learner_fails(&[
        "eval",
        "--run",
        run.to_str().unwrap(),
        "--max-subgoal-rotation-deg",
        "200",
    ]);
    assert!(
        err.contains("--max-subgoal-rotation-deg 200 is out of range"),
        "{err}"
    );
}

/// Without `--policy`, eval runs the policy the run's validation checks ran: the one that chose
/// `best/`.
#[test]
fn eval_runs_the_validation_policy_by_default() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("stochastic.toml");
    std::fs::write(
        &cfg,
        format!("{TINY}\n[validation]\npolicy = \"stochastic\"\n"),
    )
    .unwrap();
    let run = dir.path().join("run");
    train(&cfg, &run, &[]);
    let md = |name: &str, extra: &[&str]| {
        let out = dir.path().join(name);
        eval_two_per_group(&run, &out, extra);
        std::fs::read_to_string(out).unwrap()
    };
    let by_default = md("default.md", &[]);
    assert!(
        by_default.contains("; stochastic policy, 2 trials"),
        "{by_default}"
    );
    let asked = md("deterministic.md", &["--policy", "deterministic"]);
    assert!(
        asked.contains("; deterministic policy, 2 trials"),
        "{asked}"
    );
}
