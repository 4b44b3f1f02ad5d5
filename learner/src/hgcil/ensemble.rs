//! Several skill policies, trained alike but for their seeds, queried as one: the subgoal is
//! the current pose moved by the mean of the members' predicted steps (each bounded as a single
//! policy bounds it). One network's subgoal carries an error its seed draws (initial weights,
//! dropout, minibatch order); the mean of `n` such errors shrinks as they are independent, and
//! a one-member ensemble is exactly the single policy.

use super::features;
use super::policy::{PolicyError, PolicyKind, SkillPolicy, TrainOptions};
use shared::Pose;
use shared::config::HgcilConfig;
use std::path::{Path, PathBuf};

/// Seed of member `i` of an ensemble seeded `seed`: member 0 keeps `seed`, so a one-member
/// ensemble trains the same network as [`SkillPolicy::train`] with `seed`.
pub fn member_seed(seed: u64, i: usize) -> u64 {
    seed.wrapping_add((i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

pub struct SkillEnsemble {
    members: Vec<SkillPolicy>,
}

impl SkillEnsemble {
    /// Trains `size` (at least 1) policies on `trajectories`, member `i` with
    /// `member_seed(opts.seed, i)`.
    pub fn train(
        kind: PolicyKind,
        trajectories: &[Vec<Pose>],
        opts: &TrainOptions,
        size: usize,
    ) -> Result<Self, PolicyError> {
        let members = (0..size.max(1))
            .map(|i| {
                let member = TrainOptions {
                    seed: member_seed(opts.seed, i),
                    ..opts.clone()
                };
                SkillPolicy::train(kind, trajectories, &member)
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self { members })
    }

    pub fn len(&self) -> usize {
        self.members.len()
    }

    pub fn is_empty(&self) -> bool {
        self.members.is_empty()
    }

    pub fn members(&self) -> &[SkillPolicy] {
        &self.members
    }

    /// Member `i`'s metadata in a directory written by [`Self::save`] (its weights are next to
    /// it, [`super::weights_path`]).
    pub fn member_path(dir: &Path, i: usize) -> PathBuf {
        dir.join(format!("member-{i}.json"))
    }

    /// Writes every member with [`SkillPolicy::save`] to [`Self::member_path`] in `dir`, which
    /// must exist.
    pub fn save(&self, dir: &Path) -> Result<(), PolicyError> {
        self.members
            .iter()
            .enumerate()
            .try_for_each(|(i, m)| m.save(&Self::member_path(dir, i)))
    }

    /// Loads the `size` members [`Self::save`] wrote to `dir`.
    pub fn load(dir: &Path, size: usize) -> Result<Self, PolicyError> {
        let members = (0..size.max(1))
            .map(|i| SkillPolicy::load(&Self::member_path(dir, i)))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self { members })
    }

    /// An independent copy of every member.
    pub fn duplicate(&self) -> Result<Self, PolicyError> {
        let members = self
            .members
            .iter()
            .map(SkillPolicy::duplicate)
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self { members })
    }

    /// [`SkillPolicy::finetune`] of every member, member `i` with `member_seed(seed, i)`;
    /// returns the members' mean final training loss.
    pub fn finetune(
        &mut self,
        trajectories: &[Vec<Pose>],
        steps: u32,
        cfg: &HgcilConfig,
        seed: u64,
    ) -> Result<f64, PolicyError> {
        let mut total = 0.0;
        for (i, m) in self.members.iter_mut().enumerate() {
            total += m.finetune(trajectories, steps, cfg, member_seed(seed, i))?;
        }
        Ok(total / self.members.len() as f64)
    }

    /// The subgoal for the current pose `p` and the goal: `p` moved by the members' mean step.
    pub fn subgoal(&self, p: &Pose, goal: &Pose) -> Pose {
        self.subgoal_within(p, goal, f64::INFINITY)
    }

    /// [`Self::subgoal`] with the mean step's rotation shortened to at most `max_rotation`
    /// (rad) about the same axis (`HgcilConfig::max_subgoal_rotation`); the translation is kept.
    pub fn subgoal_within(&self, p: &Pose, goal: &Pose, max_rotation: f64) -> Pose {
        let mut mean = [0.0; 6];
        for m in &self.members {
            let step = m.step(p, goal);
            mean.iter_mut().zip(step).for_each(|(a, s)| *a += s);
        }
        let n = self.members.len() as f64;
        mean.iter_mut().for_each(|a| *a /= n);
        features::shorten_to(&mut mean[3..], max_rotation);
        features::apply(p, &mean)
    }
}
