//! The skill policy `pi(p_l | p, p_h)` (HGCIL, section 4.3.2) and the behaviour-cloning baseline
//! `pi(a | s)` (section 3.3), trained the same way on the same trajectories.

use super::features::{self, Normalizer};
use super::triplets::triplet_indices;
use crate::nn::Mlp;
use nalgebra::UnitQuaternion;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use shared::Pose;
use shared::config::HgcilConfig;
use std::path::{Path, PathBuf};
use tch::nn::{self, OptimizerConfig};
use tch::{Device, Kind, Tensor};

pub const FORMAT: &str = "adaptive-insertion/skill-policy";
pub const VERSION: u32 = 1;

/// What the network is conditioned on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PolicyKind {
    /// HGCIL: input `(p, p_h)`, trained on HGC triplets `(p_t, p_{t+min(w,W_m)}, p_{t+w})`.
    Hgcil,
    /// Behaviour cloning: input `p` only, trained on pairs `(p_t, p_{min(t+W_m, T)})` (the same
    /// step length as HGCIL's subgoal, so both drive a follower at the same pace).
    BehaviourCloning,
}

impl PolicyKind {
    fn input_width(self) -> usize {
        match self {
            PolicyKind::Hgcil => 12,
            PolicyKind::BehaviourCloning => 6,
        }
    }
}

/// Training settings: `HgcilConfig` plus what the config does not carry.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainOptions {
    pub config: HgcilConfig,
    /// Seeds weight init, dropout, the split and the batch order.
    pub seed: u64,
    /// Add to every training sample copies whose current pose is jittered with the same subgoal
    /// (`HgcilConfig::augment_copies` of them, by `augment_std`; by default one, 2 mm and 1 deg
    /// standard deviation), so the policy learns to steer back to the path (our addition, not in
    /// the paper; applied to HGCIL and BC alike).
    pub augment: bool,
}

/// What a training run did.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrainReport {
    pub samples: usize,
    pub train_samples: usize,
    pub epochs: u32,
    pub best_epoch: u32,
    /// Mean squared error of the normalised step, held-out (or training set without a split).
    pub best_validation_loss: f64,
    pub steps: u64,
}

/// Everything except the weights; stored as JSON next to the safetensors file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyMeta {
    pub format: String,
    pub version: u32,
    pub kind: PolicyKind,
    pub hidden: Vec<u32>,
    pub dropout: f64,
    pub window_goal: u32,
    pub window_subgoal: u32,
    /// Whether the training data was augmented with jittered copies ([`TrainOptions::augment`]).
    pub augment: bool,
    /// Reference orientation of the encoding `[qx, qy, qz, qw]`.
    pub reference_orientation: [f64; 4],
    pub input: Normalizer,
    pub output: Normalizer,
    /// Largest step to a subgoal in the training data: position (m) and rotation (rad). A
    /// predicted step is scaled down to it, so a pose far outside the data cannot make the policy
    /// ask for a jump it never saw.
    pub max_step: [f64; 2],
    pub train: TrainReport,
    /// Gradient steps of fine-tuning applied after training.
    pub finetune_steps: u64,
}

/// A skill policy that could not be trained, saved or loaded.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error("no training data: {0}")]
    NoData(String),
    #[error("{file}: {message}")]
    File { file: PathBuf, message: String },
    #[error("{file}: field `{field}`: {message}")]
    Field {
        file: PathBuf,
        field: String,
        message: String,
    },
    #[error(transparent)]
    Torch(#[from] tch::TchError),
}

/// The trained network, with a tch copy for training and a plain-Rust copy for inference.
pub struct SkillPolicy {
    vs: nn::VarStore,
    mlp: Mlp,
    pub meta: PolicyMeta,
    fast: FastMlp,
    q_ref: UnitQuaternion<f64>,
}

impl std::fmt::Debug for SkillPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SkillPolicy")
            .field("meta", &self.meta)
            .finish()
    }
}

/// A dataset of normalised inputs and steps.
struct Data {
    x: Vec<f32>,
    y: Vec<f32>,
    n: usize,
}

