//! The fitted base profile on disk: one JSON file (`learner traj fit` writes it).
//!
//! ```json
//! { "format": "adaptive-insertion/dmp-profile", "version": 1,
//!   "stiffness": 1050.0, "alpha_s": 4.0, "basis_functions": 50, "resample_len": 200,
//!   "coupling_scale": [..6], "omega_mode": "scale", "omega_scale": [..6],
//!   "dmps": [ { "source": "demo1.csv", "duration": 6.2,
//!               "start": [x,y,z,qx,qy,qz,qw], "goal": [..7], "weights": [[..N] x 6] } ] }
//! ```
//! `omega_mode` may be absent: profiles written before it existed used `shift`.
//! Loading validates every field; errors name the file, the line and column of a syntax error,
//! or the field path (`dmps[1].weights[3][7]`) of a bad value.

use super::{Admp, AdmpScales, CartesianDmp};
use serde::{Deserialize, Serialize};
use shared::Pose;
use shared::config::OmegaMode;
use std::path::Path;

pub const FORMAT: &str = "adaptive-insertion/dmp-profile";
pub const VERSION: u32 = 1;

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ProfileFile {
    format: String,
    version: u32,
    stiffness: f64,
    alpha_s: f64,
    basis_functions: usize,
    resample_len: usize,
    coupling_scale: [f64; 6],
    #[serde(default = "shift_before_modes")]
    omega_mode: OmegaMode,
    omega_scale: [f64; 6],
    dmps: Vec<DmpFile>,
}

fn shift_before_modes() -> OmegaMode {
    OmegaMode::Shift
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct DmpFile {
    source: String,
    duration: f64,
    start: [f64; 7],
    goal: [f64; 7],
    weights: Vec<Vec<f64>>,
}

/// A profile that could not be written or read.
#[derive(Debug, thiserror::Error)]
#[error("{file}{location}: {message}")]
pub struct ModelError {
    pub file: String,
    /// `:line:column` of a syntax error, or ` field `path`` of a bad value (may be empty).
    pub location: String,
    pub message: String,
}

/// A fitted profile with the names of the demonstrations it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct Profile {
    pub admp: Admp,
    pub sources: Vec<String>,
}

impl Profile {
    /// Writes the profile as JSON (temporary file, then rename).
    pub fn save(&self, path: &Path) -> Result<(), ModelError> {
        let first = self.admp.dmps.first();
        let file = ProfileFile {
            format: FORMAT.into(),
            version: VERSION,
            stiffness: first.map_or(0.0, |d| d.stiffness),
            alpha_s: first.map_or(0.0, |d| d.alpha_s()),
            basis_functions: first.map_or(0, |d| d.basis_functions()),
            resample_len: first.map_or(0, |d| d.resample_len),
            coupling_scale: self.admp.scales.coupling_scale,
            omega_mode: self.admp.scales.omega_mode,
            omega_scale: self.admp.scales.omega_scale,
            dmps: self
                .admp
                .dmps
                .iter()
                .zip(self.sources.iter().chain(std::iter::repeat(&String::new())))
                .map(|(d, s)| DmpFile {
                    source: s.clone(),
                    duration: d.duration,
                    start: d.start.to_array(),
                    goal: d.goal.to_array(),
                    weights: d.weights.to_vec(),
                })
                .collect(),
        };
        let err = |message: String| ModelError {
            file: path.display().to_string(),
            location: String::new(),
            message,
        };
        let text = serde_json::to_string_pretty(&file).map_err(|e| err(e.to_string()))?;
        crate::demos::write_atomic(path, text.as_bytes())
            .map_err(|e| err(format!("cannot write: {e}")))
    }

