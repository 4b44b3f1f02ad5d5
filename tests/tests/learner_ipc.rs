//! The learner's `ipc` environment against real `controller-rt` processes:
//!
//! - `learner train --env ipc` (lockstep, simulator backend) and `--env local` with the same tiny
//!   budget both write episodes.csv with valid rows, a summary and a checkpoint; a learner of
//!   another task, and a learner with no daemon for its instance, are refused with messages that
//!   say what to do;
//! - with the same seed, the first episode through the daemon in lockstep is bit-identical to the
//!   in-process one (same law, supervisor and simulator code; the daemon does not tick the
//!   simulator outside episodes);
//! - `controller-rt` with the `ur3e` backend driving the emulated UR3e (`sim::emulator`, in this
//!   process): a lockstep learner is refused ("backend ur3e cannot run lockstep"), a real-time
//!   `learner train` runs episodes to their end and writes episodes.csv.

mod common;

use common::{Reaped, binary, describe, repo};
use controller_rt::ipc::Client;
use learner::env::Environment;
use learner::insertion::env::LocalInsertionEnv;
use learner::insertion::ipc_env::IpcInsertionEnv;
use learner::insertion::modular::ModularLearning;
use learner::insertion::subgoal::{GoalAsSubgoal, SubgoalPolicy};
use shared::config::{ControllerConfig, IpcConfig, ModularConfig, RewardConfig};
use shared::messages::{CommandKind, CommandRequest};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// A learner config for a few hundred steps of `none` with tiny networks (as insertion_eval's).
fn tiny_config(task: &str, steps: u64, extra: &str) -> String {
    format!(
        r#"
task = "{task}"
method = "none"
seed = 11
total_steps = {steps}
checkpoint_every = 0

[sac]
hidden = [16, 16]
batch_size = 16
learning_starts = 50
buffer_capacity = 1000
cuda = false
{extra}"#
    )
}

fn instance(tag: &str) -> String {
    static N: AtomicU32 = AtomicU32::new(0);
    format!(
        "{tag}{}n{}",
        std::process::id(),
        N.fetch_add(1, Ordering::SeqCst)
    )
}

/// Starts `controller-rt` with `config_body` (instance and real-time settings added) and waits
/// until it answers a status request.
fn daemon(dir: &Path, instance: &str, config_body: &str) -> Reaped {
    let path = dir.join(format!("{instance}.toml"));
    std::fs::write(
        &path,
        format!(
            "instance = \"{instance}\"\n{config_body}\n[realtime]\npriority = 0\nlock_memory = false\n"
        ),
    )
    .unwrap();
    let child = Command::new(binary("controller-rt"))
        .arg("--config")
        .arg(&path)
        .current_dir(repo())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawning controller-rt");
    let daemon = Reaped(child);
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let start = Instant::now();
    loop {
        if let Ok(c) = Client::connect(instance)
            && c.command(
                &CommandRequest::new(CommandKind::Status),
                Duration::from_millis(500),
            )
            .is_ok()
        {
            return daemon;
        }
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "controller-rt `{instance}` did not come up"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn learner(args: &[&str]) -> Output {
    Command::new(binary("learner"))
        .args(args)
        .current_dir(repo())
        .output()
        .expect("running learner")
}

fn train(config: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "train",
        "--config",
        config.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--quiet",
        "--threads",
        "1",
    ];
    args.extend_from_slice(extra);
    learner(&args)
}

#[derive(Debug, serde::Deserialize)]
struct Row {
    episode: u64,
    end_step: u64,
    steps: u32,
    outcome: String,
    episode_return: f64,
    final_distance: f64,
}

/// Checks a finished run directory: rows with valid outcomes and increasing steps, a summary
/// and a checkpoint at the last step. Returns the rows.
fn check_run(run: &Path, total_steps: u64, episode_steps: u32) -> Vec<Row> {
    let mut reader = csv::Reader::from_path(run.join("episodes.csv")).expect("episodes.csv");
    let rows: Vec<Row> = reader.deserialize().map(|r| r.unwrap()).collect();
    assert!(!rows.is_empty(), "no episode finished in {}", run.display());
    let mut last_end = 0;
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(r.episode, i as u64 + 1, "{r:?}");
        assert!(
            ["success", "collision", "time_limit"].contains(&r.outcome.as_str()),
            "{r:?}"
        );
        assert!(r.steps > 0 && r.steps <= episode_steps, "{r:?}");
        assert_eq!(r.outcome == "time_limit", r.steps == episode_steps, "{r:?}");
        assert!(r.end_step > last_end && r.end_step <= total_steps, "{r:?}");
        assert!(r.episode_return.is_finite() && r.final_distance.is_finite());
        last_end = r.end_step;
    }
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["steps"], total_steps, "{summary}");
    assert!(
        run.join(format!("checkpoints/step-{total_steps:012}"))
            .join("meta.json")
            .is_file(),
        "no final checkpoint in {}",
        run.display()
    );
    rows
}

