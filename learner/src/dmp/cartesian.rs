//! The 6-DoF DMP of the paper: three positional DMPs in the Park 2008 form (eq. 3) and one
//! quaternion DMP (eq. 4, Ude 2014), all driven by one canonical system.
//!
//! Time. A DMP runs in *DMP time*: the demonstration spans `t in [0, 1]` at `tau = 1` (the
//! paper's choice, section 4.3.1), whatever its duration in seconds; the fitted DMP remembers that
//! duration and reports rollouts in seconds again (`t_s = t * duration`). `tau > 1` slows the
//! motion down by that factor.
//!
//! Equations, per DoF `d`, with `s = exp(-alpha t / tau)` and `f_d(s) = s sum w_i psi_i / sum psi_i`:
//!
//! - position (eq. 3, with the coupling term of eq. 5):
//!   `tau v' = K [(g - x) - (g - x0) s + f(s)] - D v + C_t`, `tau x' = v`;
//! - orientation (eq. 4): `tau eta' = K [2 log(g * conj(q)) + f(s)] - D eta + C_t`,
//!   `tau q' = 1/2 eta~ * q`. The forcing term is multiplied by K as in eq. 3, which is eq. 4 with
//!   its weights rescaled by K; it puts all weights in m or rad, so one ridge constant and the
//!   ADMP weight perturbation (a multiple of the weights' spread) mean the same for every DoF.
//!
//! `D = 2 sqrt(K)` (critically damped). The coupling term is phase-gated, `C_t = C s`, so it
//! vanishes with the forcing term and the goal is still reached (DESIGN.md).
//!
//! Integrator. Classical RK4 on the state `(x, v, phi, eta)` in R^12, where
//! `phi = 2 log(g * conj(q))` is the orientation in the goal chart (see [`super::so3`]); the
//! phase is evaluated exactly. Each output sample is reached in `substeps` RK4 steps. With the
//! defaults (K = 1050, 200 samples, 4 substeps, h = 1.25e-3 DMP time) `h sqrt(K) = 0.04`, deep in
//! RK4's accurate range: halving the step changes a rollout by ~1e-9 m (tested).

use super::so3;
use super::{CanonicalSystem, GaussianBasis};
use crate::demos::Demonstration;
use nalgebra::{DMatrix, Vector3};
use shared::Pose;

/// Why a DMP could not be fitted or rolled out.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DmpError {
    #[error("no demonstrations to fit")]
    NoDemonstrations,
    #[error(
        "{demo}: {samples} samples is fewer than the {basis} basis functions (lines 2..{last})",
        last = samples + 1
    )]
    TooFewSamples {
        demo: String,
        samples: usize,
        basis: usize,
    },
    #[error("{demo}: {message}")]
    BadDemonstration { demo: String, message: String },
    #[error("the weight regression is singular (ridge {ridge}); raise `dmp.ridge`")]
    Singular { ridge: f64 },
    #[error("invalid rollout option `{field}`: {message}")]
    BadOption {
        field: &'static str,
        message: String,
    },
    #[error("the rollout diverged (non-finite state at t = {t})")]
    Diverged { t: f64 },
}

/// Fit settings: the `shared::config::DmpConfig` fields a fit uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitOptions {
    pub basis_functions: usize,
    /// K; D = 2 sqrt(K).
    pub stiffness: f64,
    pub alpha_s: f64,
    pub resample_len: usize,
    /// Ridge lambda added to the mean-normalised Gram matrix (regressors are in [0, 1]).
    pub ridge: f64,
}

impl From<&shared::config::DmpConfig> for FitOptions {
    fn from(c: &shared::config::DmpConfig) -> Self {
        Self {
            basis_functions: c.basis_functions as usize,
            stiffness: c.stiffness,
            alpha_s: c.alpha_s,
            resample_len: c.resample_len as usize,
            ridge: c.ridge,
        }
    }
}

impl Default for FitOptions {
    fn default() -> Self {
        (&shared::config::DmpConfig::default()).into()
    }
}

