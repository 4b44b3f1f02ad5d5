//! The reward of eq. 7:
//!
//! `r(s) = w1 M(||p_e / p_max||_{1,2}) + w2 M(||f_e / f_max||_{1,2}) + gamma`
//!
//! with the l1,2 norm `||z||_{1,2} = 0.5 ||z||^2 + sqrt(alpha + ||z||^2)` (Levine et al. 2016),
//! `f_e = f_g - f`, and `gamma` = +100 on success, -50 on excessive force, 0 otherwise.
//!
//! The paper's `M` "linearly maps x to [1, 0]". We map the norm's value at zero error,
//! `sqrt(alpha)`, to 1 and its value when every normalised component is 1 (each error at its
//! maximum), `0.5 n + sqrt(alpha + n)` for an n-vector, to 0, and clamp to [0, 1]: each shaping
//! term lies in [0, w] and is largest at zero error. Errors beyond the maxima all score 0, so the
//! shaping cannot outweigh the success bonus.
//!
//! One addition to eq. 7: a constant `step_penalty` c is subtracted every step, so a step is worth
//! [-c, w1 + w2 - c] plus gamma. With eq. 7's non-negative shaping alone and gamma = 0.99,
//! hovering next to the hole (up to 100 (w1 + w2) = 135 discounted) out-earns finishing (+100);
//! with too large a penalty, crashing early (-50) out-earns hovering far away. The default
//! c = 0.45 orders them: success > hovering near > hovering far > collision.

use shared::config::RewardConfig;

/// How a step ended, as far as the reward is concerned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    Running,
    Success,
    /// A wrench component exceeded the task's limit.
    Collision,
}

/// The l1,2 norm of a vector.
pub fn l12_norm(z: &[f64], alpha: f64) -> f64 {
    let sq: f64 = z.iter().map(|v| v * v).sum();
    0.5 * sq + (alpha + sq).sqrt()
}

/// `M` of eq. 7 for an n-dimensional normalised error (see the module docs).
pub fn map_unit(norm: f64, n: usize, alpha: f64) -> f64 {
    let best = alpha.sqrt();
    let worst = 0.5 * n as f64 + (alpha + n as f64).sqrt();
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
/// `f_g - f` (N, Nm).
pub fn reward(
    config: &RewardConfig,
    pose_error: &[f64; 6],
    force_error: &[f64; 6],
    outcome: Outcome,
) -> RewardTerms {
    let normalise =
        |e: &[f64; 6], max: &[f64; 6]| -> [f64; 6] { std::array::from_fn(|i| e[i] / max[i]) };
    let pose = map_unit(
        l12_norm(&normalise(pose_error, &config.pose_max), config.l12_alpha),
        6,
        config.l12_alpha,
    );
    let force = map_unit(
        l12_norm(&normalise(force_error, &config.force_max), config.l12_alpha),
        6,
        config.l12_alpha,
    );
    let bonus = match outcome {
        Outcome::Running => 0.0,
        Outcome::Success => config.success_reward,
        Outcome::Collision => config.collision_reward,
    };
    RewardTerms {
        pose: config.pose_weight * pose,
        force: config.force_weight * force,
        bonus,
        step: -config.step_penalty,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn l12_norm_matches_its_formula() {
        let z = [0.3, -0.4, 0.0];
        assert!((l12_norm(&z, 1e-5) - (0.5 * 0.25 + (1e-5f64 + 0.25).sqrt())).abs() < 1e-15);
    }

    #[test]
    fn zero_error_gives_full_shaping_and_max_error_none() {
        let c = RewardConfig::default();
        let r = reward(&c, &[0.0; 6], &[0.0; 6], Outcome::Running);
        assert!((r.pose - c.pose_weight).abs() < 1e-12);
        assert!((r.force - c.force_weight).abs() < 1e-12);
        let r = reward(&c, &c.pose_max, &c.force_max, Outcome::Running);
        assert!(r.pose.abs() < 1e-12 && r.force.abs() < 1e-12, "{r:?}");
        let huge = c.pose_max.map(|m| 10.0 * m);
        assert_eq!(reward(&c, &huge, &[0.0; 6], Outcome::Running).pose, 0.0);
    }

    #[test]
    fn default_penalty_orders_success_hovering_and_collision() {
        let c = RewardConfig::default();
        let gamma = shared::config::SacConfig::default().gamma;
        let horizon = 1.0 / (1.0 - gamma);
        let best = reward(&c, &[0.0; 6], &[0.0; 6], Outcome::Running).total();
        let worst = reward(&c, &c.pose_max, &c.force_max, Outcome::Running).total();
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
    fn shaping_decreases_with_error() {
        let c = RewardConfig::default();
        let mut last = f64::INFINITY;
        for k in 0..20 {
            let e = [0.002 * k as f64, 0.0, 0.0, 0.0, 0.0, 0.0];
            let r = reward(&c, &e, &[0.0; 6], Outcome::Running).pose;
            assert!(r < last, "not decreasing at {k}: {r} >= {last}");
            last = r;
        }
    }

    #[test]
    fn bonus_terms() {
        let c = RewardConfig::default();
        assert_eq!(
            reward(&c, &[0.0; 6], &[0.0; 6], Outcome::Success).bonus,
            100.0
        );
        assert_eq!(
            reward(&c, &[0.0; 6], &[0.0; 6], Outcome::Collision).bonus,
            -50.0
        );
        let r = reward(&c, &[0.01; 6], &[1.0; 6], Outcome::Success);
        assert!((r.total() - (r.pose + r.force + 100.0 - c.step_penalty)).abs() < 1e-12);
    }
}
