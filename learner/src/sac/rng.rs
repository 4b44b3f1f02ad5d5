//! The seeded random streams of a SAC run, in a form a checkpoint can store exactly.
//!
//! All randomness of training (exploration before `learning_starts`, the policy's Gaussian
//! noise, replay sampling, network initialisation) comes from ChaCha8 streams owned by Rust,
//! not from libtorch's global generator, so a run is reproducible from its seed and a resumed
//! run continues the very same streams.

use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// A ChaCha8 stream with a serialisable position.
#[derive(Debug, Clone)]
pub struct Stream(ChaCha8Rng);

/// Where a [`Stream`] stands: enough to rebuild it bit for bit.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct StreamState {
    pub seed: [u8; 32],
    pub stream: u64,
    /// Word position as a decimal string (u128 does not fit JSON numbers).
    pub word_pos: String,
}

impl Stream {
    /// Stream number `id` of `seed`: distinct ids give independent streams.
    pub fn new(seed: u64, id: u64) -> Self {
        let mut r = ChaCha8Rng::seed_from_u64(seed);
        r.set_stream(id);
        Self(r)
    }

    pub fn state(&self) -> StreamState {
        StreamState {
            seed: self.0.get_seed(),
            stream: self.0.get_stream(),
            word_pos: self.0.get_word_pos().to_string(),
        }
    }

    pub fn from_state(s: &StreamState) -> Result<Self, std::num::ParseIntError> {
        let mut r = ChaCha8Rng::from_seed(s.seed);
        r.set_stream(s.stream);
        r.set_word_pos(s.word_pos.parse::<u128>()?);
        Ok(Self(r))
    }

    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.0.random::<f32>()
    }

    /// Uniform index in [0, n).
    pub fn index(&mut self, n: usize) -> usize {
        self.0.random_range(0..n)
    }

    /// Fills `out` with standard normal samples (rand_distr's ziggurat: one 64-bit draw per
    /// sample almost always, about 4x faster than Box-Muller's logarithm and sine; a SAC update
    /// draws 2 x 256 x 26 of them).
    pub fn fill_normal(&mut self, out: &mut [f32]) {
        for x in out.iter_mut() {
            *x = self.0.sample(StandardNormal);
        }
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn state_round_trip_continues_the_stream() {
        let mut a = Stream::new(5, 2);
        for _ in 0..37 {
            a.next_u64();
        }
        let mut b = Stream::from_state(&a.state()).unwrap();
        for _ in 0..100 {
            assert_eq!(a.next_u64(), b.next_u64());
        }
    }

    #[test]
    fn normals_have_unit_moments() {
        let mut s = Stream::new(1, 0);
        let mut v = vec![0.0f32; 100_001];
        s.fill_normal(&mut v);
        let n = v.len() as f64;
        let mean = v.iter().map(|&x| f64::from(x)).sum::<f64>() / n;
        let var = v
            .iter()
            .map(|&x| (f64::from(x) - mean).powi(2))
            .sum::<f64>()
            / n;
        assert!(
            mean.abs() < 0.01 && (var - 1.0).abs() < 0.02,
            "{mean} {var}"
        );
    }
}