/// A fitted 6-DoF DMP.
#[derive(Debug, Clone, PartialEq)]
pub struct CartesianDmp {
    pub(crate) canonical: CanonicalSystem,
    pub(crate) basis: GaussianBasis,
    /// K (1 / DMP time^2).
    pub stiffness: f64,
    /// D = 2 sqrt(K).
    pub damping: f64,
    /// Forcing weights per DoF `[x, y, z, rx, ry, rz]`, m or rad.
    pub weights: [Vec<f64>; 6],
    /// Start and goal of the (first) demonstration, base frame.
    pub start: Pose,
    pub goal: Pose,
    /// Duration of the demonstration at tau = 1, s (mean over the demonstrations fitted).
    pub duration: f64,
    /// Samples the demonstrations were resampled to; the default rollout uses the same spacing.
    pub resample_len: usize,
}

/// What a rollout changes with respect to the demonstration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RolloutOptions {
    pub start: Pose,
    pub goal: Pose,
    /// Temporal scale (paper: 1).
    pub tau: f64,
    /// DMP time between output samples; `None`: the spacing of the resampled demonstration.
    pub dt: Option<f64>,
    /// RK4 steps per output sample.
    pub substeps: u32,
    /// Rollout length in units of `tau` (1 = the demonstration's duration; the last sample is the
    /// first one at or past it). Past 1 the phase keeps
    /// decaying, and with it the remainder `(g - x0) s` of eq. 3 and the forcing term: at 2 the
    /// phase is 3.4e-4, so the default reaches a moved goal to ~0.01 mm (at 1.5 it would be
    /// 0.25 %, about 0.1-0.2 mm for a goal moved by a few centimetres).
    pub horizon: f64,
    /// Coupling amplitude `C` per DoF (the term added is `C s`): m / DMP-time^2 for x, y, z,
    /// rad / DMP-time^2 for the rotations. A constant `C` deflects the path by about `C s / K`.
    pub coupling: [f64; 6],
    /// Added to every forcing weight of a DoF (m or rad); shifts `f_d(s)` by `offset_d s`.
    pub weight_offsets: [f64; 6],
    /// Multiplies every forcing weight of a DoF (before the offset is added); scales `f_d(s)`.
    pub weight_scales: [f64; 6],
}

impl RolloutOptions {
    /// Plain rollout from `start` to `goal` (tau 1, no coupling, no weight change).
    pub fn new(start: Pose, goal: Pose) -> Self {
        Self {
            start,
            goal,
            tau: 1.0,
            dt: None,
            substeps: 4,
            horizon: 2.0,
            coupling: [0.0; 6],
            weight_offsets: [0.0; 6],
            weight_scales: [1.0; 6],
        }
    }
}

/// A rolled-out trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct Rollout {
    /// Sample times, s (DMP time times the demonstration's duration).
    pub times: Vec<f64>,
    pub poses: Vec<Pose>,
    /// Phase at each sample.
    pub phases: Vec<f64>,
}

impl Rollout {
    /// As a demonstration (for fitting, HGCIL or writing to CSV).
    pub fn to_demonstration(&self, source: impl Into<String>) -> Demonstration {
        Demonstration {
            source: source.into(),
            times: self.times.clone(),
            poses: self.poses.clone(),
        }
    }
}

/// Central differences inside, one-sided at the ends (as numpy's `gradient`).
fn gradient(values: &[Vector3<f64>], h: f64) -> Vec<Vector3<f64>> {
    let n = values.len();
    (0..n)
        .map(|i| {
            if i == 0 {
                (values[1] - values[0]) / h
            } else if i == n - 1 {
                (values[n - 1] - values[n - 2]) / h
            } else {
                (values[i + 1] - values[i - 1]) / (2.0 * h)
            }
        })
        .collect()
}

/// One resampled demonstration's forcing-term targets per DoF, and its phases.
struct Targets {
    phases: Vec<f64>,
    f: Vec<[f64; 6]>,
}

