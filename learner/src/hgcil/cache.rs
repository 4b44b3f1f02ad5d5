//! A trained skill policy kept on disk with what it was trained from, so that a second process
//! of the same run (`learner eval`, a resumed `learner train`) loads the policies the run used
//! instead of training them again: two to ten minutes on USB with five members.
//!
//! A directory holds `inputs.json` (the policy kind, seed, augmentation, ensemble size, the
//! HGCIL config and every profile pose) and the members as [`SkillEnsemble::save`] writes them.
//! It is used only if those inputs equal the caller's exactly (the JSON keeps every f64 bit for
//! bit); anything else (other inputs, a missing or unreadable file) trains the policy and
//! replaces the directory. The directory is written beside itself and renamed into place, so a
//! process killed while writing leaves the previous one or none.

use super::ensemble::SkillEnsemble;
use super::policy::{PolicyError, PolicyKind, TrainOptions};
use serde::{Deserialize, Serialize};
use shared::Pose;
use shared::config::HgcilConfig;
use std::path::Path;

const FORMAT: &str = "adaptive-insertion/skill-cache";
const VERSION: u32 = 1;
const INPUTS: &str = "inputs.json";

/// Everything the trained members depend on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Inputs {
    format: String,
    version: u32,
    kind: PolicyKind,
    seed: u64,
    augment: bool,
    members: usize,
    config: HgcilConfig,
    /// Every trajectory's poses as [`Pose::to_array`] gives them.
    profile: Vec<Vec<[f64; 7]>>,
}

impl Inputs {
    fn new(
        kind: PolicyKind,
        trajectories: &[Vec<Pose>],
        opts: &TrainOptions,
        members: usize,
    ) -> Self {
        Self {
            format: FORMAT.into(),
            version: VERSION,
            kind,
            seed: opts.seed,
            augment: opts.augment,
            members: members.max(1),
            // The bound on the subgoal's rotation applies when the trained policies are
            // queried, not to their training: runs that differ in it share their policies.
            config: HgcilConfig {
                max_subgoal_rotation_deg: HgcilConfig::default().max_subgoal_rotation_deg,
                ..opts.config.clone()
            },
            profile: trajectories
                .iter()
                .map(|t| t.iter().map(Pose::to_array).collect())
                .collect(),
        }
    }

    /// The first input in which `cached` differs from `self`, by name.
    fn first_difference(&self, cached: &Self) -> Option<&'static str> {
        [
            ("format", self.format == cached.format),
            ("version", self.version == cached.version),
            ("kind", self.kind == cached.kind),
            ("seed", self.seed == cached.seed),
            ("augment", self.augment == cached.augment),
            ("members", self.members == cached.members),
            ("hgcil config", self.config == cached.config),
            ("profile", self.profile == cached.profile),
        ]
        .into_iter()
        .find_map(|(name, same)| (!same).then_some(name))
    }
}

/// Where the policy [`train_or_load`] returns came from.
#[derive(Debug, Clone, PartialEq)]
pub enum SkillSource {
    /// Loaded from the directory, trained from the same inputs by an earlier process.
    Loaded,
    /// Trained here; `why` says why the directory was not used and `saved` whether the new one
    /// was written (an error message if not: the policy is still returned).
    Trained {
        why: String,
        saved: Result<(), String>,
    },
}

/// The ensemble [`SkillEnsemble::train`] would train, loaded from `dir` if an earlier process
/// trained it there from the same inputs; else trained and written to `dir`.
pub fn train_or_load(
    kind: PolicyKind,
    trajectories: &[Vec<Pose>],
    opts: &TrainOptions,
    members: usize,
    dir: &Path,
) -> Result<(SkillEnsemble, SkillSource), PolicyError> {
    let inputs = Inputs::new(kind, trajectories, opts, members);
    let why = match load_matching(dir, &inputs) {
        Ok(ensemble) => return Ok((ensemble, SkillSource::Loaded)),
        Err(why) => why,
    };
    let ensemble = SkillEnsemble::train(kind, trajectories, opts, members)?;
    let saved = save(dir, &inputs, &ensemble);
    Ok((ensemble, SkillSource::Trained { why, saved }))
}

/// The cached ensemble if `dir` holds one trained from `inputs`; else why not.
fn load_matching(dir: &Path, inputs: &Inputs) -> Result<SkillEnsemble, String> {
    let path = dir.join(INPUTS);
    let text = match std::fs::read_to_string(&path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(format!("{} does not exist", path.display()));
        }
        Err(e) => return Err(format!("cannot read {}: {e}", path.display())),
    };
    let cached: Inputs = serde_json::from_str(&text).map_err(|e| {
        format!(
            "{}: line {} column {}: {e}",
            path.display(),
            e.line(),
            e.column()
        )
    })?;
    if let Some(field) = inputs.first_difference(&cached) {
        return Err(format!(
            "{} was trained from another {field}",
            dir.display()
        ));
    }
    SkillEnsemble::load(dir, inputs.members).map_err(|e| e.to_string())
}

