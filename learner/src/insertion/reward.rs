//! The reward of eq. 7:
//!
//! `r(s) = w1 M(||p_e / p_max||_{1,2}) + w2 M(||f_e / f_max||_{1,2}) + gamma`
//!
//! with `f_e = f_g - f` and `gamma` = +100 on success, -50 on excessive force, 0 otherwise.
//!
//! The l1,2 norm (`reward.norm`): eq. 7's text prints `0.5 ||z||^2 + sqrt(alpha + ||z||^2)`, but
//! the norm of Levine et al. (2016) that it cites, and the one in the co-author's public
//! controller code, is `0.5 ||z||^2 + log(alpha + ||z||^2)`. We default to the log form: once
//! normalised by `p_max` (5 cm, 45 deg) the sqrt form is nearly flat near the goal (an error of
//! 19 mm still scores 0.92 of the maximum, 2 mm 0.99), and SAC learned to hover a couple of
//! centimetres from the hole; the log form scores 19 mm at 0.41 and 2 mm at 0.69, a gradient
//! all the way in. `norm = "sqrt"` restores the printed form.
//!
//! The paper's `M` "linearly maps x to [1, 0]". We map the norm's value at zero error to 1 and its
//! value when every normalised component is 1 (each error at its maximum) to 0, and clamp to
//! [0, 1]: each shaping term lies in [0, w] and is largest at zero error.
//!
//! Two additions to eq. 7:
//! - on success gamma also gets `success_time_bonus * (1 - step / episode_steps)` (the
//!   co-author's code: 100 + 100 (1 - step/steps)), so finishing early beats approaching slowly;
//! - a constant `step_penalty` c is subtracted every step, so a step is worth [-c, w1 + w2 - c]
//!   plus gamma. With eq. 7's non-negative shaping alone and gamma = 0.99, hovering next to the
//!   hole (up to 100 (w1 + w2) = 135 discounted) out-earns a late finish (+100); with too large
//!   a penalty, crashing early (-50) out-earns hovering far away. The default c = 0.45 orders
//!   them: success > hovering near > hovering far > collision.

use shared::config::{NormKind, RewardConfig};

/// How a step ended, as far as the reward is concerned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    Running,
    Success,
    /// A wrench component exceeded the task's limit.
    Collision,
}

/// The l1,2 norm of a vector, as a function of its squared Euclidean length.
fn l12_of_squared(sq: f64, alpha: f64, kind: NormKind) -> f64 {
    match kind {
        NormKind::Log => 0.5 * sq + (alpha + sq).ln(),
        NormKind::Sqrt => 0.5 * sq + (alpha + sq).sqrt(),
    }
}

/// The l1,2 norm of a vector.
pub fn l12_norm(z: &[f64], alpha: f64, kind: NormKind) -> f64 {
    l12_of_squared(z.iter().map(|v| v * v).sum(), alpha, kind)
}

/// `M` of eq. 7 for an n-dimensional normalised error (see the module docs).
pub fn map_unit(norm: f64, n: usize, alpha: f64, kind: NormKind) -> f64 {
    let best = l12_of_squared(0.0, alpha, kind);
    let worst = l12_of_squared(n as f64, alpha, kind);
    (1.0 - (norm - best) / (worst - best)).clamp(0.0, 1.0)
}

/// The terms of one reward, for logging.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RewardTerms {
    pub pose: f64,
    pub force: f64,
    pub bonus: f64,
    /// Minus the per-step penalty.
    pub step: f64,
}

impl RewardTerms {
    pub fn total(&self) -> f64 {
        self.pose + self.force + self.bonus + self.step
    }
}

/// Eq. 7. `pose_error` is `p_goal - p` (translation m, rotation vector rad); `force_error` is
/// `f_g - f` (N, Nm); `progress` is the fraction of the episode's steps used, in [0, 1].
pub fn reward(
    config: &RewardConfig,
    pose_error: &[f64; 6],
    force_error: &[f64; 6],
    outcome: Outcome,
    progress: f64,
) -> RewardTerms {
    let (alpha, kind) = (config.l12_alpha, config.norm);
    let normalise =
        |e: &[f64; 6], max: &[f64; 6]| -> [f64; 6] { std::array::from_fn(|i| e[i] / max[i]) };
    let pose = map_unit(
        l12_norm(&normalise(pose_error, &config.pose_max), alpha, kind),
        6,
        alpha,
        kind,
    );
    let force = map_unit(
        l12_norm(&normalise(force_error, &config.force_max), alpha, kind),
        6,
        alpha,
        kind,
    );
    let bonus = match outcome {
        Outcome::Running => 0.0,
        Outcome::Success => {
            config.success_reward + config.success_time_bonus * (1.0 - progress.clamp(0.0, 1.0))
        }
        Outcome::Collision => config.collision_reward,
    };
    RewardTerms {
        pose: config.pose_weight * pose,
        force: config.force_weight * force,
        bonus,
        step: -config.step_penalty,
    }
}

/// An upper bound of the discounted return from any state: every step's shaping at its best,
/// forever, plus the largest one-off bonus. SAC clamps its TD targets to it
/// (`sac.target_max`), so its critics cannot bootstrap themselves above what the rewards allow.
pub fn return_upper_bound(config: &RewardConfig, gamma: f64) -> f64 {
    let best_step = config.pose_weight + config.force_weight - config.step_penalty;
    let best_bonus = (config.success_reward + config.success_time_bonus)
        .max(config.collision_reward)
        .max(0.0);
    best_step.max(0.0) / (1.0 - gamma) + best_bonus
}

#[cfg(test)]
mod tests {
    use super::*;