fn forcing_targets(
    poses: &[Pose],
    canonical: &CanonicalSystem,
    k: f64,
    d: f64,
) -> Result<Targets, String> {
    let n = poses.len();
    let h = 1.0 / (n - 1) as f64;
    let x0 = poses[0].position;
    let g = poses[n - 1].position;
    let gq = poses[n - 1].orientation;
    let x: Vec<Vector3<f64>> = poses.iter().map(|p| p.position).collect();
    let xd = gradient(&x, h);
    let xdd = gradient(&xd, h);
    let mut phi: Vec<Vector3<f64>> = poses
        .iter()
        .map(|p| so3::to_chart(&p.orientation, &gq))
        .collect();
    so3::unwrap(&mut phi);
    if let Some(i) = phi
        .iter()
        .position(|p| p.norm() > 1.9 * std::f64::consts::PI)
    {
        return Err(format!(
            "sample {i} is {:.1} deg from the goal orientation, past the range of the orientation \
             DMP",
            phi[i].norm().to_degrees()
        ));
    }
    let phid = gradient(&phi, h);
    // eta = tau omega with omega the base-frame angular velocity, omega = -J_r(phi) phi'.
    let eta: Vec<Vector3<f64>> = phi
        .iter()
        .zip(&phid)
        .map(|(p, pd)| -(so3::right_jacobian(p) * pd))
        .collect();
    let etad = gradient(&eta, h);
    let mut phases = Vec::with_capacity(n);
    let mut f = Vec::with_capacity(n);
    for i in 0..n {
        let s = canonical.phase(i as f64 * h, 1.0);
        let fp = (xdd[i] + xd[i] * d) / k - (g - x[i]) + (g - x0) * s;
        let fr = (etad[i] + eta[i] * d) / k - phi[i];
        phases.push(s);
        f.push([fp.x, fp.y, fp.z, fr.x, fr.y, fr.z]);
    }
    Ok(Targets { phases, f })
}

impl CartesianDmp {
    /// Fits one DMP to one or several demonstrations: each is resampled to
    /// `opts.resample_len` samples, its forcing-term targets are computed against its own start
    /// and goal, and the weights solve the ridge least-squares problem over all samples of all
    /// demonstrations (one Gram matrix, shared by the six DoF because the basis depends only on
    /// the phase). Start, goal and duration are those of the first demonstration (the duration is
    /// the mean).
    pub fn fit(demos: &[Demonstration], opts: &FitOptions) -> Result<Self, DmpError> {
        let first = demos.first().ok_or(DmpError::NoDemonstrations)?;
        let nb = opts.basis_functions;
        if nb < 2 {
            return Err(DmpError::BadOption {
                field: "basis_functions",
                message: format!("{nb} < 2"),
            });
        }
        if opts.resample_len < nb.max(3) {
            return Err(DmpError::BadOption {
                field: "resample_len",
                message: format!(
                    "{} is fewer than the {nb} basis functions",
                    opts.resample_len
                ),
            });
        }
        let canonical = CanonicalSystem::new(opts.alpha_s);
        let basis = GaussianBasis::new(nb, &canonical);
        let k = opts.stiffness;
        let d = 2.0 * k.sqrt();
        let mut gram = DMatrix::<f64>::zeros(nb, nb);
        let mut rhs = DMatrix::<f64>::zeros(nb, 6);
        let mut r = vec![0.0; nb];
        let mut rows = 0usize;
        for demo in demos {
            if demo.len() < nb {
                return Err(DmpError::TooFewSamples {
                    demo: demo.source.clone(),
                    samples: demo.len(),
                    basis: nb,
                });
            }
            if demo.duration() <= 0.0 || !demo.duration().is_finite() {
                return Err(DmpError::BadDemonstration {
                    demo: demo.source.clone(),
                    message: format!("duration {} s is not positive", demo.duration()),
                });
            }
            let poses = demo.resampled(opts.resample_len);
            let targets = forcing_targets(&poses, &canonical, k, d).map_err(|message| {
                DmpError::BadDemonstration {
                    demo: demo.source.clone(),
                    message,
                }
            })?;
            for (s, f) in targets.phases.iter().zip(&targets.f) {
                basis.regressors(*s, &mut r);
                for i in 0..nb {
                    if r[i] == 0.0 {
                        continue;
                    }
                    for j in i..nb {
                        gram[(i, j)] += r[i] * r[j];
                    }
                    for (dof, fd) in f.iter().enumerate() {
                        rhs[(i, dof)] += r[i] * fd;
                    }
                }
                rows += 1;
            }
        }
        let scale = 1.0 / rows as f64;
        for i in 0..nb {
            for j in i..nb {
                let v = gram[(i, j)] * scale;
                gram[(i, j)] = v;
                gram[(j, i)] = v;
            }
            gram[(i, i)] += opts.ridge;
        }
        rhs *= scale;
        let chol = gram
            .cholesky()
            .ok_or(DmpError::Singular { ridge: opts.ridge })?;
        let w = chol.solve(&rhs);
        let weights: [Vec<f64>; 6] =
            std::array::from_fn(|dof| w.column(dof).iter().copied().collect());
        if weights.iter().flatten().any(|v| !v.is_finite()) {
            return Err(DmpError::Singular { ridge: opts.ridge });
        }
        let duration = demos.iter().map(Demonstration::duration).sum::<f64>() / demos.len() as f64;
        Ok(Self {
            canonical,
            basis,
            stiffness: k,
            damping: d,
            weights,
            start: first.poses[0],
            goal: *first.poses.last().expect("checked non-empty"),
            duration,
            resample_len: opts.resample_len,
        })
    }

