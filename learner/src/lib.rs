//! The learning side of the insertion stack (paper sections 3-4):
//!
//! - [`dmp`]: positional and quaternion DMPs and the adaptive DMPs (ADMP) of section 4.3.1;
//! - [`hgcil`]: the hierarchical goal-conditioned skill policy of section 4.3.2;
//! - [`sac`]: Soft Actor-Critic (section 4.4.2) with its replay buffer and checkpoints;
//! - [`env`]: the environment interface SAC trains against, and its implementations;
//! - [`experiment`]: seeds x tasks x methods of training runs and the paper's figures and tables;
//! - [`nn`]: small tch helpers shared by the networks;
//! - [`serve`]: `learner serve`, the HTTP service that runs and watches training runs.

pub mod cli;
pub mod demos;
pub mod dmp;
pub mod env;
pub mod experiment;
pub mod hgcil;
pub mod insertion;
pub mod nn;
pub mod sac;
pub mod serve;
