//! Where the controller's subgoal p_l comes from each RL step (the IL agent of Figure 1).
//!
//! The `none` method of the paper's comparison ("w/o": no trajectory learning) uses the goal
//! itself. ADMP and DEMO use the HGCIL skill policy `pi(p_l | p, p_h)`.

use shared::Pose;

/// Number of DMP dimensions of the action (C_t 6, delta-omega 6).
pub use super::modular::DMP_PARAMS;

/// The IL agent as the environment sees it.
pub trait SubgoalPolicy {
    /// A short name for logs and run directories.
    fn name(&self) -> &str;
    /// True if the policy adapts to the 12 DMP dimensions of the action (ADMP variants).
    fn uses_dmp_params(&self) -> bool;
    /// Called at the start of an episode with the start and goal poses and the DMP parameters
    /// in force (all in [-1, 1]); an ADMP policy re-adapts its profile here.
    fn begin_episode(
        &mut self,
        start: &Pose,
        goal: &Pose,
        dmp_params: &[f64; DMP_PARAMS],
    ) -> anyhow::Result<()>;
    /// The subgoal for the current pose (once per RL step).
    fn subgoal(&mut self, pose: &Pose, goal: &Pose) -> Pose;
    /// A copy of the policy as it was built, before any episode adapted it: what building it
    /// again from the same demonstrations and seed gives, without training it again. A run's
    /// validation environment starts from it (an ADMP agent's skill policies take 40-300 s to
    /// train on this project's 2-core machine). `None` where a policy cannot be copied.
    fn fresh_copy(&self) -> anyhow::Result<Option<Box<dyn SubgoalPolicy + Send>>> {
        Ok(None)
    }
}

/// No trajectory learning: the subgoal is the goal.
#[derive(Debug, Clone, Default)]
pub struct GoalAsSubgoal;

impl SubgoalPolicy for GoalAsSubgoal {
    fn name(&self) -> &str {
        "none"
    }
    fn uses_dmp_params(&self) -> bool {
        false
    }
    fn begin_episode(&mut self, _: &Pose, _: &Pose, _: &[f64; DMP_PARAMS]) -> anyhow::Result<()> {
        Ok(())
    }
    fn subgoal(&mut self, _pose: &Pose, goal: &Pose) -> Pose {
        *goal
    }
    fn fresh_copy(&self) -> anyhow::Result<Option<Box<dyn SubgoalPolicy + Send>>> {
        Ok(Some(Box::new(Self)))
    }
}

/// The scripted expert's own plan for the task, from the episode's start, advanced one RL step
/// (25 control ticks of the plan) per call: the best subgoals this controller can be handed, for
/// separating "the controller cannot follow a good path" from "the IL agent's path is wrong"
/// (the `plan` agent of the `probe` example, and tests).
pub struct ExpertPlan {
    expert: sim::expert::Expert,
    sim: sim::Sim,
    plan: Vec<Pose>,
    step: usize,
}

impl ExpertPlan {
    /// The expert of `task`, planning in a simulator seeded with `seed` (the plan itself is
    /// noise-free and does not depend on the seed).
    pub fn new(task: &shared::config::TaskConfig, seed: u64) -> anyhow::Result<Self> {
        let sim = sim::Sim::new(task, seed)?;
        Ok(Self {
            expert: sim::expert::Expert::new(&sim)?,
            sim,
            plan: Vec::new(),
            step: 0,
        })
    }
}

impl SubgoalPolicy for ExpertPlan {
    fn name(&self) -> &str {
        "expert-plan"
    }
    fn uses_dmp_params(&self) -> bool {
        false
    }
    fn begin_episode(
        &mut self,
        start: &Pose,
        _: &Pose,
        _: &[f64; DMP_PARAMS],
    ) -> anyhow::Result<()> {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        self.plan = self.expert.plan(&self.sim, start, &mut rng, false).commands;
        self.step = 0;
        Ok(())
    }
    fn subgoal(&mut self, _pose: &Pose, goal: &Pose) -> Pose {
        self.step += 1;
        let i = self.step * shared::TICKS_PER_ACTION as usize;
        self.plan.get(i).copied().unwrap_or(*goal)
    }
}