    /// Builds a DMP from stored parts (see [`super::model`]); the parts are validated there.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn from_parts(
        alpha_s: f64,
        stiffness: f64,
        weights: [Vec<f64>; 6],
        start: Pose,
        goal: Pose,
        duration: f64,
        resample_len: usize,
    ) -> Self {
        let canonical = CanonicalSystem::new(alpha_s);
        let basis = GaussianBasis::new(weights[0].len(), &canonical);
        Self {
            canonical,
            basis,
            stiffness,
            damping: 2.0 * stiffness.sqrt(),
            weights,
            start,
            goal,
            duration,
            resample_len,
        }
    }

    pub fn alpha_s(&self) -> f64 {
        self.canonical.alpha
    }

    pub fn basis_functions(&self) -> usize {
        self.basis.len()
    }

    /// Standard deviation of each DoF's weights (m or rad): the scale of ADMP's weight
    /// perturbation.
    pub fn weight_spread(&self) -> [f64; 6] {
        std::array::from_fn(|d| {
            let w = &self.weights[d];
            let mean = w.iter().sum::<f64>() / w.len() as f64;
            (w.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / w.len() as f64).sqrt()
        })
    }

    /// Reproduces the demonstration (its own start and goal).
    pub fn reproduce(&self) -> Result<Rollout, DmpError> {
        self.rollout(&RolloutOptions::new(self.start, self.goal))
    }

    /// Integrates the DMP (see the module docs for the equations and the integrator).
    pub fn rollout(&self, o: &RolloutOptions) -> Result<Rollout, DmpError> {
        let bad = |field, message: String| Err(DmpError::BadOption { field, message });
        if !(o.tau.is_finite() && o.tau > 0.0) {
            return bad("tau", format!("{} must be positive", o.tau));
        }
        if !(o.horizon.is_finite() && o.horizon > 0.0) {
            return bad("horizon", format!("{} must be positive", o.horizon));
        }
        if o.substeps == 0 {
            return bad("substeps", "must be at least 1".into());
        }
        let dt = o.dt.unwrap_or(1.0 / (self.resample_len.max(2) - 1) as f64);
        if !(dt.is_finite() && dt > 0.0) {
            return bad("dt", format!("{dt} must be positive"));
        }
        if o.coupling
            .iter()
            .chain(&o.weight_offsets)
            .chain(&o.weight_scales)
            .any(|v| !v.is_finite())
        {
            return bad(
                "coupling/weight_offsets/weight_scales",
                "must be finite".into(),
            );
        }
        let t_end = o.horizon * o.tau;
        // Samples at k dt (k = 0, 1, ...) up to the first one at or past the horizon, so that
        // rollouts with dt and dt / 2 share every other sample.
        let intervals = ((t_end / dt - 1e-9).ceil() as usize).max(1);
        if intervals > 50_000_000 {
            return bad("dt", format!("{dt} gives {intervals} samples"));
        }
        let h = dt / f64::from(o.substeps);

        let sys = System::new(self, o);
        let mut y = sys.initial_state();
        let mut out = Rollout {
            times: Vec::with_capacity(intervals + 1),
            poses: Vec::with_capacity(intervals + 1),
            phases: Vec::with_capacity(intervals + 1),
        };
        let mut r = vec![0.0; self.basis.len()];
        let push = |t: f64, y: &State, out: &mut Rollout| {
            out.times.push(t * self.duration);
            out.poses.push(sys.pose(y));
            out.phases.push(self.canonical.phase(t, o.tau));
        };
        push(0.0, &y, &mut out);
        let mut f_now = sys.forcing(0.0, &mut r);
        for step in 0..intervals {
            for sub in 0..o.substeps {
                let t = step as f64 * dt + f64::from(sub) * h;
                let f_mid = sys.forcing(t + 0.5 * h, &mut r);
                let f_end = sys.forcing(t + h, &mut r);
                let k1 = sys.derivative(&y, &f_now);
                let k2 = sys.derivative(&axpy(&y, 0.5 * h, &k1), &f_mid);
                let k3 = sys.derivative(&axpy(&y, 0.5 * h, &k2), &f_mid);
                let k4 = sys.derivative(&axpy(&y, h, &k3), &f_end);
                for i in 0..12 {
                    y[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
                }
                f_now = f_end;
            }
            let t = (step + 1) as f64 * dt;
            if y.iter().any(|v| !v.is_finite()) {
                return Err(DmpError::Diverged { t });
            }
            push(t, &y, &mut out);
        }
        Ok(out)
    }
}