    pub fn load(path: &Path) -> Result<Self, ModelError> {
        let text = std::fs::read_to_string(path).map_err(|e| ModelError {
            file: path.display().to_string(),
            location: String::new(),
            message: format!("cannot read: {e}"),
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses and validates profile JSON; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Self, ModelError> {
        let f: ProfileFile = serde_json::from_str(text).map_err(|e| ModelError {
            file: file.into(),
            location: format!(":{}:{}", e.line(), e.column()),
            message: e.to_string(),
        })?;
        let bad = |field: String, message: String| ModelError {
            file: file.into(),
            location: format!(": field `{field}`"),
            message,
        };
        if f.format != FORMAT {
            return Err(bad(
                "format".into(),
                format!("`{}`, expected `{FORMAT}`", f.format),
            ));
        }
        if f.version != VERSION {
            return Err(bad(
                "version".into(),
                format!("{} is not supported (expected {VERSION})", f.version),
            ));
        }
        let pos = |field: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(bad(field.into(), format!("{v} must be positive")))
            }
        };
        pos("stiffness", f.stiffness)?;
        pos("alpha_s", f.alpha_s)?;
        if f.basis_functions < 2 {
            return Err(bad(
                "basis_functions".into(),
                format!("{} < 2", f.basis_functions),
            ));
        }
        if f.resample_len < 2 {
            return Err(bad(
                "resample_len".into(),
                format!("{} < 2", f.resample_len),
            ));
        }
        for (name, arr) in [
            ("coupling_scale", &f.coupling_scale),
            ("omega_scale", &f.omega_scale),
        ] {
            if let Some(i) = arr.iter().position(|v| !(v.is_finite() && *v >= 0.0)) {
                return Err(bad(
                    format!("{name}[{i}]"),
                    format!("{} must be finite and >= 0", arr[i]),
                ));
            }
        }
        if f.dmps.is_empty() {
            return Err(bad("dmps".into(), "no DMPs".into()));
        }
        let mut dmps = Vec::with_capacity(f.dmps.len());
        let mut sources = Vec::with_capacity(f.dmps.len());
        for (k, d) in f.dmps.into_iter().enumerate() {
            pos(&format!("dmps[{k}].duration"), d.duration)?;
            let pose = |name: &str, a: [f64; 7]| {
                Pose::from_array(a)
                    .map_err(|e| bad(format!("dmps[{k}].{name}"), e.to_string()))
                    .map(|p| {
                        // Keep the stored bits (from_array renormalises, which may change the last
                        // digit): a saved profile must load back exactly.
                        let q = nalgebra::Quaternion::new(a[6], a[3], a[4], a[5]);
                        if (q.norm() - 1.0).abs() < 1e-12 {
                            Pose::new(p.position, nalgebra::UnitQuaternion::new_unchecked(q))
                        } else {
                            p
                        }
                    })
            };
            let start = pose("start", d.start)?;
            let goal = pose("goal", d.goal)?;
            if d.weights.len() != 6 {
                return Err(bad(
                    format!("dmps[{k}].weights"),
                    format!("{} rows, expected 6", d.weights.len()),
                ));
            }
            for (dof, row) in d.weights.iter().enumerate() {
                if row.len() != f.basis_functions {
                    return Err(bad(
                        format!("dmps[{k}].weights[{dof}]"),
                        format!(
                            "{} weights, basis_functions is {}",
                            row.len(),
                            f.basis_functions
                        ),
                    ));
                }
                if let Some(i) = row.iter().position(|v| !v.is_finite()) {
                    return Err(bad(
                        format!("dmps[{k}].weights[{dof}][{i}]"),
                        "not finite".into(),
                    ));
                }
            }
            let weights: [Vec<f64>; 6] = d.weights.try_into().expect("checked 6 rows");
            dmps.push(CartesianDmp::from_parts(
                f.alpha_s,
                f.stiffness,
                weights,
                start,
                goal,
                d.duration,
                f.resample_len,
            ));
            sources.push(d.source);
        }
        Ok(Self {
            admp: Admp::new(
                dmps,
                AdmpScales {
                    coupling_scale: f.coupling_scale,
                    omega_scale: f.omega_scale,
                    omega_mode: f.omega_mode,
                },
            ),
            sources,
        })
    }
}
