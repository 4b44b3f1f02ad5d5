//! Checkpoints: round trip, resume equivalence, corruption and mismatch errors.

use learner::env::Pendulum;
use learner::sac::{CheckpointError, Trainer, checkpoint};
use shared::config::SacConfig;
use std::path::Path;
use tch::Tensor;

fn tiny() -> SacConfig {
    SacConfig {
        hidden: vec![32, 32],
        batch_size: 16,
        learning_starts: 50,
        buffer_capacity: 250,
        cuda: false,
        ..SacConfig::default()
    }
}

fn trainer(seed: u64) -> Trainer<Pendulum> {
    Trainer::new(Pendulum::new(seed), &tiny(), seed)
}

fn run(tr: &mut Trainer<Pendulum>, steps: u64) {
    for _ in 0..steps {
        tr.step().unwrap();
    }
}

fn params(tr: &Trainer<Pendulum>) -> Vec<Tensor> {
    let a = &tr.agent;
    let mut v = a.actor.trainable();
    v.extend(a.critic.params());
    v.extend(a.critic_target.params());
    v.push(a.log_alpha().shallow_clone());
    v.iter().map(|t| t.copy()).collect()
}

fn same_params(a: &[Tensor], b: &[Tensor]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.equal(y))
}

fn buffer_rows(tr: &Trainer<Pendulum>) -> Vec<Vec<f32>> {
    (0..tr.buffer.len())
        .map(|i| {
            let (o, a, r, n, t) = tr.buffer.get(i);
            let mut v = o.to_vec();
            v.extend(a);
            v.push(r);
            v.extend(n);
            v.push(f32::from(u8::from(t)));
            v
        })
        .collect()
}

/// Save, load into a differently seeded trainer: same next actions, same next update losses.
#[test]
fn round_trip_gives_identical_next_actions_and_losses() {
    let dir = tempfile::tempdir().unwrap();
    let mut a = trainer(1);
    run(&mut a, 120);
    let ck = a.save_checkpoint(dir.path(), 2).unwrap();
    assert!(ck.join("meta.json").is_file());

    let mut b = trainer(99);
    b.load_checkpoint(&ck).unwrap();
    assert_eq!(a.counters, b.counters);
    assert_eq!(a.agent.updates, b.agent.updates);
    assert!(same_params(&params(&a), &params(&b)));
    assert_eq!(buffer_rows(&a), buffer_rows(&b));
    assert_eq!(a.observation(), b.observation());

    let obs = [0.6f32, -0.8, 1.5];
    let (mut xa, mut xb) = ([0.0f32], [0.0f32]);
    a.agent.act(&obs, true, &mut xa);
    b.agent.act(&obs, true, &mut xb);
    assert_eq!(xa, xb);
    for _ in 0..10 {
        let (sa, sb) = (a.step().unwrap(), b.step().unwrap());
        assert_eq!(sa, sb);
        assert!(sa.update.is_some());
    }
    assert!(same_params(&params(&a), &params(&b)));
}

/// A run checkpointed mid-episode (120) or at an episode boundary (200), "killed" 40 steps
/// later (its state dropped) and resumed to 300 ends exactly where an uninterrupted 300-step
/// run ends, buffer wrap-around (capacity 250) included.
#[test]
fn resume_after_simulated_kill_matches_uninterrupted_run() {
    let mut full = trainer(5);
    run(&mut full, 300);
    for at in [120u64, 200] {
        let dir = tempfile::tempdir().unwrap();
        let mut killed = trainer(5);
        run(&mut killed, at);
        killed.save_checkpoint(dir.path(), 2).unwrap();
        run(&mut killed, 40);
        drop(killed);

        let mut resumed = trainer(5);
        let from = resumed.resume_latest(dir.path()).unwrap().unwrap();
        assert!(from.ends_with(format!("step-{at:012}")));
        assert_eq!(resumed.counters.steps, at);
        assert_eq!(resumed.agent.updates, at - 50);
        run(&mut resumed, 300 - at);
        assert_eq!(full.counters, resumed.counters, "checkpoint at {at}");
        assert_eq!(full.agent.updates, resumed.agent.updates);
        assert_eq!(
            buffer_rows(&full),
            buffer_rows(&resumed),
            "checkpoint at {at}"
        );
        assert_eq!(full.buffer.position(), resumed.buffer.position());
        assert!(
            same_params(&params(&full), &params(&resumed)),
            "checkpoint at {at}"
        );
    }
}

#[test]
fn retention_keeps_the_newest_and_latest_finds_it() {
    let dir = tempfile::tempdir().unwrap();
    let mut tr = trainer(2);
    for _ in 0..4 {
        run(&mut tr, 30);
        tr.save_checkpoint(dir.path(), 2).unwrap();
    }
    // A writer killed mid-checkpoint leaves a temporary directory: never picked up.
    std::fs::create_dir(dir.path().join(".tmp-step-000000000999-1")).unwrap();
    let steps: Vec<u64> = checkpoint::list(dir.path())
        .unwrap()
        .into_iter()
        .map(|(s, _)| s)
        .collect();
    assert_eq!(steps, vec![90, 120]);
    assert!(
        checkpoint::latest(dir.path())
            .unwrap()
            .unwrap()
            .ends_with("step-000000000120")
    );
}

