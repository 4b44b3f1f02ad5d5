//! Hierarchical goal-conditioned imitation learning (paper sections 3.3 and 4.3.2).
//!
//! - [`triplet_indices`]: the HGC relabeling with windows W_s (goal) and W_m (subgoal);
//! - [`SkillPolicy`]: the MLP `pi(p_l | p, p_h)` (3 x 256, ReLU, dropout 0.1 by default) in tch,
//!   trained with a held-out split and early stopping, fine-tuned for a bounded number of steps on
//!   an adapted profile, queried without tch for a single pose, saved as safetensors + JSON;
//!   [`PolicyKind::BehaviourCloning`] is the `pi(a | s)` baseline on the same data;
//! - [`SkillEnsemble`]: several such policies, their steps averaged into one subgoal
//!   (`hgcil.ensemble`);
//! - [`train_or_load`]: an ensemble kept in a run directory with the inputs it was trained from,
//!   loaded by the run's later processes instead of trained again;
//! - [`follow`]: the closed-loop point follower used to evaluate a policy.

mod cache;
mod ensemble;
pub mod features;
mod follow;
mod policy;
mod triplets;

pub use cache::{SkillSource, train_or_load};
pub use ensemble::{SkillEnsemble, member_seed};
pub use follow::{FollowOptions, FollowResult, follow};
pub use policy::{
    FinetuneDropout, PolicyError, PolicyKind, PolicyMeta, SkillPolicy, TrainOptions, TrainReport,
    weights_path,
};
pub use triplets::{triplet_count, triplet_indices};