#[test]
fn training_through_ipc_lockstep_and_local_writes_metrics_and_a_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let inst = instance("lipc");
    let _daemon = daemon(
        dir.path(),
        &inst,
        "backend = \"sim\"\ntask = \"l-a2\"\nseed = 11",
    );
    let steps = 400;
    let cfg = dir.path().join("learner.toml");
    std::fs::write(&cfg, tiny_config("l-a2", steps, "")).unwrap();

    // A learner of another task is refused before it trains.
    let other = dir.path().join("other.toml");
    std::fs::write(&other, tiny_config("l-a1", steps, "")).unwrap();
    let out = train(
        &other,
        &dir.path().join("wrong"),
        &["--env", "ipc", "--instance", &inst],
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("simulates task `l-a2`") && err.contains("--task l-a1"),
        "{err}"
    );

    let t0 = Instant::now();
    let ipc_run = dir.path().join("ipc");
    let out = train(&cfg, &ipc_run, &["--env", "ipc", "--instance", &inst]);
    assert!(out.status.success(), "{}", describe(&out));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains(&format!("through controller-rt `{inst}`")),
        "{}",
        describe(&out)
    );
    let ipc_rows = check_run(&ipc_run, steps, 300);
    let ipc_s = t0.elapsed().as_secs_f64();
    let config = std::fs::read_to_string(ipc_run.join("config.toml")).unwrap();
    assert!(
        config.contains("env = \"ipc\"") && config.contains("[ipc]"),
        "{config}"
    );

    let t0 = Instant::now();
    let local_run = dir.path().join("local");
    let out = train(&cfg, &local_run, &["--env", "local"]);
    assert!(out.status.success(), "{}", describe(&out));
    let local_rows = check_run(&local_run, steps, 300);
    eprintln!(
        "ipc lockstep: {} episodes in {ipc_s:.1} s; local: {} episodes in {:.1} s",
        ipc_rows.len(),
        local_rows.len(),
        t0.elapsed().as_secs_f64()
    );
    // Not bound to the wall clock: 400 steps at 20 Hz would take 20 s.
    assert!(
        ipc_s < 20.0,
        "lockstep through the daemon took {ipc_s:.1} s"
    );
}

#[test]
fn no_controller_for_the_instance_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("learner.toml");
    std::fs::write(
        &cfg,
        tiny_config("l-a2", 100, "[ipc]\nconnect_timeout_s = 0.2\n"),
    )
    .unwrap();
    let inst = instance("nobody");
    let out = train(
        &cfg,
        &dir.path().join("run"),
        &["--env", "ipc", "--instance", &inst],
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&format!(
            "no controller-rt for instance `{inst}`: start it with"
        )) && err.contains(&format!("--instance {inst} --task l-a2")),
        "{err}"
    );
}

/// The action of step `k`: position control at varied gains and a small varying offset, so the
/// episode exercises the law's branches (seeded by `k`, not random).
fn scripted_action(k: usize, dim: usize) -> Vec<f32> {
    let mut a = vec![0.0f32; dim];
    let phase = k as f32 * 0.37;
    for (i, x) in a[..6].iter_mut().enumerate() {
        *x = 0.2 * (phase + i as f32).sin();
    }
    // Low position gains (K_p 1-2/s): the straight path to the goal reaches the fixture after
    // some tens of steps instead of a few, so many steps are compared.
    a[6] = -0.8 + 0.2 * phase.cos();
    a[7] = 0.3 * (1.3 * phase).sin();
    for (i, s) in a[8..14].iter_mut().enumerate() {
        *s = 0.8 + 0.1 * (phase * 0.5 + i as f32).sin();
    }
    a
}

