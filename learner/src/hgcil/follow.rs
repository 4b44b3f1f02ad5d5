//! Closed-loop use of a skill policy: a point follower `p <- p + k (p_l - p)` (k = 1: `p <- p_l`),
//! the idealised controller that tracks each subgoal before the next one is asked for.

use super::SkillPolicy;
use shared::Pose;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FollowOptions {
    /// Follower gain k in (0, 1]: the fraction of the way to the subgoal covered per step.
    pub gain: f64,
    pub steps: usize,
    /// Success radius, m, and angle, rad (DESIGN.md: 2 mm, 2 deg).
    pub tolerance_m: f64,
    pub tolerance_rad: f64,
}

impl Default for FollowOptions {
    fn default() -> Self {
        Self {
            gain: 1.0,
            steps: 100,
            tolerance_m: 0.002,
            tolerance_rad: 2f64.to_radians(),
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct FollowResult {
    pub path: Vec<Pose>,
    /// Final position and orientation errors to the goal, m and rad.
    pub error_m: f64,
    pub error_rad: f64,
    /// Whether the final pose is within the tolerances.
    pub success: bool,
}

/// Drives the follower from `start` towards `goal` for `opts.steps` policy queries.
pub fn follow(policy: &SkillPolicy, start: Pose, goal: Pose, opts: &FollowOptions) -> FollowResult {
    let mut p = start;
    let mut path = Vec::with_capacity(opts.steps + 1);
    path.push(p);
    for _ in 0..opts.steps {
        let l = policy.subgoal(&p, &goal);
        p = p.interpolate(&l, opts.gain);
        path.push(p);
    }
    let error_m = p.distance(&goal);
    let error_rad = p.angle_to(&goal);
    FollowResult {
        path,
        error_m,
        error_rad,
        success: error_m < opts.tolerance_m && error_rad < opts.tolerance_rad,
    }
}
