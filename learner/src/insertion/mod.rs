//! The insertion task as a learning problem (paper sections 4.2, 4.4.2, 5.2): the reward of
//! eq. 7, the modular learning strategy of Algorithm 1, and the training metrics the paper
//! reports (steps to converge, collision percentage); environment construction shared by
//! training and evaluation (`local` in-process or `ipc` through controller-rt), and the
//! evaluation protocol of Table 1.

pub mod build;
pub mod env;
pub mod eval;
pub mod il_agent;
pub mod ipc_env;
pub mod metrics;
pub mod modular;
pub(crate) mod retreat;
pub mod reward;
pub mod run;
pub mod starts;
pub mod subgoal;
pub mod trace;
pub mod validation;