#[test]
fn the_first_episode_is_bit_identical_through_the_daemon_in_lockstep() {
    let dir = tempfile::tempdir().unwrap();
    let seed = 23;
    let inst = instance("lsame");
    let _daemon = daemon(
        dir.path(),
        &inst,
        &format!("backend = \"sim\"\ntask = \"l-a2\"\nseed = {seed}"),
    );
    let task = sim::load_task("l-a2").unwrap();
    let none = || -> anyhow::Result<Box<dyn SubgoalPolicy + Send>> { Ok(Box::new(GoalAsSubgoal)) };
    let modular = || ModularLearning::new(&ModularConfig::default());
    let mut local = LocalInsertionEnv::new(
        task.clone(),
        &ControllerConfig::default(),
        RewardConfig::default(),
        modular(),
        none().unwrap(),
        seed,
    )
    .unwrap();
    let mut ipc = IpcInsertionEnv::connect(
        task,
        &inst,
        &IpcConfig::default(),
        RewardConfig::default(),
        modular(),
        none,
        seed,
    )
    .unwrap();
    let info = ipc.daemon_info().expect("the daemon tells what it runs");
    assert_eq!(
        (info.backend(), info.task(), info.seed),
        ("sim", Some("l-a2"), seed)
    );

    let dim = local.observation_spec().dim();
    let (mut lo, mut io) = (vec![0.0f32; dim], vec![0.0f32; dim]);
    local.reset(Some(seed), &mut lo).unwrap();
    ipc.reset(Some(seed), &mut io).unwrap();
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&lo), bits(&io), "first observation");
    let adim = local.action_spec().dim();
    let mut steps = 0;
    loop {
        let a = scripted_action(steps, adim);
        let lt = local.step(&a, &mut lo).unwrap();
        let it = ipc.step(&a, &mut io).unwrap();
        steps += 1;
        assert_eq!(bits(&lo), bits(&io), "observation after step {steps}");
        assert_eq!(
            lt.reward.to_bits(),
            it.reward.to_bits(),
            "reward of step {steps}"
        );
        assert_eq!((lt.terminated, lt.truncated), (it.terminated, it.truncated));
        if lt.terminated || lt.truncated || steps == 120 {
            break;
        }
    }
    eprintln!(
        "identical for {steps} steps; local end {:?}",
        local.last_episode()
    );
    assert!(steps >= 10, "the episode should not end at once");
    if let (Some(l), Some(i)) = (local.last_episode(), ipc.last_episode()) {
        assert_eq!(l, i);
    }
    // Later episodes: the learner's start-pose stream is its own, but they run and end.
    ipc.reset(None, &mut io).unwrap();
    let t = ipc.step(&scripted_action(0, adim), &mut io).unwrap();
    assert!(t.reward.is_finite() && io.iter().all(|v| v.is_finite()));
    assert_eq!(ipc.episodes(), 2);
}

/// `configs/tasks/l-a1.toml` with short episodes, so that real-time episodes end within seconds.
fn short_l_a1(dir: &Path, episode_steps: u32) -> PathBuf {
    let text = std::fs::read_to_string(repo().join("configs/tasks/l-a1.toml")).unwrap();
    assert!(text.contains("episode_steps = 300"));
    let text = text.replace(
        "episode_steps = 300",
        &format!("episode_steps = {episode_steps}"),
    );
    let sub = dir.join("tasks");
    std::fs::create_dir_all(&sub).unwrap();
    let path = sub.join("l-a1.toml");
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn ur3e_backend_refuses_lockstep_and_trains_in_real_time_through_the_emulator() {
    let dir = tempfile::tempdir().unwrap();
    let task_path = short_l_a1(dir.path(), 30);
    let task = sim::load_task(task_path.to_str().unwrap()).unwrap();
    let emu = sim::emulator::Emulator::start(
        &task,
        &sim::emulator::EmulatorConfig {
            rtde_port: 0,
            script_port: 0,
            dashboard_port: 0,
            ..sim::emulator::EmulatorConfig::default()
        },
    )
    .unwrap();
    let inst = instance("lur3e");
    let _daemon = daemon(
        dir.path(),
        &inst,
        &format!(
            "backend = \"ur3e\"\n[ur3e]\nhost = \"127.0.0.1\"\nrtde_port = {}\nscript_port = {}\n\
             dashboard_port = {}\nwatchdog_s = 0.5\n",
            emu.rtde_addr().port(),
            emu.script_addr().port(),
            emu.dashboard_addr().port()
        ),
    );
    let task_s = task_path.to_str().unwrap();

    // Lockstep (the default mode) cannot run on a robot-paced backend.
    let cfg = dir.path().join("lockstep.toml");
    std::fs::write(&cfg, tiny_config(task_s, 60, "")).unwrap();
    let out = train(
        &cfg,
        &dir.path().join("lockstep"),
        &["--env", "ipc", "--instance", &inst],
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("backend ur3e cannot run lockstep")
            && err.contains("set ipc.mode = \"realtime\""),
        "{err}"
    );

    // Real time: two 30-step episodes (1.5 s each at 20 Hz) plus the reset moves.
    let steps = 60;
    let cfg = dir.path().join("realtime.toml");
    std::fs::write(
        &cfg,
        tiny_config(task_s, steps, "[ipc]\nmode = \"realtime\"\n"),
    )
    .unwrap();
    let t0 = Instant::now();
    let run = dir.path().join("realtime");
    let out = train(&cfg, &run, &["--env", "ipc", "--instance", &inst]);
    let wall = t0.elapsed().as_secs_f64();
    assert!(out.status.success(), "{}", describe(&out));
    let rows = check_run(&run, steps, 30);
    eprintln!("real time through ur3e + emulator: {rows:?} in {wall:.1} s");
    // Paced by the robot: 60 steps take at least 3 s of wall-clock time.
    assert!(wall > 3.0, "{wall} s");
    drop(emu);
}
