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
}
