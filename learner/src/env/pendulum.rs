//! Gymnasium's `Pendulum-v1`, as its documentation and source define it, used to validate SAC
//! against a problem whose answer is known.
//!
//! State (theta, theta_dot): angle in rad from upright (counter-clockwise positive), angular
//! velocity in rad/s. Action: torque in N m, clipped to [-2, 2]. Dynamics (explicit Euler, with
//! the velocity clipped to [-8, 8] before the angle update):
//!
//! ```text
//! theta_dot' = theta_dot + (3 g / (2 l) sin(theta) + 3 / (m l^2) u) dt
//! theta'     = theta + theta_dot' dt
//! ```
//!
//! with g = 10 m/s^2, m = 1 kg, l = 1 m, dt = 0.05 s. Reward
//! `-(normalize(theta)^2 + 0.1 theta_dot^2 + 0.001 u^2)` on the state before the step, where
//! `normalize` wraps into [-pi, pi). Observation `[cos theta, sin theta, theta_dot]`. Episodes
//! never terminate; they are truncated after 200 steps (Gymnasium's `TimeLimit`). Reset draws
//! theta ~ U[-pi, pi], theta_dot ~ U[-1, 1].

use super::{BoxSpec, EnvError, Environment, Transition, check_shapes};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;

pub const GRAVITY: f64 = 10.0;
pub const MASS: f64 = 1.0;
pub const LENGTH: f64 = 1.0;
pub const DT: f64 = 0.05;
pub const MAX_SPEED: f64 = 8.0;
pub const MAX_TORQUE: f64 = 2.0;
pub const MAX_EPISODE_STEPS: u32 = 200;

/// Wraps an angle into [-pi, pi) like Gymnasium's `angle_normalize` (Python's modulo is floored).
pub fn angle_normalize(x: f64) -> f64 {
    (x + PI).rem_euclid(2.0 * PI) - PI
}

#[derive(Debug, Clone)]
pub struct Pendulum {
    theta: f64,
    theta_dot: f64,
    steps: u32,
    running: bool,
    rng: ChaCha8Rng,
    obs_spec: BoxSpec,
    act_spec: BoxSpec,
}

impl Pendulum {
    /// A pendulum whose reset draws come from `seed` (until a `reset(Some(seed))`).
    pub fn new(seed: u64) -> Self {
        Self {
            theta: 0.0,
            theta_dot: 0.0,
            steps: 0,
            running: false,
            rng: ChaCha8Rng::seed_from_u64(seed),
            obs_spec: BoxSpec::new(
                vec![-1.0, -1.0, -MAX_SPEED as f32],
                vec![1.0, 1.0, MAX_SPEED as f32],
            ),
            act_spec: BoxSpec::new(vec![-MAX_TORQUE as f32], vec![MAX_TORQUE as f32]),
        }
    }

    /// The state (theta rad, theta_dot rad/s).
    pub fn state(&self) -> (f64, f64) {
        (self.theta, self.theta_dot)
    }

    /// Sets the state (for tests and scripted starts); the episode step count restarts.
    pub fn set_state(&mut self, theta: f64, theta_dot: f64) {
        self.theta = theta;
        self.theta_dot = theta_dot;
        self.steps = 0;
        self.running = true;
    }

    /// The random generator's position (seed, stream, word position), for checkpoints.
    pub fn rng_state(&self) -> ([u8; 32], u64, u128) {
        (
            self.rng.get_seed(),
            self.rng.get_stream(),
            self.rng.get_word_pos(),
        )
    }

    /// Restores what [`Pendulum::rng_state`] returned.
    pub fn set_rng_state(&mut self, (seed, stream, word_pos): ([u8; 32], u64, u128)) {
        self.rng = ChaCha8Rng::from_seed(seed);
        self.rng.set_stream(stream);
        self.rng.set_word_pos(word_pos);
    }

    fn write_obs(&self, obs: &mut [f32]) {
        obs[0] = self.theta.cos() as f32;
        obs[1] = self.theta.sin() as f32;
        obs[2] = self.theta_dot as f32;
    }
}

impl Environment for Pendulum {
    fn name(&self) -> &str {
        "Pendulum-v1"
    }

    fn observation_spec(&self) -> &BoxSpec {
        &self.obs_spec
    }

    fn action_spec(&self) -> &BoxSpec {
        &self.act_spec
    }

    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<(), EnvError> {
        check_shapes(self, None, obs)?;
        if let Some(s) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(s);
        }
        self.theta = self.rng.random_range(-PI..=PI);
        self.theta_dot = self.rng.random_range(-1.0..=1.0);
        self.steps = 0;
        self.running = true;
        self.write_obs(obs);
        Ok(())
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<Transition, EnvError> {
        check_shapes(self, Some(action), obs)?;
        if !self.running {
            return Err(EnvError::NotRunning);
        }
        let u = f64::from(action[0]).clamp(-MAX_TORQUE, MAX_TORQUE);
        let (th, thdot) = (self.theta, self.theta_dot);
        let cost = angle_normalize(th).powi(2) + 0.1 * thdot * thdot + 0.001 * u * u;
        let new_thdot = (thdot
            + (3.0 * GRAVITY / (2.0 * LENGTH) * th.sin() + 3.0 / (MASS * LENGTH * LENGTH) * u)
                * DT)
            .clamp(-MAX_SPEED, MAX_SPEED);
        self.theta = th + new_thdot * DT;
        self.theta_dot = new_thdot;
        self.steps += 1;
        let truncated = self.steps >= MAX_EPISODE_STEPS;
        if truncated {
            self.running = false;
        }
        self.write_obs(obs);
        Ok(Transition {
            reward: -cost,
            terminated: false,
            truncated,
        })
    }