fn raw_samples(
    kind: PolicyKind,
    trajectories: &[Vec<Pose>],
    w_s: usize,
    w_m: usize,
    q_ref: &UnitQuaternion<f64>,
    augment: Augmentation,
    rng: &mut ChaCha8Rng,
) -> (Vec<f64>, Vec<f64>) {
    let mut x = Vec::new();
    let mut y = Vec::new();
    for traj in trajectories {
        let n = traj.len();
        match kind {
            PolicyKind::Hgcil => {
                for (t, l, h) in triplet_indices(n, w_s, w_m) {
                    x.extend(hgcil_input(&traj[t], &traj[h], q_ref));
                    y.extend(features::step(&traj[t], &traj[l]));
                    for _ in 0..augment.copies {
                        let p = jitter(&traj[t], augment.std, rng);
                        x.extend(hgcil_input(&p, &traj[h], q_ref));
                        y.extend(features::step(&p, &traj[l]));
                    }
                }
                // Goal hold (our addition, docs/trajectory.md): the relabeling never pairs the
                // goal with itself, so nothing tells the network to stay there, nor to close the
                // last millimetres. As many samples as the goal has triplets pointing at it:
                // (p_T + noise, p_T, p_T), the first without noise; the subgoal is the goal.
                if n >= 2 {
                    let goal = traj[n - 1];
                    for k in 0..w_s.min(n - 1) {
                        let p = if k == 0 {
                            goal
                        } else {
                            jitter(&goal, HOLD_JITTER, rng)
                        };
                        x.extend(hgcil_input(&p, &goal, q_ref));
                        y.extend(features::step(&p, &goal));
                    }
                }
            }
            PolicyKind::BehaviourCloning => {
                for t in 0..n {
                    let target = traj[(t + w_m).min(n - 1)];
                    x.extend(features::encode(&traj[t], q_ref));
                    y.extend(features::step(&traj[t], &target));
                    for _ in 0..augment.copies {
                        let p = jitter(&traj[t], augment.std, rng);
                        x.extend(features::encode(&p, q_ref));
                        y.extend(features::step(&p, &target));
                    }
                }
            }
        }
    }
    (x, y)
}

/// Serialises the users of libtorch's process-global random generator (see `train`).
fn torch_rng_lock() -> std::sync::MutexGuard<'static, ()> {
    static TORCH_RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());
    TORCH_RNG
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Where a fine-tuning's dropout noise comes from ([`SkillPolicy::finetune_with`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FinetuneDropout {
    /// Drawn once per seed and shapes, then kept (`DropoutNoise`); what [`SkillPolicy::finetune`]
    /// uses.
    Kept,
    /// libtorch's dropout, drawing as it goes: what `Kept` reproduces bit for bit, and slower
    /// (tests/finetune_noise.rs compares the two).
    Libtorch,
}

/// The dropout noise of a fine-tuning's minibatch steps, drawn as libtorch's dropout draws it
/// (`bernoulli_(1 - p)` on an empty `[batch, width]` tensor per hidden layer, then `div_(1 - p)`)
/// from its global generator seeded with the fine-tuning's seed.
///
/// Why it is kept: a run fine-tunes the skill policy for every new DMP vector (hundreds of times),
/// always with the same seed and shapes, so it always draws the same noise. On CPUs without
/// MKL's Bernoulli path (AMD) libtorch draws it one element at a time, about 10 million draws
/// per fine-tuning: the first 4,000 steps of an A3 run (43 of its 57 episodes searching) trained
/// in 84.5 s drawing them and in 73.8 s with them kept, episode for episode the same. The noise
/// is drawn once per seed and shapes and kept as 0/1 bytes, and the fine-tuned weights are bit
/// for bit those of libtorch's own dropout (tests/finetune_noise.rs).
struct DropoutNoise {
    key: NoiseKey,
    /// `steps` x (one `[batch, width]` block per hidden layer), row-major.
    keep: std::sync::Arc<Vec<u8>>,
}

