//! Gaussian basis functions and the forcing term of paper eq. 2.

use super::CanonicalSystem;

/// Weights of basis functions whose exponent is this far below the largest one are skipped: their
/// share of the normalised sum is below exp(-40) ~ 4e-18.
const NEGLIGIBLE_EXPONENT: f64 = 40.0;

/// `psi_i(s) = exp(-h_i (s - c_i)^2)` with centres evenly spaced in DMP time (so evenly spaced
/// along the demonstration), `c_i = exp(-alpha i / (N - 1))`, and widths `h_i = 1 / (c_{i+1} -
/// c_i)^2` (neighbours overlap at exp(-1), as DMP++).
#[derive(Debug, Clone, PartialEq)]
pub struct GaussianBasis {
    centers: Vec<f64>,
    widths: Vec<f64>,
}

impl GaussianBasis {
    /// `n >= 2` basis functions for a canonical system.
    pub fn new(n: usize, canonical: &CanonicalSystem) -> Self {
        assert!(n >= 2, "a DMP needs at least two basis functions");
        let centers: Vec<f64> = (0..n)
            .map(|i| canonical.phase(i as f64 / (n - 1) as f64, 1.0))
            .collect();
        let mut widths: Vec<f64> = centers
            .windows(2)
            .map(|w| 1.0 / (w[1] - w[0]).powi(2))
            .collect();
        widths.push(*widths.last().expect("n >= 2"));
        Self { centers, widths }
    }

    pub fn len(&self) -> usize {
        self.centers.len()
    }

    pub fn is_empty(&self) -> bool {
        self.centers.is_empty()
    }

    /// The regressors of eq. 2 at phase `s`: `out[i] = s psi_i(s) / sum_j psi_j(s)`, so that
    /// `f(s) = sum_i w_i out[i]`; returns the range of indices that are not exactly zero. Computed with the largest exponent factored out, so it neither
    /// underflows nor divides by zero for any `s` in `[0, 1]`.
    pub fn regressors(&self, s: f64, out: &mut [f64]) -> std::ops::Range<usize> {
        debug_assert_eq!(out.len(), self.len());
        let mut max = f64::NEG_INFINITY;
        for (o, (&c, &h)) in out.iter_mut().zip(self.centers.iter().zip(&self.widths)) {
            *o = -h * (s - c) * (s - c);
            max = max.max(*o);
        }
        let mut sum = 0.0;
        let (mut lo, mut hi) = (out.len(), 0);
        for (i, o) in out.iter_mut().enumerate() {
            let a = *o - max;
            *o = if a < -NEGLIGIBLE_EXPONENT {
                0.0
            } else {
                lo = lo.min(i);
                hi = i + 1;
                a.exp()
            };
            sum += *o;
        }
        let scale = s / sum;
        for o in &mut out[lo..hi] {
            *o *= scale;
        }
        // Outside this range every regressor is exactly 0: callers may skip it.
        lo..hi
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regressors_are_a_partition_of_unity_times_s() {
        let b = GaussianBasis::new(50, &CanonicalSystem::new(4.0));
        let mut r = vec![0.0; 50];
        for i in 0..=100 {
            let s = i as f64 / 100.0;
            b.regressors(s, &mut r);
            let sum: f64 = r.iter().sum();
            assert!((sum - s).abs() < 1e-12, "s {s}: sum {sum}");
            assert!(r.iter().all(|v| v.is_finite() && *v >= 0.0));
        }
    }

    #[test]
    fn centres_are_evenly_spaced_in_time() {
        let c = CanonicalSystem::new(4.0);
        let b = GaussianBasis::new(5, &c);
        for (i, &ci) in b.centers.iter().enumerate() {
            assert!((c.time_of_phase(ci) - i as f64 / 4.0).abs() < 1e-12);
        }
    }
}