type State = [f64; 12];

fn axpy(y: &State, a: f64, k: &State) -> State {
    std::array::from_fn(|i| y[i] + a * k[i])
}

/// The ODE of one rollout, with everything constant precomputed.
struct System<'a> {
    dmp: &'a CartesianDmp,
    o: &'a RolloutOptions,
    x0: Vector3<f64>,
    g: Vector3<f64>,
}

/// Forcing-related values at one instant: phase and `K f_d(s) + C_d s` per DoF.
struct Drive {
    s: f64,
    push: [f64; 6],
}

impl<'a> System<'a> {
    fn new(dmp: &'a CartesianDmp, o: &'a RolloutOptions) -> Self {
        Self {
            dmp,
            o,
            x0: o.start.position,
            g: o.goal.position,
        }
    }

    fn initial_state(&self) -> State {
        let phi = so3::to_chart(&self.o.start.orientation, &self.o.goal.orientation);
        let mut y = [0.0; 12];
        y[0..3].copy_from_slice(self.x0.as_slice());
        y[6..9].copy_from_slice(phi.as_slice());
        y
    }

    fn pose(&self, y: &State) -> Pose {
        let phi = Vector3::new(y[6], y[7], y[8]);
        Pose::new(
            Vector3::new(y[0], y[1], y[2]),
            so3::from_chart(&phi, &self.o.goal.orientation),
        )
    }

    fn forcing(&self, t: f64, r: &mut [f64]) -> Drive {
        let s = self.dmp.canonical.phase(t, self.o.tau);
        let active = self.dmp.basis.regressors(s, r);
        let k = self.dmp.stiffness;
        let push = std::array::from_fn(|d| {
            let f: f64 = self.dmp.weights[d][active.clone()]
                .iter()
                .zip(&r[active.clone()])
                .map(|(w, r)| w * r)
                .sum();
            // sum_i r_i = s, so adding an offset to every weight adds offset * s to f.
            k * (self.o.weight_scales[d] * f + self.o.weight_offsets[d] * s)
                + self.o.coupling[d] * s
        });
        Drive { s, push }
    }

    fn derivative(&self, y: &State, drive: &Drive) -> State {
        let (k, d, tau) = (self.dmp.stiffness, self.dmp.damping, self.o.tau);
        let s = drive.s;
        let mut dy = [0.0; 12];
        for i in 0..3 {
            let (x, v) = (y[i], y[3 + i]);
            dy[i] = v / tau;
            dy[3 + i] = (k * ((self.g[i] - x) - (self.g[i] - self.x0[i]) * s) + drive.push[i]
                - d * v)
                / tau;
        }
        let phi = Vector3::new(y[6], y[7], y[8]);
        let eta = Vector3::new(y[9], y[10], y[11]);
        let phid = -so3::right_jacobian_inverse_times(&phi, &eta) / tau;
        for i in 0..3 {
            dy[6 + i] = phid[i];
            dy[9 + i] = (k * phi[i] + drive.push[3 + i] - d * eta[i]) / tau;
        }
        dy
    }
}