#[derive(Debug, Clone, PartialEq)]
struct NoiseKey {
    seed: u64,
    batch: i64,
    widths: Vec<i64>,
    rate: f64,
    steps: usize,
}

impl NoiseKey {
    /// Noise values per minibatch step: one `[batch, width]` block per hidden layer.
    fn per_step(&self) -> usize {
        self.widths.iter().map(|w| (self.batch * w) as usize).sum()
    }
}

/// Kept noises, newest last: one per ensemble member of a run, a few more for tests.
const NOISE_CACHE_SIZE: usize = 8;

impl DropoutNoise {
    fn of(seed: u64, batch: i64, widths: &[i64], rate: f64, steps: usize) -> Self {
        static CACHE: std::sync::Mutex<Vec<(NoiseKey, std::sync::Arc<Vec<u8>>)>> =
            std::sync::Mutex::new(Vec::new());
        let key = NoiseKey {
            seed,
            batch,
            widths: widths.to_vec(),
            rate,
            steps,
        };
        let cached = {
            let cache = CACHE
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner);
            cache
                .iter()
                .find(|(k, _)| *k == key)
                .map(|(_, keep)| keep.clone())
        };
        let keep = match cached {
            Some(keep) => keep,
            None => {
                let keep = std::sync::Arc::new(Self::draw(&key));
                let mut cache = CACHE
                    .lock()
                    .unwrap_or_else(std::sync::PoisonError::into_inner);
                if cache.len() >= NOISE_CACHE_SIZE {
                    cache.remove(0);
                }
                cache.push((key.clone(), keep.clone()));
                keep
            }
        };
        Self { key, keep }
    }

    /// Draws the noise from libtorch's generator, held and seeded so that it depends only on the
    /// key, in the order the fine-tuning's forward passes would draw it.
    fn draw(key: &NoiseKey) -> Vec<u8> {
        if key.rate <= 0.0 {
            return Vec::new();
        }
        let mut keep = Vec::with_capacity(key.per_step() * key.steps);
        let _rng = torch_rng_lock();
        tch::manual_seed(key.seed as i64);
        for _ in 0..key.steps {
            for &w in &key.widths {
                let mut mask = Tensor::empty([key.batch, w], (Kind::Float, Device::Cpu));
                let _ = mask.bernoulli_float_(1.0 - key.rate);
                let bytes = Vec::<u8>::try_from(mask.to_kind(Kind::Uint8).flatten(0, -1))
                    .expect("a CPU byte tensor converts to a Vec<u8>");
                keep.extend_from_slice(&bytes);
            }
        }
        keep
    }

    /// The noise of minibatch step `step`, one tensor per hidden layer (none without dropout).
    fn step(&self, step: usize) -> Vec<Tensor> {
        let k = &self.key;
        if k.rate <= 0.0 {
            return Vec::new();
        }
        let mut offset = step * k.per_step();
        k.widths
            .iter()
            .map(|&w| {
                let n = (k.batch * w) as usize;
                let block = &self.keep[offset..offset + n];
                offset += n;
                let mut noise = Tensor::from_slice(block)
                    .reshape([k.batch, w])
                    .to_kind(Kind::Float);
                let _ = noise.g_div_scalar_(1.0 - k.rate);
                noise
            })
            .collect()
    }
}

/// Standard deviations of the goal-hold jitter: m and rad.
const HOLD_JITTER: [f64; 2] = [0.002, 0.0175];

/// The jittered copies of the path's samples: how many per sample, and the standard deviations
/// (m, rad) of the jitter (`HgcilConfig::augment_copies`, `augment_std`).
#[derive(Debug, Clone, Copy)]
struct Augmentation {
    copies: u32,
    std: [f64; 2],
}

impl Augmentation {
    fn of(augment: bool, cfg: &HgcilConfig) -> Self {
        Self {
            copies: if augment { cfg.augment_copies } else { 0 },
            std: cfg.augment_std,
        }
    }
}

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    use rand::Rng;
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

