//! Adaptive DMPs (paper section 4.3.1; our reading in DESIGN.md).
//!
//! The RL agent's 12 DMP action dimensions `[C (6), delta-omega (6)]`, each in `[-1, 1]`, are
//! mapped per DoF `d` (order x, y, z, rx, ry, rz) to
//!
//! - the coupling term `C_t,d = coupling_scale_d * C_d * s` (phase-gated, added to eq. 3 / 4 as
//!   in eq. 5): a bounded acceleration that deflects the path by about
//!   `coupling_scale_d C_d s / K` (sub-millimetre with the defaults) where the phase is high and
//!   fades out towards the goal: local exploration along the demonstrated path;
//! - a forcing-weight change, read one of two ways (`DmpConfig::omega_mode`):
//!   - `shift` (default): `w_d + delta_d omega_scale_d sigma_d`, with `sigma_d` the standard
//!     deviation of the DoF's fitted weights. It shifts `f_d(s)` by `delta_d omega_scale_d
//!     sigma_d s`, a deflection of the order of the demonstration's own deviation from the
//!     straight line (centimetres for an L insertion) that is largest at the start and fades;
//!   - `scale`: `w_d exp(delta_d omega_scale_d)`. It multiplies the demonstration's deviation
//!     from the spring path by that factor wherever it happens, also late in the phase, where an
//!     L insertion holds the part behind the lip (A4, USB and plug need it; docs/trajectory.md).
//!
//! The coupling term and `shift` fade with the phase, and `scale` changes a forcing term that
//! fades with it, so every variant still reaches the goal. One DMP is fitted per
//! demonstration of the base profile; the adapted profile is the set of their rollouts from the
//! episode's start to the new task's goal with the same parameters.

use super::{CartesianDmp, DmpError, Rollout, RolloutOptions};
use shared::Pose;
use shared::config::{DmpConfig, Method, OmegaMode};

/// Which ADMP components are active (the ablation of section 5.4.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Variant {
    /// Coupling term and weight perturbation (the paper's method).
    #[default]
    Both,
    CouplingOnly,
    OmegaOnly,
    /// New start and goal only.
    Vanilla,
}

impl Variant {
    pub const ALL: [Variant; 4] = [
        Variant::Vanilla,
        Variant::CouplingOnly,
        Variant::OmegaOnly,
        Variant::Both,
    ];

    /// The variant a learner method uses; `None` for methods without DMPs (`demo`, `none`).
    pub fn from_method(m: Method) -> Option<Self> {
        match m {
            Method::Admp => Some(Self::Both),
            Method::CouplingOnly => Some(Self::CouplingOnly),
            Method::OmegaOnly => Some(Self::OmegaOnly),
            Method::Vanilla => Some(Self::Vanilla),
            Method::Demo | Method::None => None,
        }
    }

    pub fn label(self) -> &'static str {
        match self {
            Variant::Both => "both",
            Variant::CouplingOnly => "coupling only",
            Variant::OmegaOnly => "omega only",
            Variant::Vanilla => "vanilla",
        }
    }

    /// Whether SAC's action carries DMP parameters for this variant (the vanilla DMP has none
    /// to learn), which decides the insertion environment's action dimension.
    pub fn learns_dmp_params(self) -> bool {
        self != Variant::Vanilla
    }

    fn uses_coupling(self) -> bool {
        matches!(self, Variant::Both | Variant::CouplingOnly)
    }

    fn uses_omega(self) -> bool {
        matches!(self, Variant::Both | Variant::OmegaOnly)
    }
}

/// The 12-dimensional ADMP parameter, each component in `[-1, 1]` (SAC's output range).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AdmpParams {
    /// C per DoF.
    pub coupling: [f64; 6],
    /// delta-omega per DoF.
    pub omega: [f64; 6],
}

impl AdmpParams {
    /// From the 12 DMP dimensions of the action, `[C (6), delta-omega (6)]`; values are clamped
    /// to `[-1, 1]` (non-finite values become 0).
    pub fn from_action(a: &[f64; 12]) -> Self {
        let c = |v: f64| {
            if v.is_finite() {
                v.clamp(-1.0, 1.0)
            } else {
                0.0
            }
        };
        Self {
            coupling: std::array::from_fn(|i| c(a[i])),
            omega: std::array::from_fn(|i| c(a[6 + i])),
        }
    }

