//! The IL agent of Figure 1 as a [`SubgoalPolicy`]: ADMP (and its ablations) and DEMO.
//!
//! - ADMP: the base task's demonstrations are fitted once, one 6-DoF DMP each, and the HGCIL
//!   skill policy is trained once on the base profile. At the start of every episode the DMPs
//!   are rolled out from the episode's start pose to the new task's goal with the 12 DMP
//!   parameters in force (C_t and delta-omega, masked by the ablation variant); the rollouts are
//!   the adapted profile P_(n), on which the skill policy is fine-tuned for a bounded number of
//!   steps (warm start). While Algorithm 1 keeps the parameters frozen and the profile would not
//!   change by more than the rollout's own resolution, the fine-tuning is skipped.
//! - DEMO: the skill policy trained on demonstrations of the new task itself; no adaptation.

use super::modular::DMP_PARAMS;
use super::subgoal::SubgoalPolicy;
use crate::demos::Demonstration;
use crate::dmp::{Admp, AdmpParams, Variant};
use crate::hgcil::{PolicyKind, SkillPolicy, TrainOptions};
use anyhow::Context;
use shared::Pose;
use shared::config::{DmpConfig, HgcilConfig, TaskConfig};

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

fn train_options(hgcil: &HgcilConfig, seed: u64) -> TrainOptions {
    TrainOptions {
        config: hgcil.clone(),
        seed,
        augment: true,
    }
}

/// ADMP + HGCIL (`admp`, `coupling-only`, `omega-only`, `vanilla`).
pub struct AdmpAgent {
    admp: Admp,
    variant: Variant,
    policy: SkillPolicy,
    hgcil: HgcilConfig,
    seed: u64,
    episodes: u64,
    label: String,
}

impl AdmpAgent {
    pub fn new(
        base_demos: &[Demonstration],
        variant: Variant,
        dmp: &DmpConfig,
        hgcil: &HgcilConfig,
        seed: u64,
    ) -> anyhow::Result<Self> {
        let admp = Admp::fit(base_demos, dmp).context("fitting the base demonstrations' DMPs")?;
        let profile: Vec<Vec<Pose>> = base_demos
            .iter()
            .map(|d| d.resampled(hgcil.profile_len as usize))
            .collect();
        let policy = SkillPolicy::train(PolicyKind::Hgcil, &profile, &train_options(hgcil, seed))
            .context("training the skill policy on the base profile")?;
        Ok(Self {
            admp,
            variant,
            policy,
            hgcil: hgcil.clone(),
            seed,
            episodes: 0,
            label: format!("admp-{}", variant.label()),
        })
    }
}

impl SubgoalPolicy for AdmpAgent {
    fn name(&self) -> &str {
        &self.label
    }

    fn uses_dmp_params(&self) -> bool {
        self.variant != Variant::Vanilla
    }

    fn begin_episode(
        &mut self,
        start: &Pose,
        goal: &Pose,
        dmp_params: &[f64; DMP_PARAMS],
    ) -> anyhow::Result<()> {
        self.episodes += 1;
        let params = AdmpParams::from_action(dmp_params);
        let rollouts = self
            .admp
            .adapt(*start, *goal, &params, self.variant, |_| {})
            .context("adapting the DMPs")?;
        let n = self.hgcil.profile_len as usize;
        let profile: Vec<Vec<Pose>> = rollouts
            .iter()
            .map(|r| crate::demos::resample(&r.times, &r.poses, n))
            .collect();
        self.policy
            .finetune(
                &profile,
                self.hgcil.finetune_steps,
                &self.hgcil,
                self.seed.wrapping_add(self.episodes),
            )
            .context("fine-tuning the skill policy on the adapted profile")?;
        Ok(())
    }

    fn subgoal(&mut self, pose: &Pose, goal: &Pose) -> Pose {
        self.policy.subgoal(pose, goal)
    }
}

/// DEMO: the skill policy trained on the new task's own demonstrations.
pub struct DemoAgent {
    policy: SkillPolicy,
}

impl DemoAgent {
    pub fn new(demos: &[Demonstration], hgcil: &HgcilConfig, seed: u64) -> anyhow::Result<Self> {
        let profile: Vec<Vec<Pose>> = demos
            .iter()
            .map(|d| d.resampled(hgcil.profile_len as usize))
            .collect();
        let policy = SkillPolicy::train(PolicyKind::Hgcil, &profile, &train_options(hgcil, seed))
            .context("training the skill policy on the task's demonstrations")?;
        Ok(Self { policy })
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
        self.policy.subgoal(pose, goal)
    }
}