    fn snapshot(&self) -> Option<serde_json::Value> {
        let (seed, stream, word_pos) = self.rng_state();
        Some(serde_json::json!({
            "theta": self.theta,
            "theta_dot": self.theta_dot,
            "steps": self.steps,
            "running": self.running,
            "rng_seed": seed,
            "rng_stream": stream,
            "rng_word_pos": word_pos.to_string(),
        }))
    }

    fn restore(&mut self, s: &serde_json::Value) -> Result<(), EnvError> {
        #[derive(serde::Deserialize)]
        struct Snap {
            theta: f64,
            theta_dot: f64,
            steps: u32,
            running: bool,
            rng_seed: [u8; 32],
            rng_stream: u64,
            rng_word_pos: String,
        }
        let snap: Snap = serde_json::from_value(s.clone())
            .map_err(|e| EnvError::Backend(format!("Pendulum-v1 snapshot: {e}")))?;
        let word_pos = snap
            .rng_word_pos
            .parse::<u128>()
            .map_err(|e| EnvError::Backend(format!("Pendulum-v1 snapshot rng_word_pos: {e}")))?;
        self.theta = snap.theta;
        self.theta_dot = snap.theta_dot;
        self.steps = snap.steps;
        self.running = snap.running;
        self.set_rng_state((snap.rng_seed, snap.rng_stream, word_pos));
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angle_normalize_wraps_like_python_modulo() {
        assert!((angle_normalize(0.5) - 0.5).abs() < 1e-12);
        assert!((angle_normalize(2.0 * PI + 0.5) - 0.5).abs() < 1e-12);
        assert!((angle_normalize(-2.0 * PI - 0.5) + 0.5).abs() < 1e-12);
        // Python: ((pi + pi) % (2 pi)) - pi == -pi.
        assert!((angle_normalize(PI) + PI).abs() < 1e-12);
    }

    /// One step by hand from Gymnasium's formulas.
    #[test]
    fn step_matches_the_documented_dynamics_and_reward() {
        let mut env = Pendulum::new(0);
        let mut obs = [0.0f32; 3];
        env.set_state(1.0, -0.5);
        let t = env.step(&[1.5], &mut obs).unwrap();
        let cost = 1.0 + 0.1 * 0.25 + 0.001 * 2.25;
        assert!((t.reward + cost).abs() < 1e-12, "{}", t.reward);
        let thdot = -0.5 + (15.0 * 1.0f64.sin() + 3.0 * 1.5) * 0.05;
        let th = 1.0 + thdot * 0.05;
        let (a, b) = env.state();
        assert!((a - th).abs() < 1e-12 && (b - thdot).abs() < 1e-12);
        assert_eq!(obs, [th.cos() as f32, th.sin() as f32, thdot as f32]);
        assert!(!t.terminated && !t.truncated);
    }

    #[test]
    fn torque_and_speed_are_clipped() {
        let mut env = Pendulum::new(0);
        let mut obs = [0.0f32; 3];
        env.set_state(0.0, 7.9);
        let t = env.step(&[100.0], &mut obs).unwrap();
        // Cost uses the clipped torque (2 N m).
        assert!((t.reward + (0.1 * 7.9 * 7.9 + 0.004)).abs() < 1e-9);
        assert_eq!(env.state().1, MAX_SPEED);
    }

    #[test]
    fn episodes_are_truncated_after_200_steps_never_terminated() {
        let mut env = Pendulum::new(3);
        let mut obs = [0.0f32; 3];
        env.reset(Some(3), &mut obs).unwrap();
        for i in 1..=200 {
            let t = env.step(&[0.0], &mut obs).unwrap();
            assert!(!t.terminated);
            assert_eq!(t.truncated, i == 200, "step {i}");
        }
        assert!(matches!(
            env.step(&[0.0], &mut obs),
            Err(EnvError::NotRunning)
        ));
    }

    #[test]
    fn snapshot_restores_state_and_rng() {
        let mut a = Pendulum::new(4);
        let mut o = [0.0f32; 3];
        a.reset(None, &mut o).unwrap();
        a.step(&[0.3], &mut o).unwrap();
        let snap = a.snapshot().unwrap();
        let mut b = Pendulum::new(77);
        b.restore(&snap).unwrap();
        let mut ob = [0.0f32; 3];
        for _ in 0..3 {
            assert_eq!(
                a.step(&[1.0], &mut o).unwrap(),
                b.step(&[1.0], &mut ob).unwrap()
            );
            assert_eq!(o, ob);
        }
        a.reset(None, &mut o).unwrap();
        b.reset(None, &mut ob).unwrap();
        assert_eq!(o, ob);
    }

    #[test]
    fn reset_is_seeded_and_in_range() {
        let mut a = Pendulum::new(0);
        let mut b = Pendulum::new(99);
        let (mut oa, mut ob) = ([0.0f32; 3], [0.0f32; 3]);
        for s in 0..50 {
            a.reset(Some(s), &mut oa).unwrap();
            b.reset(Some(s), &mut ob).unwrap();
            assert_eq!(oa, ob);
            let (th, thd) = a.state();
            assert!((-PI..=PI).contains(&th) && (-1.0..=1.0).contains(&thd));
        }
        assert!(matches!(
            a.step(&[0.0, 1.0], &mut oa),
            Err(EnvError::ActionShape {
                expected: 1,
                got: 2
            })
        ));
    }
}