fn jitter(p: &Pose, std: [f64; 2], rng: &mut ChaCha8Rng) -> Pose {
    let dp = nalgebra::Vector3::from_fn(|_, _| gauss(rng) * std[0]);
    let dr = nalgebra::Vector3::from_fn(|_, _| gauss(rng) * std[1]);
    Pose::new(
        p.position + dp,
        UnitQuaternion::from_scaled_axis(dr) * p.orientation,
    )
}

/// HGCIL input: `p` encoded, and the goal relative to it.
fn hgcil_input(p: &Pose, goal: &Pose, q_ref: &UnitQuaternion<f64>) -> [f64; 12] {
    let a = features::encode(p, q_ref);
    let b = features::encode(goal, q_ref);
    std::array::from_fn(|i| if i < 6 { a[i] } else { b[i - 6] - a[i - 6] })
}

impl SkillPolicy {
    /// Trains a new policy on `trajectories` (each a pose sequence, e.g. demonstrations resampled
    /// to a common length, or an adapted profile): held-out split of `validation_fraction`,
    /// Adam, minibatches, early stopping after `patience` epochs without a better held-out loss;
    /// the best weights are kept.
    pub fn train(
        kind: PolicyKind,
        trajectories: &[Vec<Pose>],
        opts: &TrainOptions,
    ) -> Result<Self, PolicyError> {
        let cfg = &opts.config;
        let first = trajectories
            .iter()
            .find(|t| t.len() >= 2)
            .ok_or_else(|| PolicyError::NoData("no trajectory with two or more poses".into()))?;
        let q_ref = first.last().expect("len >= 2").orientation;
        let (w_s, w_m) = (cfg.window_goal as usize, cfg.window_subgoal as usize);
        let mut data_rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0x5eed);
        let (x, y) = raw_samples(
            kind,
            trajectories,
            w_s,
            w_m,
            &q_ref,
            Augmentation::of(opts.augment, &opts.config),
            &mut data_rng,
        );
        let width = kind.input_width();
        let n = x.len() / width;
        if n < 2 {
            return Err(PolicyError::NoData(format!("{n} samples")));
        }
        // Split first, normalise with the training part's statistics only.
        let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
        let mut order: Vec<usize> = (0..n).collect();
        order.shuffle(&mut rng);
        let n_val = ((n as f64 * cfg.validation_fraction).round() as usize).min(n - 1);
        let (val_idx, train_idx) = order.split_at(n_val);
        let gather = |idx: &[usize], src: &[f64], w: usize| -> Vec<f64> {
            idx.iter()
                .flat_map(|&i| src[i * w..(i + 1) * w].iter().copied())
                .collect()
        };
        let xtr = gather(train_idx, &x, width);
        let ytr = gather(train_idx, &y, 6);
        let input = Normalizer::fit(&xtr, width);
        let output = Normalizer::fit(&ytr, 6);
        let norm3 = |v: &[f64]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        let max_step = y.chunks(6).fold([0.0f64; 2], |m, r| {
            [m[0].max(norm3(&r[..3])), m[1].max(norm3(&r[3..]))]
        });
        let meta = PolicyMeta {
            format: FORMAT.into(),
            version: VERSION,
            kind,
            hidden: cfg.hidden.clone(),
            dropout: cfg.dropout,
            window_goal: cfg.window_goal,
            window_subgoal: cfg.window_subgoal,
            augment: opts.augment,
            reference_orientation: q_ref.coords.into(),
            input,
            output,
            max_step,
            train: TrainReport {
                samples: n,
                train_samples: train_idx.len(),
                epochs: 0,
                best_epoch: 0,
                best_validation_loss: f64::NAN,
                steps: 0,
            },
            finetune_steps: 0,
        };
        // libtorch's generator is process-global (weight init here, dropout masks below): hold
        // it for the whole training so concurrent trainings cannot interleave their draws.
        let _rng = torch_rng_lock();
        tch::manual_seed(opts.seed as i64);
        let mut policy = Self::build(meta)?;
        let train = policy.normalised(&xtr, &ytr);
        let val = if n_val > 0 {
            Some(policy.normalised(&gather(val_idx, &x, width), &gather(val_idx, &y, 6)))
        } else {
            None
        };
        let report = policy.fit_epochs(&train, val.as_ref(), cfg, &mut rng)?;
        policy.meta.train = TrainReport {
            samples: n,
            train_samples: train_idx.len(),
            ..report
        };
        policy.refresh_fast();
        Ok(policy)
    }

    /// Fine-tunes (warm start) on new trajectories for exactly `steps` minibatch steps, keeping
    /// the normalisation of the original training; returns the final training loss. Used for
    /// adapted profiles, where a full training per episode would be too slow.
    pub fn finetune(
        &mut self,
        trajectories: &[Vec<Pose>],
        steps: u32,
        cfg: &HgcilConfig,
        seed: u64,
    ) -> Result<f64, PolicyError> {
        self.finetune_with(trajectories, steps, cfg, seed, FinetuneDropout::Kept)
    }

    /// [`SkillPolicy::finetune`] with the dropout noise's source chosen. Both sources read
    /// libtorch's process-global generator, so anything else drawing from it on another thread
    /// meanwhile (a network's initialisation, SAC's sampling) changes the noise: compare them in
    /// a process of their own.
    pub fn finetune_with(
        &mut self,
        trajectories: &[Vec<Pose>],
        steps: u32,
        cfg: &HgcilConfig,
        seed: u64,
        dropout: FinetuneDropout,
    ) -> Result<f64, PolicyError> {
        let (w_s, w_m) = (
            self.meta.window_goal as usize,
            self.meta.window_subgoal as usize,
        );
        let mut data_rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
        let (x, y) = raw_samples(
            self.meta.kind,
            trajectories,
            w_s,
            w_m,
            &self.q_ref,
            Augmentation::of(self.meta.augment, cfg),
            &mut data_rng,
        );
        if x.is_empty() {
            return Err(PolicyError::NoData(
                "fine-tuning trajectories give no samples".into(),
            ));
        }
        let data = self.normalised(&x, &y);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut opt = nn::Adam::default().build(&self.vs, cfg.learning_rate)?;
        let batch = (cfg.batch_size as usize).min(data.n).max(1);
        // Every minibatch has `batch` rows, so the dropout noise of a fine-tuning depends only on
        // `seed` and the shapes, and is the same for every fine-tuning of a run.
        let noise = (dropout == FinetuneDropout::Kept).then(|| {
            DropoutNoise::of(
                seed,
                batch as i64,
                &self.mlp.hidden_widths(),
                self.mlp.dropout(),
                steps as usize,
            )
        });
        let _reference_rng = noise.is_none().then(|| {
            let held = torch_rng_lock();
            tch::manual_seed(seed as i64);
            held
        });
        let (xt, yt) = data.tensors();
        let mut loss = f64::NAN;
        let mut order: Vec<i64> = (0..data.n as i64).collect();
        let mut pos = data.n;
        for step in 0..steps as usize {
            if pos + batch > data.n {
                order.shuffle(&mut rng);
                pos = 0;
            }
            let idx = Tensor::from_slice(&order[pos..pos + batch]);
            pos += batch;
            let xb = xt.index_select(0, &idx);
            let prediction = match &noise {
                Some(kept) => self.mlp.forward_with_noise(&xb, &kept.step(step)),
                None => self.mlp.forward_t(&xb, true),
            };
            let l = prediction.mse_loss(&yt.index_select(0, &idx), tch::Reduction::Mean);
            opt.backward_step(&l);
            loss = l.double_value(&[]);
        }
        self.meta.finetune_steps += u64::from(steps);
        self.refresh_fast();
        Ok(loss)
    }

    /// The network input for `p` and `goal`, normalised, and how many of its values are used.
    fn normalized_input(&self, p: &Pose, goal: &Pose) -> ([f32; 12], usize) {
        let mut xin = [0f32; 12];
        match self.meta.kind {
            PolicyKind::Hgcil => self
                .meta
                .input
                .normalize(&hgcil_input(p, goal, &self.q_ref), &mut xin),
            PolicyKind::BehaviourCloning => self
                .meta
                .input
                .normalize(&features::encode(p, &self.q_ref), &mut xin[..6]),
        }
        (xin, self.meta.kind.input_width())
    }

    /// The subgoal `p_l` for the current pose `p` and the goal `p_h` (ignored by the BC
    /// baseline). Plain Rust, no allocation beyond two small buffers, no tch call.
    pub fn subgoal(&self, p: &Pose, goal: &Pose) -> Pose {
        features::apply(p, &self.step(p, goal))
    }

    /// The bounded step from `p` to the subgoal ([`features::apply`] turns it into the pose),
    /// what a [`super::SkillEnsemble`] averages over its members.
    pub fn step(&self, p: &Pose, goal: &Pose) -> [f64; 6] {
        let (xin, width) = self.normalized_input(p, goal);
        let yn = self.fast.forward(&xin[..width]);
        let mut step = [0.0; 6];
        self.meta.output.denormalize(&yn, &mut step);
        self.clamp_step(&mut step);
        step
    }

    /// The same as [`Self::subgoal`] through libtorch (for testing the fast path).
    pub fn subgoal_tch(&self, p: &Pose, goal: &Pose) -> Pose {
        let (xin, width) = self.normalized_input(p, goal);
        let x = Tensor::from_slice(&xin[..width]).unsqueeze(0);
        let y = tch::no_grad(|| self.mlp.forward_t(&x, false));
        let yn = Vec::<f32>::try_from(y.flatten(0, -1)).expect("f32 output");
        let mut step = [0.0; 6];
        self.meta.output.denormalize(&yn, &mut step);
        self.clamp_step(&mut step);
        features::apply(p, &step)
    }

    /// Writes `<path>` (JSON metadata) and `<path>` with extension `safetensors` (weights), each
    /// through a temporary file and a rename.
    pub fn save(&self, path: &Path) -> Result<(), PolicyError> {
        let file_err = |file: &Path, message: String| PolicyError::File {
            file: file.to_owned(),
            message,
        };
        let weights = weights_path(path);
        let dir = weights
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let tmp = dir.join(format!(".skill-{}.tmp.safetensors", std::process::id()));
        self.vs
            .save(&tmp)
            .map_err(|e| file_err(&weights, format!("cannot write weights: {e}")))?;
        std::fs::rename(&tmp, &weights)
            .map_err(|e| file_err(&weights, format!("cannot rename: {e}")))?;
        let text =
            serde_json::to_string_pretty(&self.meta).map_err(|e| file_err(path, e.to_string()))?;
        crate::demos::write_atomic(path, text.as_bytes())
            .map_err(|e| file_err(path, format!("cannot write: {e}")))
    }

    /// Loads and validates a policy written by [`Self::save`].
    pub fn load(path: &Path) -> Result<Self, PolicyError> {
        let text = std::fs::read_to_string(path).map_err(|e| PolicyError::File {
            file: path.to_owned(),
            message: format!("cannot read: {e}"),
        })?;
        let meta: PolicyMeta = serde_json::from_str(&text).map_err(|e| PolicyError::File {
            file: path.to_owned(),
            message: format!("line {} column {}: {e}", e.line(), e.column()),
        })?;
        let field = |field: &str, message: String| PolicyError::Field {
            file: path.to_owned(),
            field: field.into(),
            message,
        };
        if meta.format != FORMAT {
            return Err(field(
                "format",
                format!("`{}`, expected `{FORMAT}`", meta.format),
            ));
        }
        if meta.version != VERSION {
            return Err(field(
                "version",
                format!("{} is not supported (expected {VERSION})", meta.version),
            ));
        }
        if meta.hidden.is_empty() || meta.hidden.iter().any(|&h| h == 0 || h > 65_536) {
            return Err(field(
                "hidden",
                format!("{:?} is not a list of layer widths", meta.hidden),
            ));
        }
        if !(meta.dropout.is_finite() && (0.0..1.0).contains(&meta.dropout)) {
            return Err(field(
                "dropout",
                format!("{} is out of range [0, 1)", meta.dropout),
            ));
        }
        if meta.window_goal == 0 || meta.window_subgoal == 0 {
            return Err(field("window_goal", "windows must be at least 1".into()));
        }
        let q = meta.reference_orientation;
        let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        if !norm.is_finite() || (norm - 1.0).abs() > 1e-6 {
            return Err(field(
                "reference_orientation",
                format!("norm {norm} is not 1"),
            ));
        }
        meta.input
            .check(meta.kind.input_width())
            .map_err(|m| field("input", m))?;
        meta.output.check(6).map_err(|m| field("output", m))?;
        if meta.max_step.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
            return Err(field(
                "max_step",
                format!("{:?} must be finite and >= 0", meta.max_step),
            ));
        }
        let mut policy = Self::build(meta)?;
        let weights = weights_path(path);
        policy.vs.load(&weights).map_err(|e| PolicyError::File {
            file: weights.clone(),
            message: format!("weights do not match the metadata: {e}"),
        })?;
        policy.refresh_fast();
        Ok(policy)
    }

    /// An independent copy (same metadata and weights), e.g. to fine-tune from a fixed base.
    pub fn duplicate(&self) -> Result<Self, PolicyError> {
        let mut copy = Self::build(self.meta.clone())?;
        copy.vs.copy(&self.vs)?;
        copy.refresh_fast();
        Ok(copy)
    }

    fn clamp_step(&self, step: &mut [f64; 6]) {
        for (part, &max) in step.chunks_mut(3).zip(&self.meta.max_step) {
            features::shorten_to(part, max);
        }
    }

    pub fn kind(&self) -> PolicyKind {
        self.meta.kind
    }

    fn build(meta: PolicyMeta) -> Result<Self, PolicyError> {
        let vs = nn::VarStore::new(Device::Cpu);
        let mut sizes = vec![meta.kind.input_width() as i64];
        sizes.extend(meta.hidden.iter().map(|&h| i64::from(h)));
        sizes.push(6);
        let mlp = Mlp::new(&vs.root(), &sizes, meta.dropout);
        let q = meta.reference_orientation;
        let q_ref =
            UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[3], q[0], q[1], q[2]));
        let mut p = Self {
            vs,
            mlp,
            meta,
            fast: FastMlp::default(),
            q_ref,
        };
        p.refresh_fast();
        Ok(p)
    }

    fn normalised(&self, x: &[f64], y: &[f64]) -> Data {
        let w = self.meta.kind.input_width();
        let n = x.len() / w;
        let mut xn = vec![0f32; x.len()];
        let mut yn = vec![0f32; y.len()];
        for i in 0..n {
            self.meta
                .input
                .normalize(&x[i * w..(i + 1) * w], &mut xn[i * w..(i + 1) * w]);
            self.meta
                .output
                .normalize(&y[i * 6..(i + 1) * 6], &mut yn[i * 6..(i + 1) * 6]);
        }
        Data { x: xn, y: yn, n }
    }

    fn fit_epochs(
        &mut self,
        train: &Data,
        val: Option<&Data>,
        cfg: &HgcilConfig,
        rng: &mut ChaCha8Rng,
    ) -> Result<TrainReport, PolicyError> {
        let mut opt = nn::Adam::default().build(&self.vs, cfg.learning_rate)?;
        let (xt, yt) = train.tensors();
        let val_t = val.map(Data::tensors);
        let batch = (cfg.batch_size as usize).min(train.n).max(1);
        let mut best = nn::VarStore::new(Device::Cpu);
        let mut sizes = vec![self.meta.kind.input_width() as i64];
        sizes.extend(self.meta.hidden.iter().map(|&h| i64::from(h)));
        sizes.push(6);
        let _shadow = Mlp::new(&best.root(), &sizes, 0.0);
        let mut report = TrainReport {
            samples: 0,
            train_samples: 0,
            epochs: 0,
            best_epoch: 0,
            best_validation_loss: f64::INFINITY,
            steps: 0,
        };
        let mut order: Vec<i64> = (0..train.n as i64).collect();
        for epoch in 1..=cfg.max_epochs {
            order.shuffle(rng);
            for chunk in order.chunks(batch) {
                let idx = Tensor::from_slice(chunk);
                let loss = self
                    .mlp
                    .forward_t(&xt.index_select(0, &idx), true)
                    .mse_loss(&yt.index_select(0, &idx), tch::Reduction::Mean);
                opt.backward_step(&loss);
                report.steps += 1;
            }
            let (ex, ey) = val_t.as_ref().map_or((&xt, &yt), |(a, b)| (a, b));
            let l = tch::no_grad(|| {
                self.mlp
                    .forward_t(ex, false)
                    .mse_loss(ey, tch::Reduction::Mean)
                    .double_value(&[])
            });
            report.epochs = epoch;
            if l < report.best_validation_loss {
                report.best_validation_loss = l;
                report.best_epoch = epoch;
                best.copy(&self.vs)?;
            } else if epoch - report.best_epoch >= cfg.patience.max(1) {
                break;
            }
        }
        self.vs.copy(&best)?;
        Ok(report)
    }

    /// Copies the weights into the plain-Rust inference network.
    fn refresh_fast(&mut self) {
        let vars = self.vs.variables();
        let layers = self.meta.hidden.len() + 1;
        self.fast.layers = (0..layers)
            .map(|i| {
                let w = &vars[&format!("l{i}.weight")];
                let b = &vars[&format!("l{i}.bias")];
                let (rows, cols) = w.size2().expect("2-D weight");
                (
                    Vec::<f32>::try_from(w.flatten(0, -1)).expect("f32 weights"),
                    Vec::<f32>::try_from(b.flatten(0, -1)).expect("f32 bias"),
                    rows as usize,
                    cols as usize,
                )
            })
            .collect();
    }
}

