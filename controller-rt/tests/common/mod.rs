//! Helpers shared by the integration tests of controller-rt.
pub mod counting_alloc;
