//! UR3e servo model: how the flange (TCP) follows a stream of pose targets (`servoj`-like).
//!
//! Per 2 ms tick: the target is the command `delay_ticks` ticks old (controller and network dead
//! time); the desired twist is the pose error over the time constant (first-order lag), limited to
//! the speed limits and to the speed from which the acceleration limit can still stop at the
//! target (no overshoot); the twist then changes by at most the acceleration limit times dt.

use shared::config::ServoParams;
use shared::{CONTROL_PERIOD_S, Pose};

/// Longest dead time the ring buffer holds, ticks.
pub const MAX_DELAY_TICKS: usize = 16;

#[derive(Clone, Debug)]
pub struct Servo {
    params: ServoParams,
    /// Current TCP pose, base frame.
    pub pose: Pose,
    /// Current TCP twist, base frame (m/s, rad/s).
    pub twist: [f64; 6],
    queue: [Pose; MAX_DELAY_TICKS + 1],
    head: usize,
}

fn clamp_norm(v: &mut [f64], max: f64) {
    let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
    if n > max && n > 0.0 {
        let s = max / n;
        v.iter_mut().for_each(|x| *x *= s);
    }
}

fn norm3(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

impl Servo {
    pub fn new(params: &ServoParams, pose: Pose) -> Servo {
        Servo {
            params: params.clone(),
            pose,
            twist: [0.0; 6],
            queue: [pose; MAX_DELAY_TICKS + 1],
            head: 0,
        }
    }

    /// At rest at `pose`, with every queued command equal to it.
    pub fn reset(&mut self, pose: Pose) {
        self.pose = pose;
        self.twist = [0.0; 6];
        self.queue = [pose; MAX_DELAY_TICKS + 1];
        self.head = 0;
    }

    /// Takes this tick's command and advances the TCP by one control period.
    pub fn update(&mut self, command: &Pose) -> &Pose {
        let dt = CONTROL_PERIOD_S;
        let delay = (self.params.delay_ticks as usize).min(MAX_DELAY_TICKS);
        self.queue[self.head] = *command;
        let target = self.queue[(self.head + MAX_DELAY_TICKS + 1 - delay) % (MAX_DELAY_TICKS + 1)];
        self.head = (self.head + 1) % (MAX_DELAY_TICKS + 1);

        let e = self.pose.error_to(&target);
        let tau = self.params.time_constant_s.max(dt);
        let mut desired = e.map(|x| x / tau);
        let p = &self.params;
        // Braking distance: v^2 / (2 a) <= |e|, so the lag never overshoots a target at rest.
        let brake_lin = (2.0 * p.max_linear_acceleration * norm3(&e[..3])).sqrt();
        let brake_ang = (2.0 * p.max_angular_acceleration * norm3(&e[3..])).sqrt();
        clamp_norm(
            &mut desired[..3],
            p.max_linear_speed.min(brake_lin.max(1e-9)),
        );
        clamp_norm(
            &mut desired[3..],
            p.max_angular_speed.min(brake_ang.max(1e-9)),
        );
        let mut dv: [f64; 6] = std::array::from_fn(|i| desired[i] - self.twist[i]);
        clamp_norm(&mut dv[..3], p.max_linear_acceleration * dt);
        clamp_norm(&mut dv[3..], p.max_angular_acceleration * dt);
        for (v, d) in self.twist.iter_mut().zip(dv) {
            *v += d;
        }
        // Do not step past the target in one tick (the braking bound is a continuous-time bound).
        for (range, err) in [(0..3, norm3(&e[..3])), (3..6, norm3(&e[3..]))] {
            let step = norm3(&self.twist[range.clone()]) * dt;
            if step > err && step > 0.0 {
                let s = err / step;
                self.twist[range].iter_mut().for_each(|x| *x *= s);
            }
        }
        self.pose = self.pose.integrate_twist(&self.twist, dt);
        &self.pose
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reaches_a_step_target_without_overshoot_within_limits() {
        let params = ServoParams::default();
        let mut s = Servo::new(&params, Pose::IDENTITY);
        let target = Pose::from_translation(0.05, 0.0, 0.0);
        let mut max_v: f64 = 0.0;
        let mut max_x: f64 = 0.0;
        for _ in 0..1000 {
            s.update(&target);
            max_v = max_v.max(norm3(&s.twist[..3]));
            max_x = max_x.max(s.pose.position.x);
        }
        assert!((s.pose.position.x - 0.05).abs() < 1e-6, "{:?}", s.pose);
        assert!(max_v <= params.max_linear_speed + 1e-9, "{max_v}");
        assert!(max_x <= 0.05 + 1e-9, "overshoot {max_x}");
    }

    #[test]
    fn dead_time_delays_the_response() {
        let params = ServoParams {
            delay_ticks: 3,
            ..ServoParams::default()
        };
        let mut s = Servo::new(&params, Pose::IDENTITY);
        let target = Pose::from_translation(0.01, 0.0, 0.0);
        for _ in 0..3 {
            s.update(&target);
            assert_eq!(s.pose.position.x, 0.0);
        }
        s.update(&target);
        assert!(s.pose.position.x > 0.0);
    }
}
