//! The IL agent of Figure 1 as a [`SubgoalPolicy`]: ADMP (and its ablations) and DEMO.
//!
//! - ADMP: the base task's demonstrations are fitted once, one 6-DoF DMP each, and the HGCIL
//!   skill policy is trained once on the base profile. For the DMP parameters in force (C_t and
//!   delta-omega, masked by the ablation variant) the adapted profile P_(n) is every
//!   demonstration's DMP rolled out to the new task's goal from that demonstration's own start,
//!   carried over rigidly (its pose relative to the base goal, re-expressed relative to the new
//!   goal). The skill policy is then fine-tuned on P_(n) for a bounded number of steps, always
//!   warm-started from the base-task policy, so the policy in force depends only on the goal and
//!   the parameters, never on the order of the episodes before. An unchanged (goal, parameters)
//!   pair, as while Algorithm 1 keeps them frozen, reuses the fine-tuned policy.
//!
//!   Why the demonstrations' starts and not the episode's: P_(n) is the training set of a
//!   goal-conditioned policy that must bring any start to the goal. Rolling every DMP out from
//!   one episode start collapses it onto a single path, and a DMP started far from its
//!   demonstration's start carries that offset well into the insertion phase (measured on l-a1
//!   with S = 1: following such rollouts collides in 8 of 10 episodes, the policy fine-tuned on
//!   them in 10 of 10, while the base policy succeeds in 6 of 10). The episode's start still
//!   matters where it should: the skill policy is queried from the current pose every step.
//! - DEMO: the skill policy trained on demonstrations of the new task itself; no adaptation.

use super::modular::DMP_PARAMS;
use super::subgoal::SubgoalPolicy;
use crate::demos::Demonstration;
use crate::dmp::{Admp, AdmpParams, Variant};
use crate::hgcil::{PolicyKind, SkillEnsemble, SkillSource, TrainOptions};
use anyhow::Context;
use shared::Pose;
use shared::config::{DmpConfig, HgcilConfig, TaskConfig};
use std::path::Path;

/// `k` demonstrations of `task` by the simulator's scripted expert, seeded, as the learner's
/// demonstration type (500 Hz samples of the executed TCP pose).
pub fn expert_demonstrations(
    task: &TaskConfig,
    k: usize,
    seed: u64,
) -> anyhow::Result<Vec<Demonstration>> {
    let mut sim = sim::Sim::new(task, seed)?;
    let expert = sim::expert::Expert::new(&sim)?;
    let demos = expert
        .demonstrations(&mut sim, k, seed)
        .with_context(|| format!("demonstrating {}", task.name))?;
    demos
        .into_iter()
        .enumerate()
        .map(|(i, d)| {
            let (times, poses): (Vec<f64>, Vec<Pose>) = d.samples.into_iter().unzip();
            Demonstration::new(format!("{}-expert-{i}", task.name), times, poses)
                .map_err(anyhow::Error::from)
        })
        .collect()
}

/// The skill policy of `hgcil` (an ensemble of `hgcil.ensemble` members) trained on `profile`;
/// with `cache`, loaded from that directory if an earlier process of the run trained it there
/// from the same inputs, else trained and written there ([`crate::hgcil::train_or_load`]).
fn train_skill(
    profile: &[Vec<Pose>],
    hgcil: &HgcilConfig,
    seed: u64,
    cache: Option<&Path>,
) -> Result<SkillEnsemble, crate::hgcil::PolicyError> {
    let opts = TrainOptions {
        config: hgcil.clone(),
        seed,
        augment: true,
    };
    let members = hgcil.ensemble as usize;
    let Some(dir) = cache else {
        return SkillEnsemble::train(PolicyKind::Hgcil, profile, &opts, members);
    };
    let (ensemble, source) =
        crate::hgcil::train_or_load(PolicyKind::Hgcil, profile, &opts, members, dir)?;
    match source {
        SkillSource::Loaded => eprintln!(
            "IL agent: skill policies loaded from {} (trained by this run)",
            dir.display()
        ),
        SkillSource::Trained { why, saved } => {
            eprintln!("IL agent: training the skill policies ({why})");
            if let Err(e) = saved {
                eprintln!("warning: the skill policies were not kept for later processes: {e}");
            }
        }
    }
    Ok(ensemble)
}

/// ADMP + HGCIL (`admp`, `coupling-only`, `omega-only`, `vanilla`).
pub struct AdmpAgent {
    admp: Admp,
    variant: Variant,
    /// Each base demonstration's start relative to its own end (the base goal).
    relative_starts: Vec<Pose>,
    /// The skill policy trained on the base profile; never modified.
    base: SkillEnsemble,
    /// The policy in force: `base` fine-tuned on the adapted profile of `adapted_for`.
    policy: SkillEnsemble,
    adapted_for: Option<(Pose, [f64; DMP_PARAMS])>,
    /// The previous policy in force and its key: an episode adapts twice (at its reset, with
    /// the parameters in force then, and at its first step, with the agent's), so two entries
    /// keep the frozen case from re-fine-tuning every episode.
    previous: Option<((Pose, [f64; DMP_PARAMS]), SkillEnsemble)>,
    hgcil: HgcilConfig,
    seed: u64,
    label: String,
}

