//! Wrist force/torque sensor model at 500 Hz: true wrench + random-walk bias + white noise,
//! first-order low-pass filter, and a zero offset set by [`FtSensor::zero`] (UR's
//! `zero_ftsensor()`).

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use shared::CONTROL_PERIOD_S;
use shared::config::SensorParams;

#[derive(Clone, Debug)]
pub struct FtSensor {
    params: SensorParams,
    bias: [f64; 6],
    filtered: [f64; 6],
    offset: [f64; 6],
    alpha: f64,
    primed: bool,
}

/// A standard normal sample (Box-Muller; one of the pair is discarded to keep the state small).
pub fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

impl FtSensor {
    pub fn new(params: &SensorParams) -> FtSensor {
        let alpha = if params.filter_cutoff_hz > 0.0 {
            1.0 - (-std::f64::consts::TAU * params.filter_cutoff_hz * CONTROL_PERIOD_S).exp()
        } else {
            1.0
        };
        FtSensor {
            params: params.clone(),
            bias: [0.0; 6],
            filtered: [0.0; 6],
            offset: [0.0; 6],
            alpha,
            primed: false,
        }
    }

    /// Filter coefficient of the low-pass filter (1 = no filter).
    pub fn alpha(&self) -> f64 {
        self.alpha
    }

    /// One sample: `truth` is the wrench the environment applies to the tool (N, Nm, base
    /// frame). Returns the zeroed, filtered, noisy reading.
    pub fn sample(&mut self, truth: &[f64; 6], rng: &mut ChaCha8Rng) -> [f64; 6] {
        let p = &self.params;
        let sqrt_dt = CONTROL_PERIOD_S.sqrt();
        let mut out = [0.0; 6];
        for i in 0..6 {
            let (noise, drift) = if i < 3 {
                (p.force_noise_std, p.force_bias_drift)
            } else {
                (p.torque_noise_std, p.torque_bias_drift)
            };
            // Always draw both numbers so the random stream does not depend on the settings.
            let n_drift = gaussian(rng);
            let n_white = gaussian(rng);
            self.bias[i] += drift * sqrt_dt * n_drift;
            let raw = truth[i] + self.bias[i] + noise * n_white;
            self.filtered[i] = if self.primed {
                self.filtered[i] + self.alpha * (raw - self.filtered[i])
            } else {
                raw
            };
            out[i] = self.filtered[i] - self.offset[i];
        }
        self.primed = true;
        out
    }

    /// Sets the zero offset to the current filtered reading, so the reading is zero now.
    pub fn zero(&mut self) {
        self.offset = self.filtered;
    }

    /// Forgets the filter state (the next sample primes it).
    pub fn reset_filter(&mut self) {
        self.primed = false;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn stats(xs: &[f64]) -> (f64, f64) {
        let m = xs.iter().sum::<f64>() / xs.len() as f64;
        let v = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / xs.len() as f64;
        (m, v.sqrt())
    }

    #[test]
    fn noise_has_the_configured_std_without_filter_and_less_with_it() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let raw = SensorParams {
            filter_cutoff_hz: 0.0,
            force_bias_drift: 0.0,
            torque_bias_drift: 0.0,
            ..SensorParams::default()
        };
        let mut s = FtSensor::new(&raw);
        let xs: Vec<f64> = (0..20_000)
            .map(|_| s.sample(&[0.0; 6], &mut rng)[0])
            .collect();
        let (m, sd) = stats(&xs);
        assert!(m.abs() < 0.01, "{m}");
        assert!(
            (sd - raw.force_noise_std).abs() < 0.05 * raw.force_noise_std,
            "{sd}"
        );

        let filtered = SensorParams {
            filter_cutoff_hz: 20.0,
            ..raw.clone()
        };
        let mut s = FtSensor::new(&filtered);
        let xs: Vec<f64> = (0..20_000)
            .map(|_| s.sample(&[0.0; 6], &mut rng)[0])
            .collect();
        let (_, sd_f) = stats(&xs);
        // First-order filter of white noise: variance ratio alpha / (2 - alpha).
        let a = s.alpha();
        let expected = raw.force_noise_std * (a / (2.0 - a)).sqrt();
        assert!(
            (sd_f - expected).abs() < 0.1 * expected,
            "{sd_f} vs {expected}"
        );
    }

    #[test]
    fn filter_follows_a_step_with_its_time_constant_and_zeroing_removes_offset() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let p = SensorParams {
            force_noise_std: 0.0,
            torque_noise_std: 0.0,
            force_bias_drift: 0.0,
            torque_bias_drift: 0.0,
            filter_cutoff_hz: 10.0,
            ..SensorParams::default()
        };
        let mut s = FtSensor::new(&p);
        s.sample(&[0.0; 6], &mut rng);
        let tau = 1.0 / (std::f64::consts::TAU * 10.0);
        let ticks = (tau / CONTROL_PERIOD_S).round() as usize;
        let mut r = [0.0; 6];
        for _ in 0..ticks {
            r = s.sample(&[10.0, 0.0, 0.0, 0.0, 0.0, 0.0], &mut rng);
        }
        // After one time constant: 1 - 1/e of the step.
        assert!((r[0] - 10.0 * (1.0 - (-1.0f64).exp())).abs() < 0.3, "{r:?}");
        for _ in 0..500 {
            s.sample(&[10.0, 0.0, 0.0, 0.0, 0.0, 0.0], &mut rng);
        }
        s.zero();
        let r = s.sample(&[10.0, 0.0, 0.0, 0.0, 0.0, 0.0], &mut rng);
        assert!(r[0].abs() < 1e-9, "{r:?}");
        let r = s.sample(&[12.0, 0.0, 0.0, 0.0, 0.0, 0.0], &mut rng);
        assert!(r[0] > 0.0);
    }

    #[test]
    fn bias_drifts_as_a_random_walk() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let p = SensorParams {
            force_noise_std: 0.0,
            torque_noise_std: 0.0,
            force_bias_drift: 0.1,
            filter_cutoff_hz: 0.0,
            ..SensorParams::default()
        };
        // Over 10 s the drift's std is 0.1 * sqrt(10); average |bias| over many runs.
        let mut finals = Vec::new();
        for _ in 0..200 {
            let mut s = FtSensor::new(&p);
            let mut r = [0.0; 6];
            for _ in 0..5000 {
                r = s.sample(&[0.0; 6], &mut rng);
            }
            finals.push(r[0]);
        }
        let (_, sd) = stats(&finals);
        let expected = 0.1 * 10f64.sqrt();
        assert!((sd - expected).abs() < 0.2 * expected, "{sd} vs {expected}");
    }
}
