//! Types every process of the insertion stack agrees on.
//!
//! - [`pose`]: SE(3) poses in the robot base frame (metres, unit quaternion x, y, z, w), with the
//!   conversions to and from UR's rotation-vector pose and the pose error used by the control law.
//! - [`messages`]: the `#[repr(C)]` iceoryx2 payloads exchanged by `controller-rt` and `learner`.
//! - [`rtde`]: the wire format of UR's Real-Time Data Exchange, shared by the UR3e client in
//!   `controller-rt` and the emulated controller in `sim`.
//! - [`services`]: the iceoryx2 service names, in one place.
//! - [`config`]: TOML configuration of tasks, the controller and the learner, with validation
//!   errors that name the file, line and field.
//!
//! Units are SI everywhere (m, rad, N, Nm, s); a wrench is the force/torque the environment
//! applies to the tool, expressed in the base frame (as UR's `actual_TCP_force`).

pub mod config;
pub mod messages;
pub mod pose;
pub mod rtde;
pub mod services;

pub use pose::{Pose, PoseError};

use std::path::{Path, PathBuf};

/// The workspace's root directory, for tests that read the repository's own files (configs,
/// demonstrations, scripts): the parent of the `CARGO_MANIFEST_DIR` that `cargo test` sets when
/// it runs a test, else the checkout this crate was compiled in. Run time first: two clones that
/// share one `CARGO_TARGET_DIR` (a CI clone and a working checkout) reuse each other's fresh test
/// binaries, whose compile-time `env!("CARGO_MANIFEST_DIR")` names the other clone.
pub fn workspace_root() -> PathBuf {
    let package_dir = std::env::var_os("CARGO_MANIFEST_DIR")
        .map(PathBuf::from)
        .filter(|dir| dir.join("Cargo.toml").is_file())
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")));
    // Every package of the workspace is one directory below its root.
    package_dir
        .parent()
        .map_or_else(|| package_dir.clone(), Path::to_path_buf)
}

/// Control period of the 500 Hz loop, in seconds.
pub const CONTROL_PERIOD_S: f64 = 0.002;
/// Number of control ticks per 20 Hz RL step (the subgoal and gains are held for these ticks).
pub const TICKS_PER_ACTION: u32 = 25;
/// RL period, in seconds (20 Hz).
pub const ACTION_PERIOD_S: f64 = CONTROL_PERIOD_S * TICKS_PER_ACTION as f64;

#[cfg(test)]
mod workspace_root_tests {
    #[test]
    fn names_the_directory_of_the_workspace_manifest() {
        let manifest = super::workspace_root().join("Cargo.toml");
        let text = std::fs::read_to_string(&manifest)
            .unwrap_or_else(|e| panic!("{}: {e}", manifest.display()));
        assert!(text.contains("[workspace]"), "{}", manifest.display());
    }
}