impl AdmpAgent {
    /// With `skill_cache`, the base skill policy is loaded from (or kept in) that directory
    /// (see [`train_skill`]).
    pub fn new(
        base_demos: &[Demonstration],
        variant: Variant,
        dmp: &DmpConfig,
        hgcil: &HgcilConfig,
        seed: u64,
        skill_cache: Option<&Path>,
    ) -> anyhow::Result<Self> {
        let admp = Admp::fit(base_demos, dmp).context("fitting the base demonstrations' DMPs")?;
        let profile: Vec<Vec<Pose>> = base_demos
            .iter()
            .map(|d| d.resampled(hgcil.profile_len as usize))
            .collect();
        let base = train_skill(&profile, hgcil, seed, skill_cache)
            .context("training the skill policy on the base profile")?;
        let relative_starts = base_demos
            .iter()
            .map(|d| {
                let (first, last) = (d.poses[0], d.poses[d.poses.len() - 1]);
                last.inverse().compose(&first)
            })
            .collect();
        Self::unadapted(admp, variant, relative_starts, base, hgcil.clone(), seed)
    }

    /// The agent with the base policy in force, adapted for nothing yet: as built, or as
    /// [`SubgoalPolicy::fresh_copy`] copies it.
    fn unadapted(
        admp: Admp,
        variant: Variant,
        relative_starts: Vec<Pose>,
        base: SkillEnsemble,
        hgcil: HgcilConfig,
        seed: u64,
    ) -> anyhow::Result<Self> {
        Ok(Self {
            admp,
            variant,
            relative_starts,
            policy: base.duplicate()?,
            base,
            adapted_for: None,
            previous: None,
            hgcil,
            seed,
            label: format!("admp-{}", variant.label()),
        })
    }
}

impl AdmpAgent {
    /// Puts `policy` (adapted for `key`) in force and keeps the one it replaces as `previous`.
    fn make_current(&mut self, key: (Pose, [f64; DMP_PARAMS]), policy: SkillEnsemble) {
        let replaced = std::mem::replace(&mut self.policy, policy);
        if let Some(old_key) = self.adapted_for.replace(key) {
            self.previous = Some((old_key, replaced));
        }
    }
}

impl SubgoalPolicy for AdmpAgent {
    fn name(&self) -> &str {
        &self.label
    }

    fn uses_dmp_params(&self) -> bool {
        self.variant.learns_dmp_params()
    }

    fn begin_episode(
        &mut self,
        _start: &Pose,
        goal: &Pose,
        dmp_params: &[f64; DMP_PARAMS],
    ) -> anyhow::Result<()> {
        let params = AdmpParams::from_action(dmp_params);
        let masked = params.masked(self.variant).to_action();
        let key = (*goal, masked);
        if self.adapted_for == Some(key) {
            return Ok(());
        }
        if let Some((k, policy)) = self.previous.take_if(|(k, _)| *k == key) {
            self.make_current(k, policy);
            return Ok(());
        }
        let n = self.hgcil.profile_len as usize;
        let mut profile = Vec::with_capacity(self.admp.dmps.len());
        for (dmp, rel) in self.admp.dmps.iter().zip(&self.relative_starts) {
            let start = goal.compose(rel);
            let o = crate::dmp::rollout_options(
                dmp,
                start,
                *goal,
                &params,
                self.variant,
                &self.admp.scales,
            );
            let r = dmp.rollout(&o).context("adapting the DMPs")?;
            profile.push(crate::demos::resample(&r.times, &r.poses, n));
        }
        let mut policy = self.base.duplicate()?;
        policy
            .finetune(&profile, self.hgcil.finetune_steps, &self.hgcil, self.seed)
            .context("fine-tuning the skill policy on the adapted profile")?;
        self.make_current(key, policy);
        Ok(())
    }

    fn subgoal(&mut self, pose: &Pose, goal: &Pose) -> Pose {
        self.policy
            .subgoal_within(pose, goal, self.hgcil.max_subgoal_rotation())
    }

    fn fresh_copy(&self) -> anyhow::Result<Option<Box<dyn SubgoalPolicy + Send>>> {
        // The fine-tuned policies are left behind: the first episode fine-tunes as it would.
        Ok(Some(Box::new(Self::unadapted(
            self.admp.clone(),
            self.variant,
            self.relative_starts.clone(),
            self.base.duplicate()?,
            self.hgcil.clone(),
            self.seed,
        )?)))
    }
}

