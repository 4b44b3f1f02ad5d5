//! Experiments (`learner experiment`): the paper's studies as seeds x tasks x methods of
//! `learner train` runs, run locally in parallel processes or emitted as cluster jobs, and the
//! figures and tables of the paper collected from the finished run directories
//! (docs/experiments.md).
//!
//! - [`spec`]: the spec file (`configs/experiments/<name>.toml`) and its expansion into runs;
//! - [`runner`]: `experiment run`, child processes with skip / resume;
//! - [`emit`]: `experiment emit`, a Slurm array job or a Kubernetes Indexed Job;
//! - [`report`] and [`plots`]: `experiment collect`, Markdown tables and PNG figures;
//! - [`rundir`]: what is read from a run directory.

pub mod emit;
pub mod plots;
pub mod report;
pub mod rundir;
pub mod runner;
pub mod spec;

pub use spec::{Plan, PlannedRun, Spec};
