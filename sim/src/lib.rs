//! rapier3d simulation of the insertion task classes (paper section 5, Figure 5): a UR3e-like
//! position-controlled flange (servo model), a compliant wrist whose deflection is the
//! force/torque reading, the part, and the fixture with clearances of at most 1 mm.
//!
//! - [`load_task`]: `configs/tasks/<name>.toml`, validated.
//! - [`Sim`]: one cell; [`Sim::step`] advances one 2 ms control tick.
//! - [`expert`]: the scripted expert and RTDE-recorder CSV demonstrations.
//! - [`render`]: PNG of a task's geometry and trajectories.
//!
//! Frames: poses are TCP poses in the robot base frame (m, z up); the TCP is the part's reference
//! point (centre of the stem's bottom face). See `docs/sim.md`.

pub mod cell;
pub mod emulator;
pub mod expert;
pub mod geometry;
pub mod planner;
pub mod render;
pub mod sensor;
pub mod servo;

pub use cell::{GroundTruth, Sensors, Sim, Snapshot};
pub use shared::config::TaskConfig;

use std::path::{Path, PathBuf};

/// The workspace's `configs/tasks` directory as seen from the current directory (or any of its
/// parents), else the one next to this crate's sources.
pub fn tasks_dir() -> PathBuf {
    if let Ok(cwd) = std::env::current_dir() {
        for dir in cwd.ancestors() {
            let candidate = dir.join("configs").join("tasks");
            if candidate.is_dir() {
                return candidate;
            }
        }
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/tasks")
}

/// Loads `configs/tasks/<name>.toml` (searching the workspace's `configs/tasks` dir, see
/// [`tasks_dir`]), or the file itself if `name_or_path` ends in `.toml`; validated. Errors name
/// the file, line and field.
pub fn load_task(name_or_path: &str) -> anyhow::Result<TaskConfig> {
    let path = if name_or_path.ends_with(".toml") {
        PathBuf::from(name_or_path)
    } else {
        tasks_dir().join(format!("{name_or_path}.toml"))
    };
    let task: TaskConfig = shared::config::load(&path)?;
    if let Some(stem) = path.file_stem().and_then(|s| s.to_str())
        && stem != task.name
    {
        let location = shared::config::span_of_field(
            &std::fs::read_to_string(&path).unwrap_or_default(),
            "name",
        )
        .map(|s| {
            let text = std::fs::read_to_string(&path).unwrap_or_default();
            shared::config::line_column(&text, s.start)
        });
        return Err(shared::config::ConfigError {
            file: path.clone(),
            location,
            field: Some("name".into()),
            message: format!("name `{}` must match the file name `{stem}`", task.name),
        }
        .into());
    }
    Ok(task)
}

/// The names of the task files in [`tasks_dir`], sorted.
pub fn task_names() -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(tasks_dir())
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let p = e.path();
            (p.extension()? == "toml").then(|| p.file_stem()?.to_str().map(str::to_owned))?
        })
        .collect();
    names.sort();
    names
}