/// DEMO: the skill policy trained on the new task's own demonstrations.
pub struct DemoAgent {
    policy: SkillEnsemble,
    /// `HgcilConfig::max_subgoal_rotation`.
    max_rotation: f64,
}

impl DemoAgent {
    /// `skill_cache` as in [`AdmpAgent::new`].
    pub fn new(
        demos: &[Demonstration],
        hgcil: &HgcilConfig,
        seed: u64,
        skill_cache: Option<&Path>,
    ) -> anyhow::Result<Self> {
        let profile: Vec<Vec<Pose>> = demos
            .iter()
            .map(|d| d.resampled(hgcil.profile_len as usize))
            .collect();
        let policy = train_skill(&profile, hgcil, seed, skill_cache)
            .context("training the skill policy on the task's demonstrations")?;
        Ok(Self {
            policy,
            max_rotation: hgcil.max_subgoal_rotation(),
        })
    }
}

impl SubgoalPolicy for DemoAgent {
    fn name(&self) -> &str {
        "demo"
    }
    fn uses_dmp_params(&self) -> bool {
        false
    }
    fn begin_episode(&mut self, _: &Pose, _: &Pose, _: &[f64; DMP_PARAMS]) -> anyhow::Result<()> {
        Ok(())
    }
    fn subgoal(&mut self, pose: &Pose, goal: &Pose) -> Pose {
        self.policy.subgoal_within(pose, goal, self.max_rotation)
    }
    fn fresh_copy(&self) -> anyhow::Result<Option<Box<dyn SubgoalPolicy + Send>>> {
        Ok(Some(Box::new(Self {
            policy: self.policy.duplicate()?,
            max_rotation: self.max_rotation,
        })))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    /// Quick to train: two demonstrations, a small network, a few epochs.
    fn small_hgcil() -> HgcilConfig {
        HgcilConfig {
            profile_len: 40,
            window_goal: 39,
            window_subgoal: 2,
            hidden: vec![32, 32],
            max_epochs: 3,
            patience: 3,
            finetune_steps: 20,
            ensemble: 2,
            dropout: 0.0,
            ..HgcilConfig::default()
        }
    }

    fn pose(x_mm: f64, z_mm: f64, pitch_deg: f64) -> Pose {
        Pose::new(
            Vector3::new(x_mm * 1e-3, 0.0, z_mm * 1e-3),
            UnitQuaternion::from_euler_angles(0.0, pitch_deg.to_radians(), 0.0),
        )
    }

    fn subgoals(agent: &mut dyn SubgoalPolicy, goal: &Pose) -> Vec<[f64; 6]> {
        [
            pose(-30.0, 20.0, 15.0),
            pose(-10.0, 5.0, 5.0),
            pose(-2.0, 1.0, 0.0),
        ]
        .iter()
        .map(|p| agent.subgoal(p, goal).to_ur())
        .collect()
    }

    /// The validation environment's IL agent is a fresh copy of the training one: it answers
    /// as the agent did when it was built, carries none of the adaptation the original went
    /// through since, and adapts to a DMP vector as the original does. (Building a second agent
    /// to compare with would race other tests for libtorch's process-global generator, which
    /// weight init draws from; without dropout a fine-tune draws nothing from it.)
    #[test]
    fn a_fresh_copy_is_the_agent_as_built() {
        let base = sim::load_task("l-a1").unwrap();
        let demos = expert_demonstrations(&base, 2, 3).unwrap();
        let hgcil = small_hgcil();
        let dmp = DmpConfig::default();
        let mut trained = AdmpAgent::new(&demos, Variant::Both, &dmp, &hgcil, 11, None).unwrap();
        let goal = Pose::from_translation(0.0, 0.0, 0.0);
        let start = pose(-35.0, 25.0, 20.0);
        let held_back = [
            -1.0, 0.3, 0.0, 0.5, -0.5, 0.2, 0.8, -0.3, 0.1, -0.6, 0.4, 0.0,
        ];

        let built = subgoals(&mut trained, &goal);
        trained.begin_episode(&start, &goal, &held_back).unwrap();
        let adapted = subgoals(&mut trained, &goal);
        assert_ne!(adapted, built, "the adaptation changes nothing to compare");

        let mut copy = trained.fresh_copy().unwrap().expect("ADMP agents copy");
        assert_eq!(
            subgoals(copy.as_mut(), &goal),
            built,
            "the copy kept an adaptation"
        );
        assert_eq!(copy.name(), trained.name());

        let other = [0.5; DMP_PARAMS];
        copy.begin_episode(&start, &goal, &other).unwrap();
        trained.begin_episode(&start, &goal, &other).unwrap();
        let copied = subgoals(copy.as_mut(), &goal);
        assert_eq!(copied, subgoals(&mut trained, &goal));
        assert_ne!(copied, built);
        assert_ne!(copied, adapted);
    }
}
