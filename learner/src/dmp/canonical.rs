//! The canonical system shared by all six DoF (paper section 3.2.1): `tau s' = -alpha s`.

/// `tau ds/dt = -alpha s`, `s(0) = 1`, solved exactly: `s(t) = exp(-alpha t / tau)`.
///
/// Time `t` is DMP time: a demonstration spans `t in [0, 1]` at `tau = 1` (see
/// [`super::CartesianDmp`]), so `s` falls from 1 to `exp(-alpha)` over the demonstration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CanonicalSystem {
    /// Decay rate alpha_s (dimensionless).
    pub alpha: f64,
}

impl CanonicalSystem {
    pub fn new(alpha: f64) -> Self {
        Self { alpha }
    }

    /// Phase at DMP time `t` for temporal scale `tau`. Exact, so the integrator's step size does
    /// not enter the phase (one source of step-size dependence less).
    pub fn phase(&self, t: f64, tau: f64) -> f64 {
        (-self.alpha * t / tau).exp()
    }

    /// Inverse of [`Self::phase`] at `tau = 1`: the DMP time at which the phase is `s`.
    pub fn time_of_phase(&self, s: f64) -> f64 {
        -s.ln() / self.alpha
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phase_solves_the_ode() {
        let c = CanonicalSystem::new(4.0);
        for &tau in &[0.5, 1.0, 2.0] {
            for i in 0..10 {
                let t = i as f64 * 0.1;
                let h = 1e-6;
                let ds = (c.phase(t + h, tau) - c.phase(t - h, tau)) / (2.0 * h);
                assert!((tau * ds + c.alpha * c.phase(t, tau)).abs() < 1e-6);
            }
        }
        assert_eq!(c.phase(0.0, 1.0), 1.0);
        assert!((c.time_of_phase(c.phase(0.7, 1.0)) - 0.7).abs() < 1e-12);
    }
}
