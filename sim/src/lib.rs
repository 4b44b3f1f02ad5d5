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

/// Environment variable naming the task directory explicitly (an installed cell, a test).
pub const TASKS_DIR_ENV: &str = "INSERTION_TASKS_DIR";

/// Where task files are found: `$INSERTION_TASKS_DIR` if set; else, from the current directory
/// up, the first `configs/tasks` or `tasks` directory (a checkout, or an installed
/// `/etc/adaptive-insertion` that the units use as their working directory); else the one next
/// to this crate's sources.
pub fn tasks_dir() -> PathBuf {
    let from_env = std::env::var_os(TASKS_DIR_ENV).map(PathBuf::from);
    let cwd = std::env::current_dir().ok();
    find_tasks_dir(from_env, cwd.as_deref())
}

fn find_tasks_dir(from_env: Option<PathBuf>, cwd: Option<&Path>) -> PathBuf {
    if let Some(dir) = from_env.filter(|d| !d.as_os_str().is_empty()) {
        return dir;
    }
    if let Some(cwd) = cwd {
        for dir in cwd.ancestors() {
            for candidate in [dir.join("configs").join("tasks"), dir.join("tasks")] {
                if candidate.is_dir() {
                    return candidate;
                }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tasks_dir_prefers_the_variable_then_configs_then_an_installed_layout() {
        let root = tempfile::tempdir().unwrap();
        let installed = root.path().join("etc");
        std::fs::create_dir_all(installed.join("tasks")).unwrap();
        let deep = installed.join("a").join("b");
        std::fs::create_dir_all(&deep).unwrap();
        // An installed config directory: `<cwd>/tasks`, also from below it.
        assert_eq!(
            find_tasks_dir(None, Some(&installed)),
            installed.join("tasks")
        );
        assert_eq!(find_tasks_dir(None, Some(&deep)), installed.join("tasks"));
        // A checkout's `configs/tasks` wins at the same level.
        std::fs::create_dir_all(installed.join("configs").join("tasks")).unwrap();
        assert_eq!(
            find_tasks_dir(None, Some(&installed)),
            installed.join("configs").join("tasks")
        );
        // The variable wins over everything; an empty one is ignored.
        let explicit = root.path().join("mine");
        assert_eq!(
            find_tasks_dir(Some(explicit.clone()), Some(&installed)),
            explicit
        );
        assert_eq!(
            find_tasks_dir(Some(PathBuf::new()), Some(&installed)),
            installed.join("configs").join("tasks")
        );
        // Nothing found: the source tree's.
        let empty = tempfile::tempdir().unwrap();
        assert!(find_tasks_dir(None, Some(empty.path())).ends_with("configs/tasks"));
    }
}
