//! How poses enter and leave the skill-policy network.
//!
//! A pose is encoded as its position (m) and the rotation vector of its orientation relative to
//! a reference orientation `q_ref` stored with the model (rad): UR tool orientations sit near a
//! rotation of pi, where a plain rotation vector flips sign; relative to the demonstrations' own
//! goal orientation it is small and continuous. The network predicts the step to the subgoal,
//! `[p_l - p, log(q_l * conj(q))]` (base frame), rather than p_l itself, so a fixed point at the
//! goal is exactly representable.

use nalgebra::UnitQuaternion;
use serde::{Deserialize, Serialize};
use shared::Pose;
use shared::pose::rotation_vector;

/// `[x, y, z, r_x, r_y, r_z]` with `r = log(q * conj(q_ref))`.
pub fn encode(p: &Pose, q_ref: &UnitQuaternion<f64>) -> [f64; 6] {
    let r = rotation_vector(&(p.orientation * q_ref.inverse()));
    [p.position.x, p.position.y, p.position.z, r.x, r.y, r.z]
}

/// The step from `p` to `target` (what the network predicts).
pub fn step(p: &Pose, target: &Pose) -> [f64; 6] {
    p.error_to(target)
}

/// Applies a predicted step (the inverse of [`step`]).
pub fn apply(p: &Pose, step: &[f64; 6]) -> Pose {
    p.integrate_twist(step, 1.0)
}

/// Scales a 3-vector part of a step (its translation or its rotation vector) down to length
/// `max` if it is longer, keeping its direction.
pub fn shorten_to(part: &mut [f64], max: f64) {
    let n = (part[0] * part[0] + part[1] * part[1] + part[2] * part[2]).sqrt();
    if n > max && n > 0.0 {
        part.iter_mut().for_each(|v| *v *= max / n);
    }
}

/// Per-column mean and per-group scale: the three position columns share one scale and the three
/// rotation columns another (the RMS deviation over the group), so that a direction in which the
/// demonstrations barely vary is not blown up into huge normalised inputs when a perturbed pose
/// leaves it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    pub mean: Vec<f64>,
    pub scale: Vec<f64>,
}

impl Normalizer {
    /// Statistics of `rows` (each `width` long, width a multiple of 3).
    pub fn fit(rows: &[f64], width: usize) -> Self {
        assert!(width.is_multiple_of(3) && !rows.is_empty() && rows.len().is_multiple_of(width));
        let n = (rows.len() / width) as f64;
        let mut mean = vec![0.0; width];
        for r in rows.chunks(width) {
            for (m, v) in mean.iter_mut().zip(r) {
                *m += v / n;
            }
        }
        let mut var = vec![0.0; width];
        for r in rows.chunks(width) {
            for ((s, v), m) in var.iter_mut().zip(r).zip(&mean) {
                *s += (v - m).powi(2) / n;
            }
        }
        let scale = (0..width)
            .map(|c| {
                let g = c / 3 * 3;
                let rms = ((var[g] + var[g + 1] + var[g + 2]) / 3.0).sqrt();
                // Floor: 0.1 mm or 0.1 mrad, whichever unit the group is in.
                rms.max(1e-4)
            })
            .collect();
        Self { mean, scale }
    }

    pub fn width(&self) -> usize {
        self.mean.len()
    }

    pub fn normalize(&self, v: &[f64], out: &mut [f32]) {
        for (i, o) in out.iter_mut().enumerate() {
            *o = ((v[i] - self.mean[i]) / self.scale[i]) as f32;
        }
    }

    pub fn denormalize(&self, v: &[f32], out: &mut [f64]) {
        for (i, o) in out.iter_mut().enumerate() {
            *o = f64::from(v[i]) * self.scale[i] + self.mean[i];
        }
    }

    /// All entries finite, scales positive, lengths equal to `width`.
    pub fn check(&self, width: usize) -> Result<(), String> {
        if self.mean.len() != width || self.scale.len() != width {
            return Err(format!(
                "{} means and {} scales, expected {width}",
                self.mean.len(),
                self.scale.len()
            ));
        }
        if let Some(i) = self.mean.iter().position(|v| !v.is_finite()) {
            return Err(format!("mean[{i}] is not finite"));
        }
        if let Some(i) = self.scale.iter().position(|v| !(v.is_finite() && *v > 0.0)) {
            return Err(format!("scale[{i}] = {} must be positive", self.scale[i]));
        }
        Ok(())
    }
}