    /// No episode of rewards, the best one included (perfect shaping every step, then success on
    /// the first step), returns more than the bound; the bound is tight to within one step.
    #[test]
    fn return_bound_holds_for_the_best_episode() {
        let c = RewardConfig::default();
        let gamma = 0.99;
        let bound = return_upper_bound(&c, gamma);
        assert!((bound - (0.9 / 0.01 + 200.0)).abs() < 1e-9, "{bound}");
        for succeed_at in [0usize, 1, 10, 100, 299] {
            let mut ret = 0.0;
            for t in 0..=succeed_at {
                let outcome = if t == succeed_at {
                    Outcome::Success
                } else {
                    Outcome::Running
                };
                let progress = t as f64 / 300.0;
                let r = reward(&c, &[0.0; 6], &[0.0; 6], outcome, progress).total();
                ret += gamma.powi(t as i32) * r;
            }
            assert!(ret <= bound, "success at {succeed_at}: {ret} > {bound}");
        }
        let first_step = reward(&c, &[0.0; 6], &[0.0; 6], Outcome::Success, 0.0).total();
        assert!(bound - first_step < 0.9 / 0.01 + 1e-9);
    }

    #[test]
    fn l12_norm_matches_its_formula() {
        let z = [0.3, -0.4, 0.0];
        let sqrt = l12_norm(&z, 1e-5, NormKind::Sqrt);
        assert!((sqrt - (0.5 * 0.25 + (1e-5f64 + 0.25).sqrt())).abs() < 1e-15);
        let log = l12_norm(&z, 1e-5, NormKind::Log);
        assert!((log - (0.5 * 0.25 + (1e-5f64 + 0.25).ln())).abs() < 1e-15);
    }

    #[test]
    fn zero_error_gives_full_shaping_and_max_error_none() {
        let c = RewardConfig::default();
        let r = reward(&c, &[0.0; 6], &[0.0; 6], Outcome::Running, 0.0);
        assert!((r.pose - c.pose_weight).abs() < 1e-12);
        assert!((r.force - c.force_weight).abs() < 1e-12);
        let r = reward(&c, &c.pose_max, &c.force_max, Outcome::Running, 0.0);
        assert!(r.pose.abs() < 1e-12 && r.force.abs() < 1e-12, "{r:?}");
        let huge = c.pose_max.map(|m| 10.0 * m);
        assert_eq!(
            reward(&c, &huge, &[0.0; 6], Outcome::Running, 0.0).pose,
            0.0
        );
    }

    #[test]
    fn default_penalty_orders_success_hovering_and_collision() {
        let c = RewardConfig::default();
        let gamma = shared::config::SacConfig::default().gamma;
        let horizon = 1.0 / (1.0 - gamma);
        let best = reward(&c, &[0.0; 6], &[0.0; 6], Outcome::Running, 0.0).total();
        let worst = reward(&c, &c.pose_max, &c.force_max, Outcome::Running, 0.0).total();
        assert!(
            best * horizon < c.success_reward,
            "hovering at the goal pays {}",
            best * horizon
        );
        assert!(
            worst * horizon > c.collision_reward,
            "crashing beats hovering: {}",
            worst * horizon
        );
        assert!(best > 0.0 && worst < 0.0);
    }

    #[test]
    fn log_norm_keeps_a_gradient_near_the_goal() {
        let log = RewardConfig::default();
        let sqrt = RewardConfig {
            norm: NormKind::Sqrt,
            ..RewardConfig::default()
        };
        let pose = |c: &RewardConfig, mm: f64| {
            reward(
                c,
                &[mm * 1e-3, 0.0, 0.0, 0.0, 0.0, 0.0],
                &[0.0; 6],
                Outcome::Running,
                0.0,
            )
            .pose
        };
        // From 19 mm (hovering at the hole) to 2 mm (inside the success tolerance):
        let gain_log = pose(&log, 2.0) - pose(&log, 19.0);
        let gain_sqrt = pose(&sqrt, 2.0) - pose(&sqrt, 19.0);
        assert!(gain_log > 0.2, "log form gains only {gain_log}");
        assert!(gain_sqrt < 0.1, "sqrt form gains {gain_sqrt}");
        assert!(
            (pose(&log, 19.0) - 0.41).abs() < 0.01,
            "{}",
            pose(&log, 19.0)
        );
        assert!(
            (pose(&sqrt, 19.0) - 0.92).abs() < 0.01,
            "{}",
            pose(&sqrt, 19.0)
        );
    }

    #[test]
    fn shaping_decreases_with_error() {
        let c = RewardConfig::default();
        let mut last = f64::INFINITY;
        for k in 0..20 {
            let e = [0.002 * k as f64, 0.0, 0.0, 0.0, 0.0, 0.0];
            let r = reward(&c, &e, &[0.0; 6], Outcome::Running, 0.0).pose;
            assert!(r < last, "not decreasing at {k}: {r} >= {last}");
            last = r;
        }
    }

    #[test]
    fn bonus_terms() {
        let c = RewardConfig::default();
        assert_eq!(
            reward(&c, &[0.0; 6], &[0.0; 6], Outcome::Success, 0.0).bonus,
            100.0 + c.success_time_bonus
        );
        assert_eq!(
            reward(&c, &[0.0; 6], &[0.0; 6], Outcome::Success, 1.0).bonus,
            100.0
        );
        assert_eq!(
            reward(&c, &[0.0; 6], &[0.0; 6], Outcome::Success, 0.75).bonus,
            100.0 + 0.25 * c.success_time_bonus
        );
        assert_eq!(
            reward(&c, &[0.0; 6], &[0.0; 6], Outcome::Collision, 0.0).bonus,
            -50.0
        );
        let r = reward(&c, &[0.01; 6], &[1.0; 6], Outcome::Success, 0.0);
        assert!((r.total() - (r.pose + r.force + r.bonus - c.step_penalty)).abs() < 1e-12);
    }
}