    pub fn to_action(&self) -> [f64; 12] {
        std::array::from_fn(|i| {
            if i < 6 {
                self.coupling[i]
            } else {
                self.omega[i - 6]
            }
        })
    }

    /// Zeroes the components a variant does not use.
    pub fn masked(&self, v: Variant) -> Self {
        Self {
            coupling: if v.uses_coupling() {
                self.coupling
            } else {
                [0.0; 6]
            },
            omega: if v.uses_omega() { self.omega } else { [0.0; 6] },
        }
    }
}

/// The scales of the parameter mapping (from `DmpConfig`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdmpScales {
    /// m / DMP-time^2 (x3), rad / DMP-time^2 (x3).
    pub coupling_scale: [f64; 6],
    /// `Shift`: multiples of each DoF's weight spread; `Scale`: the natural log of the largest
    /// weight factor.
    pub omega_scale: [f64; 6],
    pub omega_mode: OmegaMode,
}

impl From<&DmpConfig> for AdmpScales {
    fn from(c: &DmpConfig) -> Self {
        Self {
            coupling_scale: c.coupling_scale,
            omega_scale: c.omega_scale,
            omega_mode: c.omega_mode,
        }
    }
}

impl Default for AdmpScales {
    fn default() -> Self {
        (&DmpConfig::default()).into()
    }
}

/// Rollout options of one DMP for an ADMP parameter.
pub fn rollout_options(
    dmp: &CartesianDmp,
    start: Pose,
    goal: Pose,
    params: &AdmpParams,
    variant: Variant,
    scales: &AdmpScales,
) -> RolloutOptions {
    let p = params.masked(variant);
    let mut o = RolloutOptions::new(start, goal);
    o.coupling = std::array::from_fn(|d| scales.coupling_scale[d] * p.coupling[d]);
    match scales.omega_mode {
        OmegaMode::Shift => {
            let spread = dmp.weight_spread();
            o.weight_offsets =
                std::array::from_fn(|d| p.omega[d] * scales.omega_scale[d] * spread[d]);
        }
        OmegaMode::Scale => {
            o.weight_scales = std::array::from_fn(|d| (p.omega[d] * scales.omega_scale[d]).exp());
        }
    }
    o
}

/// The base profile as one DMP per demonstration, and what adapts it.
#[derive(Debug, Clone, PartialEq)]
pub struct Admp {
    pub dmps: Vec<CartesianDmp>,
    pub scales: AdmpScales,
}

impl Admp {
    pub fn new(dmps: Vec<CartesianDmp>, scales: AdmpScales) -> Self {
        Self { dmps, scales }
    }

    /// Fits one DMP per demonstration.
    pub fn fit(demos: &[crate::demos::Demonstration], cfg: &DmpConfig) -> Result<Self, DmpError> {
        if demos.is_empty() {
            return Err(DmpError::NoDemonstrations);
        }
        let opts = cfg.into();
        let dmps = demos
            .iter()
            .map(|d| CartesianDmp::fit(std::slice::from_ref(d), &opts))
            .collect::<Result<_, _>>()?;
        Ok(Self::new(dmps, cfg.into()))
    }

    /// The adapted profile P_(n): every demonstration's DMP rolled out from `start` to `goal`
    /// with the same parameters. `edit` may change the rollout options further (tau, dt, ...).
    pub fn adapt(
        &self,
        start: Pose,
        goal: Pose,
        params: &AdmpParams,
        variant: Variant,
        edit: impl Fn(&mut RolloutOptions),
    ) -> Result<Vec<Rollout>, DmpError> {
        self.dmps
            .iter()
            .map(|dmp| {
                let mut o = rollout_options(dmp, start, goal, params, variant, &self.scales);
                edit(&mut o);
                dmp.rollout(&o)
            })
            .collect()
    }
}
