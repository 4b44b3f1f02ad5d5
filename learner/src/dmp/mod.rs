//! Dynamical movement primitives (paper section 3.2) and adaptive DMPs (section 4.3.1).
//!
//! - [`CanonicalSystem`] and [`GaussianBasis`]: the phase `s` and the forcing term of eq. 2,
//!   shared by all DoF;
//! - [`CartesianDmp`]: 3 positional DMPs in the Park 2008 form (eq. 3) and a quaternion DMP
//!   (eq. 4, Ude 2014), with the coupling term of eq. 5; ridge least-squares fit from one or more
//!   demonstrations; rollout with a new start, goal, tau, coupling and weight offsets, integrated
//!   with RK4 in a goal chart for the orientation (module docs of [`cartesian`]);
//! - [`Admp`]: the 12-dimensional ADMP parameter and the adapted profile from k demonstrations;
//! - [`Profile`]: a fitted base profile on disk (JSON).

mod admp;
mod basis;
mod canonical;
pub mod cartesian;
mod model;
pub mod so3;

pub use admp::{Admp, AdmpParams, AdmpScales, Variant, rollout_options};
pub use basis::GaussianBasis;
pub use canonical::CanonicalSystem;
pub use cartesian::{CartesianDmp, DmpError, FitOptions, Rollout, RolloutOptions};
pub use model::{ModelError, Profile};
