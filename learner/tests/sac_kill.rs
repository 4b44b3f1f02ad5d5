//! Kill -9 during training, then `--resume`: the run continues from the last checkpoint and
//! finishes; SIGTERM makes the binary checkpoint before it exits.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const CONFIG: &str = "checkpoint_every = 100\n\n[sac]\nhidden = [32, 32]\nbatch_size = 32\nlearning_starts = 50\nbuffer_capacity = 2000\ncuda = false\n";

fn learner(out: &Path, cfg: &Path, steps: u64, resume: bool) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_learner"));
    c.args(["sac", "pendulum", "--eval-episodes", "1", "--threads", "1"])
        .arg("--steps")
        .arg(steps.to_string())
        .arg("--out")
        .arg(out)
        .arg("--config")
        .arg(cfg);
    if resume {
        c.arg("--resume");
    }
    c.stdout(Stdio::piped()).stderr(Stdio::piped());
    c
}

fn meta(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("meta.json")).unwrap()).unwrap()
}

fn wait_for_checkpoint(root: &Path, child: &mut std::process::Child) -> bool {
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(120) {
        if learner::sac::checkpoint::list(root)
            .map(|l| l.iter().any(|(s, _)| *s >= 200))
            .unwrap_or(false)
        {
            return true;
        }
        if let Ok(Some(_)) = child.try_wait() {
            return false;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

#[test]
fn kill_9_then_resume_continues_from_the_last_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("learner.toml");
    std::fs::write(&cfg, CONFIG).unwrap();
    let out = dir.path().join("run");
    let root = out.join("checkpoints");

    let mut child = learner(&out, &cfg, 1_000_000, false).spawn().unwrap();
    assert!(
        wait_for_checkpoint(&root, &mut child),
        "no checkpoint appeared"
    );
    // SIGKILL: no handler runs.
    child.kill().unwrap();
    child.wait().unwrap();

    let last = learner::sac::checkpoint::latest(&root).unwrap().unwrap();
    let m = meta(&last);
    let steps = m["counters"]["steps"].as_u64().unwrap();
    assert_eq!(steps % 100, 0);
    assert_eq!(m["buffer"]["len"].as_u64().unwrap(), steps.min(2000));
    assert_eq!(m["updates"].as_u64().unwrap(), steps - 50);

    // Resume and go 300 steps further.
    let target = steps + 300;
    let o = learner(&out, &cfg, target, true).output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stderr}\n{stdout}");
    assert!(
        stderr.contains(&format!("resumed from {} at step {steps}", last.display())),
        "{stderr}"
    );
    let fin = learner::sac::checkpoint::latest(&root).unwrap().unwrap();
    let m = meta(&fin);
    assert_eq!(m["counters"]["steps"].as_u64().unwrap(), target);
    assert_eq!(m["updates"].as_u64().unwrap(), target - 50);
    assert_eq!(m["counters"]["episodes"].as_u64().unwrap(), target / 200);
    let result: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("result.json")).unwrap()).unwrap();
    assert_eq!(result["steps"].as_u64().unwrap(), target);
}

#[test]
fn sigterm_writes_a_checkpoint_before_exiting() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("learner.toml");
    // No periodic checkpoints: only the signal writes one.
    std::fs::write(
        &cfg,
        CONFIG.replace("checkpoint_every = 100", "checkpoint_every = 0"),
    )
    .unwrap();
    let out = dir.path().join("run");
    let mut child = learner(&out, &cfg, 1_000_000, false).spawn().unwrap();
    // The header line is printed after the signal handlers are installed.
    let mut header = String::new();
    let mut stdout = std::io::BufReader::new(child.stdout.take().unwrap());
    std::io::BufRead::read_line(&mut stdout, &mut header).unwrap();
    assert!(header.starts_with("SAC Pendulum-v1"), "{header}");
    std::thread::sleep(Duration::from_millis(300));
    // SAFETY: kill(2) on our own child's pid.
    let rc = unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
    assert_eq!(rc, 0);
    let o = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(stderr.contains("interrupted at step"), "{stderr}");
    let last = learner::sac::checkpoint::latest(&out.join("checkpoints"))
        .unwrap()
        .expect("a checkpoint written on SIGTERM");
    let m = meta(&last);
    assert!(m["counters"]["steps"].as_u64().unwrap() > 0);
}
