//! The kept dropout noise of skill-policy fine-tuning against libtorch's own dropout.
//!
//! Both draw from libtorch's process-global generator, so this file holds a single test: in the
//! library's unit tests, other tests initialising networks on other threads drew from it between
//! the seeding and the draws and made the two noises differ.

use learner::demos::synthetic::{self, Variation};
use learner::hgcil::{FinetuneDropout, PolicyKind, SkillPolicy, TrainOptions, weights_path};
use shared::Pose;
use shared::config::HgcilConfig;

const LEN: usize = 40;

fn small_config() -> HgcilConfig {
    HgcilConfig {
        profile_len: LEN as u32,
        window_goal: LEN as u32 - 1,
        window_subgoal: 4,
        hidden: vec![32, 48],
        dropout: 0.1,
        batch_size: 64,
        max_epochs: 3,
        ..HgcilConfig::default()
    }
}

fn trajectories(k: usize, seed: u64) -> Vec<Vec<Pose>> {
    synthetic::l_insertion_set(k, seed, &Variation::default(), 125.0)
        .iter()
        .map(|d| d.resampled(LEN))
        .collect()
}

/// The policy's weights as `save` writes them (safetensors), to compare bit for bit.
fn weight_bytes(policy: &SkillPolicy, dir: &std::path::Path, name: &str) -> Vec<u8> {
    let meta = dir.join(format!("{name}.json"));
    policy.save(&meta).expect("the policy saves");
    std::fs::read(weights_path(&meta)).expect("the weights file reads back")
}

/// The kept noise trains the weights bit for bit as libtorch's dropout does, on the first
/// fine-tuning (noise drawn) and on a later one (noise kept), and another seed's noise trains
/// other weights, again as libtorch's dropout does.
#[test]
fn finetune_noise_is_libtorchs_dropout() {
    let dir = tempfile::tempdir().expect("a temporary directory");
    let cfg = small_config();
    let base = SkillPolicy::train(
        PolicyKind::Hgcil,
        &trajectories(3, 1),
        &TrainOptions {
            config: cfg.clone(),
            seed: 5,
            augment: false,
        },
    )
    .expect("the base policy trains");
    let adapted = trajectories(2, 9);
    let tuned = |seed: u64, dropout: FinetuneDropout, name: &str| {
        let mut p = base.duplicate().expect("duplicate");
        let loss = p
            .finetune_with(&adapted, 30, &cfg, seed, dropout)
            .expect("fine-tuning");
        (weight_bytes(&p, dir.path(), name), loss)
    };
    let base_weights = weight_bytes(&base, dir.path(), "base");
    let (reference, reference_loss) = tuned(11, FinetuneDropout::Libtorch, "reference");
    let (first, first_loss) = tuned(11, FinetuneDropout::Kept, "first");
    let (again, again_loss) = tuned(11, FinetuneDropout::Kept, "again");
    assert_ne!(reference, base_weights, "fine-tuning moved no weight");
    assert!(first == reference, "drawn noise differs from dropout's");
    assert_eq!(first_loss.to_bits(), reference_loss.to_bits());
    assert!(again == reference, "kept noise differs from dropout's");
    assert_eq!(again_loss.to_bits(), reference_loss.to_bits());
    let (other_seed, _) = tuned(12, FinetuneDropout::Kept, "other");
    assert!(
        other_seed != reference,
        "another seed trained the same weights"
    );
    let (other_reference, _) = tuned(12, FinetuneDropout::Libtorch, "other-reference");
    assert!(
        other_seed == other_reference,
        "another seed's drawn noise differs from dropout's"
    );
}