fn saved(dir: &Path) -> std::path::PathBuf {
    let mut tr = trainer(3);
    run(&mut tr, 80);
    tr.save_checkpoint(dir, 2).unwrap()
}

#[test]
fn corrupted_file_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let ck = saved(dir.path());
    let f = ck.join("critic.safetensors");
    let mut bytes = std::fs::read(&f).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x40;
    std::fs::write(&f, bytes).unwrap();
    let err = trainer(3).load_checkpoint(&ck).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, CheckpointError::Corrupt { .. }), "{msg}");
    assert!(
        msg.contains("critic.safetensors") && msg.contains("hash"),
        "{msg}"
    );
}

#[test]
fn missing_or_garbled_meta_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let ck = saved(dir.path());
    std::fs::write(ck.join("meta.json"), b"{\"format\": 1, \"env\": ").unwrap();
    let msg = trainer(3).load_checkpoint(&ck).unwrap_err().to_string();
    assert!(msg.contains("meta.json line 1"), "{msg}");
    std::fs::remove_file(ck.join("meta.json")).unwrap();
    let msg = trainer(3).load_checkpoint(&ck).unwrap_err().to_string();
    assert!(msg.contains("cannot read meta.json"), "{msg}");
}

#[test]
fn missing_file_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let ck = saved(dir.path());
    std::fs::remove_file(ck.join("replay.safetensors")).unwrap();
    let msg = trainer(3).load_checkpoint(&ck).unwrap_err().to_string();
    assert!(msg.contains("replay.safetensors is missing"), "{msg}");
}

#[test]
fn mismatched_config_names_the_differing_fields() {
    let dir = tempfile::tempdir().unwrap();
    let ck = saved(dir.path());
    let cfg = SacConfig {
        gamma: 0.98,
        hidden: vec![64, 64],
        ..tiny()
    };
    let mut other = Trainer::new(Pendulum::new(3), &cfg, 3);
    let err = other.load_checkpoint(&ck).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, CheckpointError::Mismatch { .. }), "{msg}");
    assert!(
        msg.contains("sac.gamma") && msg.contains("sac.hidden"),
        "{msg}"
    );
    // The device choice is not part of the identity.
    let cuda = SacConfig {
        cuda: true,
        ..tiny()
    };
    Trainer::new(Pendulum::new(3), &cuda, 3)
        .load_checkpoint(&ck)
        .unwrap();
}

/// The marks that end n-step returns survive a checkpoint, and a checkpoint written before they
/// were stored gets them back from the observations' continuity.
#[test]
fn episode_ends_round_trip_and_are_inferred_for_older_checkpoints() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = SacConfig {
        n_step: 3,
        ..tiny()
    };
    let mut a = Trainer::new(Pendulum::new(5), &cfg, 5);
    // Pendulum truncates at 200 steps: transitions 199 and 399 end episodes; the 250 stored
    // ones are 200..450, so stored index 199 is the end of the second episode.
    run(&mut a, 450);
    let ends = |tr: &Trainer<Pendulum>| {
        (0..tr.buffer.len())
            .filter(|&i| tr.buffer.ends_episode(i))
            .collect::<Vec<_>>()
    };
    assert_eq!(ends(&a), [199]);
    let ck = a.save_checkpoint(dir.path(), 2).unwrap();
    let mut b = Trainer::new(Pendulum::new(9), &cfg, 9);
    b.load_checkpoint(&ck).unwrap();
    assert_eq!(ends(&b), [199]);

    // The same checkpoint as an older build wrote it: no episode_end tensor.
    let replay = ck.join("replay.safetensors");
    let kept: Vec<(String, Tensor)> = Tensor::read_safetensors(&replay)
        .unwrap()
        .into_iter()
        .filter(|(name, _)| name != "episode_end")
        .collect();
    Tensor::write_safetensors(&kept, &replay).unwrap();
    let meta_path = ck.join("meta.json");
    let mut meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&meta_path).unwrap()).unwrap();
    let hash = format!(
        "{:016x}",
        checkpoint::fnv1a(&std::fs::read(&replay).unwrap())
    );
    meta["files"]["replay.safetensors"] = serde_json::Value::String(hash);
    std::fs::write(&meta_path, meta.to_string()).unwrap();
    let mut c = Trainer::new(Pendulum::new(9), &cfg, 9);
    c.load_checkpoint(&ck).unwrap();
    assert_eq!(ends(&c), [199]);
    assert_eq!(buffer_rows(&b), buffer_rows(&c));
}