fn save(dir: &Path, inputs: &Inputs, ensemble: &SkillEnsemble) -> Result<(), String> {
    let name = dir
        .file_name()
        .ok_or_else(|| format!("{} names no directory", dir.display()))?
        .to_string_lossy();
    let parent = dir
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let tmp = parent.join(format!(".{name}.tmp-{}", std::process::id()));
    let io = |what: &str, path: &Path, e: std::io::Error| {
        format!("cannot {what} {}: {e}", path.display())
    };
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| io("remove", &tmp, e))?;
    }
    std::fs::create_dir_all(&tmp).map_err(|e| io("create", &tmp, e))?;
    let written = (|| {
        ensemble.save(&tmp).map_err(|e| e.to_string())?;
        let text = serde_json::to_string(inputs).map_err(|e| e.to_string())?;
        let inputs_path = tmp.join(INPUTS);
        std::fs::write(&inputs_path, text).map_err(|e| io("write", &inputs_path, e))?;
        if dir.exists() {
            std::fs::remove_dir_all(dir).map_err(|e| io("replace", dir, e))?;
        }
        std::fs::rename(&tmp, dir).map_err(|e| io("rename into", dir, e))
    })();
    if written.is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    written
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    fn profile() -> Vec<Vec<Pose>> {
        (0..2)
            .map(|d| {
                (0..30)
                    .map(|i| {
                        let s = 1.0 - i as f64 / 29.0;
                        Pose::new(
                            Vector3::new(-0.03 * s, 0.002 * d as f64, 0.02 * s),
                            UnitQuaternion::from_euler_angles(0.0, 0.3 * s, 0.0),
                        )
                    })
                    .collect()
            })
            .collect()
    }

    fn opts(seed: u64) -> TrainOptions {
        TrainOptions {
            config: HgcilConfig {
                profile_len: 30,
                window_goal: 29,
                window_subgoal: 2,
                hidden: vec![16, 16],
                max_epochs: 2,
                patience: 2,
                ..HgcilConfig::default()
            },
            seed,
            augment: false,
        }
    }

    fn step(e: &SkillEnsemble) -> Vec<[f64; 6]> {
        let goal = Pose::from_translation(0.0, 0.0, 0.0);
        profile()[0]
            .iter()
            .step_by(7)
            .map(|p| e.subgoal(p, &goal).to_ur())
            .collect()
    }

    /// The second call loads what the first trained; other inputs, or a damaged directory, train
    /// again and replace it.
    #[test]
    fn the_same_inputs_load_and_other_inputs_train_again() {
        let dir = tempfile::tempdir().unwrap();
        let cache = dir.path().join("skill");
        let kind = PolicyKind::Hgcil;
        let (trained, source) = train_or_load(kind, &profile(), &opts(3), 2, &cache).unwrap();
        match &source {
            SkillSource::Trained { why, saved } => {
                assert!(why.contains("does not exist"), "{why}");
                assert_eq!(saved, &Ok(()));
            }
            other => panic!("{other:?}"),
        }
        assert!(cache.join("member-1.safetensors").is_file());

        let (loaded, source) = train_or_load(kind, &profile(), &opts(3), 2, &cache).unwrap();
        assert_eq!(source, SkillSource::Loaded);
        assert_eq!(step(&loaded), step(&trained));

        // The bound on the subgoal's rotation is not an input of the training.
        let mut bounded = opts(3);
        bounded.config.max_subgoal_rotation_deg = 3.0;
        let (_, source) = train_or_load(kind, &profile(), &bounded, 2, &cache).unwrap();
        assert_eq!(source, SkillSource::Loaded);
        let mut jittered = opts(3);
        jittered.config.augment_std = [0.004, 0.0175];
        let (_, source) = train_or_load(kind, &profile(), &jittered, 2, &cache).unwrap();
        assert!(
            matches!(&source, SkillSource::Trained { why, .. } if why.contains("hgcil config")),
            "{source:?}"
        );

        let (_, source) = train_or_load(kind, &profile(), &opts(4), 2, &cache).unwrap();
        match source {
            SkillSource::Trained { why, saved } => {
                assert!(why.ends_with("was trained from another seed"), "{why}");
                assert_eq!(saved, Ok(()));
            }
            other => panic!("{other:?}"),
        }
        let mut moved = profile();
        moved[1][5].position.x += 1e-12;
        let (_, source) = train_or_load(kind, &moved, &opts(4), 2, &cache).unwrap();
        assert!(
            matches!(&source, SkillSource::Trained { why, .. } if why.ends_with("another profile")),
            "{source:?}"
        );
        // Now cached for `moved` and seed 4: a damaged member is reported and trained again.
        std::fs::write(cache.join("member-0.json"), "{").unwrap();
        let (_, source) = train_or_load(kind, &moved, &opts(4), 2, &cache).unwrap();
        assert!(
            matches!(&source, SkillSource::Trained { why, .. } if why.contains("member-0.json")),
            "{source:?}"
        );
        let (_, source) = train_or_load(kind, &moved, &opts(4), 2, &cache).unwrap();
        assert_eq!(source, SkillSource::Loaded);
        let leftovers: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(leftovers, ["skill"], "no temporary directory is left");
    }
}
