//! Checkpoints: one directory per checkpoint, written under a temporary name and renamed, so a
//! kill at any moment leaves either the previous checkpoint or the new one, never half of one.
//!
//! Layout of `<root>/step-<steps, 12 digits>/`:
//!
//! | file | content |
//! |---|---|
//! | `actor.safetensors`, `critic.safetensors`, `critic_target.safetensors`, `log_alpha.safetensors` | one VarStore each |
//! | `optimizers.safetensors` | Adam moments of actor, critic and log-alpha |
//! | `replay.safetensors` | the stored transitions (physical slots `0..len`) |
//! | `meta.json` | counters, Adam step counts, RNG stream positions, the environment's snapshot, the current observation, the config and its hash, and a FNV-1a hash of every other file |
//!
//! `meta.json` is written last. Loading verifies the file hashes (corruption), then the
//! environment, dimensions and config hash (mismatch), and names the file and field at fault.

use super::rng::{Stream, StreamState};
use super::train::{Counters, Trainer};
use crate::env::Environment;
use serde::{Deserialize, Serialize};
use shared::config::SacConfig;
use std::collections::BTreeMap;
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use tch::{Device, Kind, Tensor};

pub const FORMAT: u32 = 1;
const META: &str = "meta.json";

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("checkpoint {}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("checkpoint {} is corrupted: {reason}", path.display())]
    Corrupt { path: PathBuf, reason: String },
    #[error("checkpoint {} does not match this run: {reason}", path.display())]
    Mismatch { path: PathBuf, reason: String },
    #[error("checkpoint {}: {source}", path.display())]
    Tch {
        path: PathBuf,
        #[source]
        source: tch::TchError,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io {
        path: path.to_owned(),
        source,
    }
}

fn tch_err(path: &Path) -> impl FnOnce(tch::TchError) -> CheckpointError + '_ {
    move |source| CheckpointError::Tch {
        path: path.to_owned(),
        source,
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct AdamSteps {
    actor: u64,
    critic: u64,
    alpha: u64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct Rngs {
    noise: StreamState,
    sample: StreamState,
    explore: StreamState,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct BufferMeta {
    capacity: usize,
    len: usize,
    pos: usize,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Meta {
    format: u32,
    env: String,
    obs_dim: usize,
    act_dim: usize,
    config_hash: String,
    config: serde_json::Value,
    seed: u64,
    counters: Counters,
    updates: u64,
    adam_steps: AdamSteps,
    rngs: Rngs,
    needs_reset: bool,
    obs: Vec<f32>,
    env_state: Option<serde_json::Value>,
    buffer: BufferMeta,
    /// File name -> FNV-1a 64 hash (hex).
    files: BTreeMap<String, String>,
}

/// FNV-1a, 64 bit: detects truncation and bit flips; not a cryptographic hash.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// What must be equal for a checkpoint to be resumed: the SAC config (except `cuda`, a device
/// choice), the environment's name and dimensions.
fn identity(cfg: &SacConfig, env: &str, obs_dim: usize, act_dim: usize) -> serde_json::Value {
    let mut v = serde_json::to_value(cfg).unwrap_or(serde_json::Value::Null);
    if let Some(m) = v.as_object_mut() {
        m.remove("cuda");
    }
    serde_json::json!({ "sac": v, "env": env, "obs_dim": obs_dim, "act_dim": act_dim })
}

/// The hash stored in `meta.json` for a run's config and environment.
pub fn config_hash(cfg: &SacConfig, env: &str, obs_dim: usize, act_dim: usize) -> String {
    // serde_json's map is ordered by key, so the text is canonical.
    let text = identity(cfg, env, obs_dim, act_dim).to_string();
    format!("{:016x}", fnv1a(text.as_bytes()))
}

fn write_synced(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    let mut f = fs::File::create(path).map_err(io(path))?;
    f.write_all(bytes).map_err(io(path))?;
    f.sync_all().map_err(io(path))
}

fn sync_file(path: &Path) -> Result<(), CheckpointError> {
    fs::File::open(path)
        .and_then(|f| f.sync_all())
        .map_err(io(path))
}

fn hash_file(path: &Path) -> Result<String, CheckpointError> {
    let bytes = fs::read(path).map_err(io(path))?;
    Ok(format!("{:016x}", fnv1a(&bytes)))
}

fn step_of(name: &str) -> Option<u64> {
    name.strip_prefix("step-")?.parse().ok()
}

/// Checkpoint directories under `root`, oldest first.
pub fn list(root: &Path) -> Result<Vec<(u64, PathBuf)>, CheckpointError> {
    if !root.exists() {
        return Ok(vec![]);
    }
    let mut out = vec![];
    for e in fs::read_dir(root).map_err(io(root))? {
        let e = e.map_err(io(root))?;
        if let Some(step) = e.file_name().to_str().and_then(step_of)
            && e.path().is_dir()
        {
            out.push((step, e.path()));
        }
    }
    out.sort();
    Ok(out)
}

/// The newest checkpoint directory under `root`, if any.
pub fn latest(root: &Path) -> Result<Option<PathBuf>, CheckpointError> {
    Ok(list(root)?.pop().map(|(_, p)| p))
}

/// Writes `trainer`'s full state as `<root>/step-<steps>` and deletes all but the newest
/// `keep` (at least 1) checkpoints and any temporary directory a killed writer left behind.
/// Only one run may write under a `root`.
pub fn save<E: Environment>(
    root: &Path,
    tr: &Trainer<E>,
    keep: usize,
) -> Result<PathBuf, CheckpointError> {
    fs::create_dir_all(root).map_err(io(root))?;
    let name = format!("step-{:012}", tr.counters.steps);
    let fin = root.join(&name);
    let tmp = root.join(format!(".tmp-{name}-{}", std::process::id()));
    if tmp.exists() {
        fs::remove_dir_all(&tmp).map_err(io(&tmp))?;
    }
    fs::create_dir(&tmp).map_err(io(&tmp))?;

    let a = &tr.agent;
    let mut files = BTreeMap::new();
    let mut put = |file: &str, write: &dyn Fn(&Path) -> Result<(), tch::TchError>| {
        let p = tmp.join(file);
        write(&p).map_err(tch_err(&p))?;
        sync_file(&p)?;
        files.insert(file.to_owned(), hash_file(&p)?);
        Ok::<(), CheckpointError>(())
    };
    put("actor.safetensors", &|p| a.actor.vs.save(p))?;
    put("critic.safetensors", &|p| a.critic.vs.save(p))?;
    put("critic_target.safetensors", &|p| a.critic_target.vs.save(p))?;
    put("log_alpha.safetensors", &|p| a.log_alpha_vs.save(p))?;
    put("optimizers.safetensors", &|p| {
        let mut named = a.actor_opt.named_state("actor");
        named.extend(a.critic_opt.named_state("critic"));
        named.extend(a.alpha_opt.named_state("alpha"));
        Tensor::write_safetensors(&named, p)
    })?;
    put("replay.safetensors", &|p| {
        let b = &tr.buffer;
        let (n, o, d) = (b.len, b.obs_dim(), b.act_dim());
        let named = [
            ("obs", Tensor::from_slice(&b.obs[..n * o])),
            ("actions", Tensor::from_slice(&b.actions[..n * d])),
            ("rewards", Tensor::from_slice(&b.rewards[..n])),
            ("next_obs", Tensor::from_slice(&b.next_obs[..n * o])),
            ("terminated", Tensor::from_slice(&b.terminated[..n])),
            ("episode_end", Tensor::from_slice(&b.episode_end[..n])),
        ];
        Tensor::write_safetensors(&named, p)
    })?;

    let (o, d) = (tr.buffer.obs_dim(), tr.buffer.act_dim());
    let env_name = tr.env.name().to_owned();
    let meta = Meta {
        format: FORMAT,
        config_hash: config_hash(&a.cfg, &env_name, o, d),
        config: identity(&a.cfg, &env_name, o, d),
        env: env_name,
        obs_dim: o,
        act_dim: d,
        seed: tr.seed,
        counters: tr.counters.clone(),
        updates: a.updates,
        adam_steps: AdamSteps {
            actor: a.actor_opt.steps,
            critic: a.critic_opt.steps,
            alpha: a.alpha_opt.steps,
        },
        rngs: Rngs {
            noise: a.noise_rng.state(),
            sample: tr.sample_rng.state(),
            explore: tr.explore_rng.state(),
        },
        needs_reset: tr.needs_reset,
        obs: tr.obs.clone(),
        // Also at an episode boundary: the environment's generator decides the next reset.
        env_state: tr.env.snapshot(),
        buffer: BufferMeta {
            capacity: tr.buffer.capacity(),
            len: tr.buffer.len,
            pos: tr.buffer.pos,
        },
        files,
    };
    let text = serde_json::to_vec_pretty(&meta).map_err(|e| CheckpointError::Corrupt {
        path: tmp.clone(),
        reason: format!("cannot serialise {META}: {e}"),
    })?;
    write_synced(&tmp.join(META), &text)?;

    // A checkpoint of the same step (a resumed run saving again) is replaced.
    if fin.exists() {
        let old = root.join(format!(".old-{name}-{}", std::process::id()));
        fs::rename(&fin, &old).map_err(io(&fin))?;
        fs::rename(&tmp, &fin).map_err(io(&fin))?;
        fs::remove_dir_all(&old).map_err(io(&old))?;
    } else {
        fs::rename(&tmp, &fin).map_err(io(&fin))?;
    }
    fs::File::open(root)
        .and_then(|d| d.sync_all())
        .map_err(io(root))?;

    // Retention, and leftovers of writers killed mid-checkpoint.
    let all = list(root)?;
    for (_, p) in all.iter().take(all.len().saturating_sub(keep.max(1))) {
        fs::remove_dir_all(p).map_err(io(p))?;
    }
    for e in fs::read_dir(root).map_err(io(root))?.flatten() {
        let n = e.file_name();
        let n = n.to_string_lossy();
        if (n.starts_with(".tmp-") || n.starts_with(".old-")) && e.path().is_dir() {
            let _ = fs::remove_dir_all(e.path());
        }
    }
    Ok(fin)
}

fn read_meta(dir: &Path) -> Result<Meta, CheckpointError> {
    let p = dir.join(META);
    if !dir.is_dir() {
        return Err(CheckpointError::Io {
            path: dir.to_owned(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such directory"),
        });
    }
    let text = fs::read_to_string(&p).map_err(|e| CheckpointError::Corrupt {
        path: dir.to_owned(),
        reason: format!("cannot read {META}: {e}"),
    })?;
    serde_json::from_str(&text).map_err(|e| CheckpointError::Corrupt {
        path: dir.to_owned(),
        reason: format!("{META} line {} column {}: {e}", e.line(), e.column()),
    })
}

/// Keys whose values differ between two JSON objects, as dotted paths.
fn diff_keys(a: &serde_json::Value, b: &serde_json::Value, prefix: &str, out: &mut Vec<String>) {
    match (a.as_object(), b.as_object()) {
        (Some(x), Some(y)) => {
            let keys: std::collections::BTreeSet<_> = x.keys().chain(y.keys()).collect();
            for k in keys {
                let p = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                match (x.get(k), y.get(k)) {
                    (Some(u), Some(v)) => diff_keys(u, v, &p, out),
                    _ => out.push(p),
                }
            }
        }
        _ if a != b => out.push(format!("{prefix} (checkpoint {a}, this run {b})")),
        _ => {}
    }
}

/// Restores `tr` from checkpoint directory `dir`, after verifying it.
pub fn load<E: Environment>(dir: &Path, tr: &mut Trainer<E>) -> Result<(), CheckpointError> {
    let meta = read_meta(dir)?;
    let corrupt = |reason: String| CheckpointError::Corrupt {
        path: dir.to_owned(),
        reason,
    };
    if meta.format != FORMAT {
        return Err(CheckpointError::Mismatch {
            path: dir.to_owned(),
            reason: format!("format {} (this build reads {FORMAT})", meta.format),
        });
    }
    for (file, want) in &meta.files {
        let p = dir.join(file);
        if !p.is_file() {
            return Err(corrupt(format!("{file} is missing")));
        }
        let got = hash_file(&p)?;
        if &got != want {
            return Err(corrupt(format!(
                "{file} has hash {got}, {META} recorded {want}"
            )));
        }
    }
    let (o, d) = (tr.buffer.obs_dim(), tr.buffer.act_dim());
    let env_name = tr.env.name().to_owned();
    let mine = config_hash(&tr.agent.cfg, &env_name, o, d);
    if meta.config_hash != mine {
        let mut keys = vec![];
        diff_keys(
            &meta.config,
            &identity(&tr.agent.cfg, &env_name, o, d),
            "",
            &mut keys,
        );
        return Err(CheckpointError::Mismatch {
            path: dir.to_owned(),
            reason: format!(
                "config hash {} vs this run's {mine}; differing: {}",
                meta.config_hash,
                if keys.is_empty() {
                    "(config field recorded does not match its hash)".to_owned()
                } else {
                    keys.join(", ")
                }
            ),
        });
    }
    if meta.obs.len() != o || meta.buffer.capacity != tr.buffer.capacity() {
        return Err(corrupt(format!(
            "{META}: obs has {} values (want {o}), buffer capacity {} (want {})",
            meta.obs.len(),
            meta.buffer.capacity,
            tr.buffer.capacity()
        )));
    }
    let (len, pos) = (meta.buffer.len, meta.buffer.pos);
    if len > meta.buffer.capacity
        || pos >= meta.buffer.capacity
        || (len < meta.buffer.capacity && pos != len)
    {
        return Err(corrupt(format!(
            "{META}: buffer len {len} / pos {pos} inconsistent with capacity {}",
            meta.buffer.capacity
        )));
    }

    // Everything verified: now overwrite the trainer.
    let a = &mut tr.agent;
    for (file, vs) in [
        ("actor.safetensors", &mut a.actor.vs),
        ("critic.safetensors", &mut a.critic.vs),
        ("critic_target.safetensors", &mut a.critic_target.vs),
        ("log_alpha.safetensors", &mut a.log_alpha_vs),
    ] {
        let p = dir.join(file);
        vs.load(&p).map_err(tch_err(&p))?;
    }
    let p = dir.join("optimizers.safetensors");
    let named: BTreeMap<String, Tensor> = Tensor::read_safetensors(&p)
        .map_err(tch_err(&p))?
        .into_iter()
        .collect();
    let dev = a.device;
    let get = |n: &str| named.get(n).map(|t| t.to_device(dev));
    let opt_err = |e: String| corrupt(format!("optimizers.safetensors: {e}"));
    a.actor_opt
        .load_state("actor", &get, meta.adam_steps.actor)
        .map_err(opt_err)?;
    a.critic_opt
        .load_state("critic", &get, meta.adam_steps.critic)
        .map_err(opt_err)?;
    a.alpha_opt
        .load_state("alpha", &get, meta.adam_steps.alpha)
        .map_err(opt_err)?;
    a.updates = meta.updates;
    let rng = |s: &StreamState, which: &str| {
        Stream::from_state(s).map_err(|e| corrupt(format!("{META}: rngs.{which}.word_pos: {e}")))
    };
    a.noise_rng = rng(&meta.rngs.noise, "noise")?;
    tr.sample_rng = rng(&meta.rngs.sample, "sample")?;
    tr.explore_rng = rng(&meta.rngs.explore, "explore")?;

    let p = dir.join("replay.safetensors");
    let named: BTreeMap<String, Tensor> = Tensor::read_safetensors(&p)
        .map_err(tch_err(&p))?
        .into_iter()
        .collect();
    let b = &mut tr.buffer;
    let (od, ad) = (b.obs_dim(), b.act_dim());
    for (field, width) in [
        ("obs", od),
        ("actions", ad),
        ("rewards", 1),
        ("next_obs", od),
        ("terminated", 1),
    ] {
        let t = named
            .get(field)
            .ok_or_else(|| corrupt(format!("replay.safetensors: tensor {field} is missing")))?;
        let n = len * width;
        if t.numel() != n || t.kind() != Kind::Float {
            return Err(corrupt(format!(
                "replay.safetensors: {field} has {} {:?} values, expected {n} f32",
                t.numel(),
                t.kind()
            )));
        }
        let dst = match field {
            "obs" => &mut b.obs,
            "actions" => &mut b.actions,
            "rewards" => &mut b.rewards,
            "next_obs" => &mut b.next_obs,
            _ => &mut b.terminated,
        };
        t.to_device(Device::Cpu).copy_data(&mut dst[..n], n);
    }
    b.len = len;
    b.pos = pos;
    match named.get("episode_end") {
        Some(t) if t.numel() == len && t.kind() == Kind::Float => {
            t.to_device(Device::Cpu)
                .copy_data(&mut b.episode_end[..len], len);
        }
        Some(t) => {
            return Err(corrupt(format!(
                "replay.safetensors: episode_end has {} {:?} values, expected {len} f32",
                t.numel(),
                t.kind()
            )));
        }
        // Checkpoints written before the field existed: an episode ends where the next stored
        // transition does not start from this one's next state (a reset draws a new start pose).
        None => infer_episode_ends(b, meta.needs_reset),
    }

    tr.counters = meta.counters;
    tr.seed = meta.seed;
    tr.obs.copy_from_slice(&meta.obs);
    tr.needs_reset = meta.needs_reset;
    // An environment that cannot resume mid-episode starts a new one.
    let restored = match &meta.env_state {
        Some(s) => tr.env.restore(s).is_ok(),
        None => false,
    };
    if !restored {
        tr.needs_reset = true;
    }
    Ok(())
}

/// Fills `episode_end` of a buffer loaded without it: terminal transitions, transitions whose
/// successor in the buffer starts elsewhere than their next observation, and the newest one
/// when the trainer was about to reset.
fn infer_episode_ends(b: &mut super::ReplayBuffer, needs_reset: bool) {
    let (len, cap, o) = (b.len, b.capacity(), b.obs_dim());
    if len == 0 {
        return;
    }
    let newest = (b.pos + cap - 1) % cap;
    for slot in (0..cap).take(len) {
        let ends = if slot == newest {
            needs_reset
        } else {
            let next = (slot + 1) % cap;
            b.next_obs[slot * o..(slot + 1) * o] != b.obs[next * o..(next + 1) * o]
        };
        b.episode_end[slot] = if ends || b.terminated[slot] != 0.0 {
            1.0
        } else {
            0.0
        };
    }
}