impl Data {
    fn tensors(&self) -> (Tensor, Tensor) {
        let w = (self.x.len() / self.n) as i64;
        (
            Tensor::from_slice(&self.x)
                .reshape([self.n as i64, w])
                .to_kind(Kind::Float),
            Tensor::from_slice(&self.y)
                .reshape([self.n as i64, 6])
                .to_kind(Kind::Float),
        )
    }
}

/// `<model>.json` -> `<model>.safetensors`.
pub fn weights_path(meta: &Path) -> PathBuf {
    meta.with_extension("safetensors")
}

/// The MLP in evaluation mode (dropout off) as plain f32 matrix-vector products: a single pose
/// costs no tch dispatch (tens of microseconds for 3 x 256).
#[derive(Debug, Clone, Default)]
struct FastMlp {
    /// (weights row-major rows x cols, bias, rows, cols)
    layers: Vec<(Vec<f32>, Vec<f32>, usize, usize)>,
}

impl FastMlp {
    fn forward(&self, x: &[f32]) -> Vec<f32> {
        let mut cur = x.to_vec();
        let last = self.layers.len() - 1;
        for (i, (w, b, rows, cols)) in self.layers.iter().enumerate() {
            debug_assert_eq!(cur.len(), *cols);
            let mut next = b.clone();
            for (r, out) in next.iter_mut().enumerate() {
                *out += dot(&w[r * cols..(r + 1) * cols], &cur);
            }
            debug_assert_eq!(next.len(), *rows);
            if i < last {
                for v in &mut next {
                    *v = v.max(0.0);
                }
            }
            cur = next;
        }
        cur
    }
}

/// Dot product in eight independent lanes: a plain iterator sum of f32 is a serial dependency
/// chain that the compiler may not reorder, this one vectorises.
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    let chunks = a.len() / 8;
    for c in 0..chunks {
        let (x, y) = (&a[c * 8..c * 8 + 8], &b[c * 8..c * 8 + 8]);
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut sum: f32 = acc.iter().sum();
    for i in chunks * 8..a.len() {
        sum += a[i] * b[i];
    }
    sum
}
