//! The environment loop of SAC (Stable-Baselines3's `learn` with `train_freq = 1`), evaluation,
//! and the SIGINT/SIGTERM flag that makes a run checkpoint before it stops.

use super::checkpoint::{self, CheckpointError};
use super::rng::Stream;
use super::{ReplayBuffer, Sac, UpdateStats, streams};
use crate::env::{EnvError, Environment};
use serde::{Deserialize, Serialize};
use shared::config::SacConfig;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

/// Progress of a run; all of it is checkpointed.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Counters {
    /// Environment steps taken.
    pub steps: u64,
    /// Episodes finished.
    pub episodes: u64,
    /// Steps into the current episode.
    pub episode_steps: u64,
    /// Undiscounted return of the current episode so far.
    pub episode_return: f64,
}

/// What one environment step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    /// The return of the episode that ended with this step, if one did.
    pub episode_return: Option<f64>,
    /// Statistics of the last gradient update of this step, if one ran.
    pub update: Option<UpdateStats>,
}

/// SAC, its replay buffer and one environment, stepped one transition at a time.
#[derive(Debug)]
pub struct Trainer<E: Environment> {
    pub env: E,
    pub agent: Sac,
    pub buffer: ReplayBuffer,
    pub counters: Counters,
    pub(crate) obs: Vec<f32>,
    next_obs: Vec<f32>,
    action: Vec<f32>,
    env_action: Vec<f32>,
    pub(crate) sample_rng: Stream,
    pub(crate) explore_rng: Stream,
    /// The environment must be reset before the next step.
    pub(crate) needs_reset: bool,
    pub(crate) seed: u64,
    /// Sums of the current episode's update statistics and their count.
    episode_updates: (UpdateStats, u32),
    last_episode_updates: Option<UpdateStats>,
}

impl<E: Environment> Trainer<E> {
    /// A fresh run; the environment's first reset is seeded with `seed`.
    pub fn new(env: E, cfg: &SacConfig, seed: u64) -> Self {
        let o = env.observation_spec().dim();
        let a = env.action_spec().dim();
        // Capacity as configured; pages of the preallocated buffer are touched only as it fills.
        let capacity = usize::try_from(cfg.buffer_capacity).unwrap_or(usize::MAX);
        let mut agent = Sac::new(cfg, o, a, seed);
        agent.gate = env.action_gate();
        Self {
            agent,
            buffer: ReplayBuffer::new(capacity, o, a)
                .with_n_step(cfg.n_step.max(1) as usize, cfg.gamma),
            counters: Counters::default(),
            obs: vec![0.0; o],
            next_obs: vec![0.0; o],
            action: vec![0.0; a],
            env_action: vec![0.0; a],
            sample_rng: Stream::new(seed, streams::SAMPLE),
            explore_rng: Stream::new(seed, streams::EXPLORE),
            needs_reset: true,
            seed,
            episode_updates: (UpdateStats::default(), 0),
            last_episode_updates: None,
            env,
        }
    }

    /// One environment step, then `gradient_steps` updates once more than `learning_starts`
    /// steps were taken. Before `learning_starts` actions are uniform in [-1, 1]^|A|.
    pub fn step(&mut self) -> Result<StepOutcome, EnvError> {
        if self.needs_reset {
            // Only the very first reset is seeded; later ones continue the env's own stream.
            let seed =
                (self.counters.steps == 0 && self.counters.episodes == 0).then_some(self.seed);
            self.env.reset(seed, &mut self.obs)?;
            self.needs_reset = false;
            self.counters.episode_steps = 0;
            self.counters.episode_return = 0.0;
        }
        let cfg = &self.agent.cfg;
        if self.counters.steps < cfg.learning_starts && !cfg.has_prior() {
            for a in &mut self.action {
                *a = self.explore_rng.uniform(-1.0, 1.0);
            }
        } else {
            self.agent.act(&self.obs, false, &mut self.action);
            self.mean_gated_dims();
            self.search_gated_dims();
            self.elite_gated_dims();
        }
        self.env
            .action_spec()
            .unscale(&self.action, &mut self.env_action);
        let t = self.env.step(&self.env_action, &mut self.next_obs)?;
        // A truncation is stored as non-terminal (the target bootstraps through the time limit)
        // unless the observation carries the time left.
        let terminal = t.terminated || (t.truncated && self.env.time_limit_is_terminal());
        self.buffer.push(
            &self.obs,
            &self.action,
            t.reward as f32,
            &self.next_obs,
            terminal,
        );
        self.counters.steps += 1;
        self.counters.episode_steps += 1;
        self.counters.episode_return += t.reward;
        std::mem::swap(&mut self.obs, &mut self.next_obs);
        let mut episode_return = None;
        if t.terminated || t.truncated {
            self.buffer.end_episode();
            self.counters.episodes += 1;
            episode_return = Some(self.counters.episode_return);
            self.needs_reset = true;
        }
        let mut update = None;
        if self.counters.steps > self.agent.cfg.learning_starts {
            let batch_size = self.agent.cfg.batch_size as usize;
            for _ in 0..self.agent.cfg.gradient_steps {
                let batch = self
                    .buffer
                    .sample(batch_size, &mut self.sample_rng, self.agent.device);
                let stats = self.agent.update(&batch);
                self.episode_updates.0.accumulate(&stats);
                self.episode_updates.1 += 1;
                update = Some(stats);
            }
        }
        if episode_return.is_some() {
            let (sum, n) = std::mem::take(&mut self.episode_updates);
            self.last_episode_updates = (n > 0).then(|| sum.scaled(1.0 / f64::from(n)));
        }
        Ok(StepOutcome {
            episode_return,
            update,
        })
    }

    /// Where the gate is open, replaces the gated dimensions of the behaviour action with the
    /// actor's deterministic ones with the environment's `gated_mean_chance`. The random draw
    /// is only made where that chance is positive, so a run without it is unchanged.
    fn mean_gated_dims(&mut self) {
        let chance = self.env.gated_mean_chance();
        if chance <= 0.0 {
            return;
        }
        let Some(gate) = self.agent.gate.clone() else {
            return;
        };
        if self.obs[gate.obs_index] < 0.5 || self.explore_rng.uniform(0.0, 1.0) >= chance as f32 {
            return;
        }
        let mut mean = vec![0.0f32; self.action.len()];
        self.agent.act(&self.obs, true, &mut mean);
        self.action[gate.dims.clone()].copy_from_slice(&mean[gate.dims]);
    }

    /// With probability `gated_search`, where the action gate is open, replaces the gated
    /// dimensions of the behaviour action with a draw from the initial policy.
    fn search_gated_dims(&mut self) {
        let cfg = &self.agent.cfg;
        let Some(gate) = &self.agent.gate else {
            return;
        };
        if cfg.gated_search <= 0.0
            || self.obs[gate.obs_index] < 0.5
            || self.explore_rng.uniform(0.0, 1.0) >= cfg.gated_search as f32
        {
            return;
        }
        let mut noise = vec![0.0f32; gate.dims.len()];
        self.explore_rng.fill_normal(&mut noise);
        for (i, e) in gate.dims.clone().zip(noise) {
            self.action[i] = match (cfg.initial_action.get(i), cfg.initial_std.len()) {
                (None, _) => self.explore_rng.uniform(-1.0, 1.0),
                (Some(m), n) => {
                    let std = if n == 0 {
                        1.0
                    } else {
                        cfg.initial_std[i.min(n - 1)]
                    };
                    (m.clamp(-0.95, 0.95).atanh() + std * f64::from(e)).tanh() as f32
                }
            };
        }
    }

    /// Where the gate is open, with the environment's chance, replaces the gated dimensions of
    /// the behaviour action with one of the environment's candidates (chosen uniformly),
    /// perturbed by Gaussian noise before the tanh squash. The random draws are only made where
    /// the environment offers candidates, so a run without them is unchanged.
    fn elite_gated_dims(&mut self) {
        let Some(gate) = &self.agent.gate else {
            return;
        };
        if self.obs[gate.obs_index] < 0.5 {
            return;
        }
        let Some(elites) = self.env.gated_elites() else {
            return;
        };
        if elites.vectors.is_empty() || self.explore_rng.uniform(0.0, 1.0) >= elites.chance as f32 {
            return;
        }
        let pick = ((self.explore_rng.uniform(0.0, 1.0) * elites.vectors.len() as f32) as usize)
            .min(elites.vectors.len() - 1);
        let mut noise = vec![0.0f32; gate.dims.len()];
        self.explore_rng.fill_normal(&mut noise);
        for ((i, e), centre) in gate.dims.clone().zip(noise).zip(elites.vectors[pick]) {
            let centre = centre.clamp(-0.999, 0.999).atanh();
            self.action[i] = (centre + elites.std * f64::from(e)).tanh() as f32;
        }
    }

    /// Writes a checkpoint directory `step-<steps>` under `root` (atomically) and keeps the
    /// newest `keep` checkpoints.
    pub fn save_checkpoint(&self, root: &Path, keep: usize) -> Result<PathBuf, CheckpointError> {
        checkpoint::save(root, self, keep)
    }

    /// Restores a checkpoint directory written for the same config and environment.
    pub fn load_checkpoint(&mut self, dir: &Path) -> Result<(), CheckpointError> {
        checkpoint::load(dir, self)
    }

    /// Resumes from the newest checkpoint under `root`; `Ok(None)` if there is none.
    pub fn resume_latest(&mut self, root: &Path) -> Result<Option<PathBuf>, CheckpointError> {
        match checkpoint::latest(root)? {
            Some(dir) => {
                self.load_checkpoint(&dir)?;
                Ok(Some(dir))
            }
            None => Ok(None),
        }
    }

    /// The mean update statistics over the last finished episode's steps (`None` if no update
    /// ran during it).
    pub fn last_episode_updates(&self) -> Option<UpdateStats> {
        self.last_episode_updates
    }

    /// The current observation (the one the next step acts on).
    pub fn observation(&self) -> &[f32] {
        &self.obs
    }
}

/// Runs `episodes` episodes with the deterministic policy tanh(mu); episode `k` is reset with
/// seed `seed + k`. Returns the undiscounted return of each.
pub fn evaluate<E: Environment>(
    agent: &mut Sac,
    env: &mut E,
    episodes: u32,
    seed: u64,
) -> Result<Vec<f64>, EnvError> {
    let o = env.observation_spec().dim();
    let a = env.action_spec().dim();
    let (mut obs, mut action, mut env_action) = (vec![0.0; o], vec![0.0; a], vec![0.0; a]);
    let mut returns = Vec::with_capacity(episodes as usize);
    for k in 0..episodes {
        env.reset(Some(seed + u64::from(k)), &mut obs)?;
        let mut ret = 0.0;
        loop {
            agent.act(&obs, true, &mut action);
            env.action_spec().unscale(&action, &mut env_action);
            let t = env.step(&env_action, &mut obs)?;
            ret += t.reward;
            if t.terminated || t.truncated {
                break;
            }
        }
        returns.push(ret);
    }
    Ok(returns)
}

/// Keeps freed tensor memory in the process instead of returning it to the kernel after
/// every op. libtorch allocates each intermediate of an update anew; glibc serves blocks of
/// a few hundred KiB (a 256 x 256 activation) by mmap and returns them on free, so every
/// update page-faults its activations again (measured here: about 2 ms of system time per
/// SAC step at 256 x 256). With a 32 MiB mmap threshold and a large trim threshold they are
/// reused from the heap. Call once at program start, before training.
pub fn tune_allocator() {
    // SAFETY: mallopt only changes allocator parameters; glibc-specific, a no-op elsewhere.
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 512 << 20);
    }
}

/// A libtorch intra-op thread count for this machine now: the available cores minus the
/// 1-minute load average (rounded), at least 1. GNU OpenMP threads that share cores with other
/// busy processes spin at every barrier; measured on 2 cores at a load of 3-5, two threads ran
/// a SAC update 4-8x slower than one.
pub fn default_threads() -> i32 {
    let cores = std::thread::available_parallelism()
        .map(|n| n.get() as f64)
        .unwrap_or(1.0);
    let load = std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse::<f64>().ok())
        .unwrap_or(0.0);
    (cores - load).round().max(1.0) as i32
}

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(sig: libc::c_int) {
    // Only async-signal-safe work: an atomic store, and restoring the default action so a
    // second Ctrl-C stops a run that is stuck.
    STOP.store(true, Ordering::SeqCst);
    // SAFETY: signal(2) is async-signal-safe.
    unsafe {
        libc::signal(sig, libc::SIG_DFL);
    }
}

/// Makes SIGINT and SIGTERM set the flag [`stop_requested`] reads, instead of killing the
/// process, so the training loop can write a checkpoint and exit cleanly.
pub fn install_signal_handlers() -> std::io::Result<()> {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: a zeroed sigaction with a handler that only stores to an atomic is valid.
        let rc = unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_signal as *const () as libc::sighandler_t;
            libc::sigemptyset(&mut sa.sa_mask);
            libc::sigaction(sig, &sa, std::ptr::null_mut())
        };
        if rc != 0 {
            return Err(std::io::Error::last_os_error());
        }
    }
    Ok(())
}

/// Whether SIGINT or SIGTERM arrived since the handlers were installed.
pub fn stop_requested() -> bool {
    STOP.load(Ordering::SeqCst)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Pendulum;

    fn tiny() -> SacConfig {
        SacConfig {
            hidden: vec![16, 16],
            batch_size: 8,
            learning_starts: 20,
            buffer_capacity: 1000,
            cuda: false,
            ..SacConfig::default()
        }
    }

    /// A Pendulum time limit is a truncation: the stored transition is not terminal, so its
    /// target bootstraps.
    #[test]
    fn time_limit_is_stored_as_non_terminal() {
        let mut tr = Trainer::new(Pendulum::new(0), &tiny(), 0);
        let mut ends = vec![];
        for _ in 0..400 {
            if let Some(r) = tr.step().unwrap().episode_return {
                ends.push((tr.counters.steps, r));
            }
        }
        assert_eq!(ends.len(), 2);
        assert_eq!(ends[0].0, 200);
        assert_eq!(tr.counters.episodes, 2);
        assert_eq!(tr.agent.updates, 400 - 20);
        for i in 0..400 {
            assert!(!tr.buffer.get(i).4, "transition {i} marked terminal");
        }
        // The last transition of the first episode leads to its real final observation, not
        // the next episode's first one.
        let (_, _, _, next_199, _) = tr.buffer.get(199);
        let (obs_200, ..) = tr.buffer.get(200);
        assert_ne!(next_199, obs_200);
    }

    /// Where the gate is open, `gated_search` of the behaviour actions take their gated
    /// dimensions from the initial policy; elsewhere, and at 0, the actor's action stands.
    #[test]
    fn gated_search_draws_the_gated_dims_from_the_initial_policy() {
        let mut tr = Trainer::new(Pendulum::new(0), &tiny(), 0);
        tr.agent.gate = Some(crate::env::ActionGate {
            obs_index: 0,
            dims: 0..1,
        });
        tr.agent.cfg.initial_action = vec![0.9];
        tr.agent.cfg.initial_std = vec![0.01];
        let draw = |tr: &mut Trainer<Pendulum>, gate: f32| {
            tr.obs[0] = gate;
            tr.action[0] = -0.5;
            tr.search_gated_dims();
            tr.action[0]
        };
        assert_eq!(
            draw(&mut tr, 1.0),
            -0.5,
            "gated_search 0 leaves the actor's action"
        );
        tr.agent.cfg.gated_search = 1.0;
        assert_eq!(
            draw(&mut tr, 0.0),
            -0.5,
            "a closed gate leaves the actor's action"
        );
        let a = draw(&mut tr, 1.0);
        assert!(
            (a - 0.9).abs() < 0.01,
            "initial policy tanh(atanh(0.9) + 0.01 e): {a}"
        );
        tr.agent.cfg.gated_search = 0.5;
        let searched = (0..2000).filter(|_| draw(&mut tr, 1.0) != -0.5).count();
        assert!((900..1100).contains(&searched), "{searched} of 2000 at 0.5");
        // Without an initial policy the draw is uniform in [-1, 1].
        tr.agent.cfg.gated_search = 1.0;
        tr.agent.cfg.initial_action.clear();
        let u: Vec<f32> = (0..2000).map(|_| draw(&mut tr, 1.0)).collect();
        assert!(u.iter().all(|a| (-1.0..=1.0).contains(a)));
        let below = u.iter().filter(|a| **a < 0.0).count();
        assert!((900..1100).contains(&below), "{below} of 2000 below 0");
    }

    /// Pendulum with the environment hooks a test sets: a time limit reported as terminal (as
    /// an environment whose observation carries the time left does), and a chance of asking for
    /// the actor's mean in the gated dimensions.
    struct HookedPendulum {
        inner: Pendulum,
        time_limit_is_terminal: bool,
        gated_mean_chance: f64,
        /// Offered as `gated_elites` (chance, std, candidates) where set.
        elites: Option<(f64, f64, Vec<Vec<f64>>)>,
    }

    impl HookedPendulum {
        fn new(time_limit_is_terminal: bool, gated_mean_chance: f64) -> Self {
            Self {
                inner: Pendulum::new(0),
                time_limit_is_terminal,
                gated_mean_chance,
                elites: None,
            }
        }
    }

    impl Environment for HookedPendulum {
        fn name(&self) -> &str {
            "hooked-pendulum"
        }
        fn observation_spec(&self) -> &crate::env::BoxSpec {
            self.inner.observation_spec()
        }
        fn action_spec(&self) -> &crate::env::BoxSpec {
            self.inner.action_spec()
        }
        fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<(), EnvError> {
            self.inner.reset(seed, obs)
        }
        fn step(
            &mut self,
            action: &[f32],
            obs: &mut [f32],
        ) -> Result<crate::env::Transition, EnvError> {
            self.inner.step(action, obs)
        }
        fn time_limit_is_terminal(&self) -> bool {
            self.time_limit_is_terminal
        }
        fn gated_mean_chance(&self) -> f64 {
            self.gated_mean_chance
        }
        fn gated_elites(&self) -> Option<crate::env::GatedElites<'_>> {
            self.elites
                .as_ref()
                .map(|(chance, std, vectors)| crate::env::GatedElites {
                    chance: *chance,
                    std: *std,
                    vectors: vectors.iter().map(|v| &v[..]).collect(),
                })
        }
    }

    /// A trainer whose action 0 is gated by observation 0.
    fn gated_trainer() -> Trainer<HookedPendulum> {
        let mut tr = Trainer::new(HookedPendulum::new(false, 0.0), &tiny(), 0);
        tr.agent.gate = Some(crate::env::ActionGate {
            obs_index: 0,
            dims: 0..1,
        });
        tr
    }

    /// Action 0 after `hook` ran on a behaviour action of 2.0 (outside tanh's range, so no
    /// actor output or candidate equals it), with the gate at `gate`.
    fn gated_draw(
        tr: &mut Trainer<HookedPendulum>,
        gate: f32,
        hook: impl Fn(&mut Trainer<HookedPendulum>),
    ) -> f32 {
        tr.obs[0] = gate;
        tr.action[0] = 2.0;
        hook(tr);
        tr.action[0]
    }

    /// Checks that `hook`, on a hooked environment that asks for nothing, leaves the sample and
    /// draws nothing from the exploration stream; returns a fresh gated trainer.
    fn leaves_the_sample_and_the_stream(
        hook: impl Fn(&mut Trainer<HookedPendulum>),
    ) -> Trainer<HookedPendulum> {
        let mut tr = gated_trainer();
        let next = tr.explore_rng.uniform(0.0, 1.0);
        let mut again = gated_trainer();
        assert_eq!(gated_draw(&mut again, 1.0, &hook), 2.0, "the sample stays");
        assert_eq!(
            again.explore_rng.uniform(0.0, 1.0),
            next,
            "nothing drawn from the exploration stream"
        );
        gated_trainer()
    }

    /// Where the gate is open, the environment's elite chance of the behaviour actions take
    /// their gated dimensions from one of its candidates, perturbed before the squash; without
    /// candidates no random draw is made.
    #[test]
    fn gated_elites_replace_the_gated_dims_with_a_perturbed_candidate() {
        let hook = |tr: &mut Trainer<HookedPendulum>| tr.elite_gated_dims();
        let draw = |tr: &mut Trainer<HookedPendulum>, gate: f32| gated_draw(tr, gate, hook);
        // Without candidates the sample stays and no random number is drawn.
        let mut tr = leaves_the_sample_and_the_stream(hook);
        tr.env.elites = Some((1.0, 0.01, vec![vec![0.5], vec![-0.5]]));
        assert_eq!(draw(&mut tr, 0.0), 2.0, "a closed gate leaves the sample");
        let draws: Vec<f32> = (0..2000).map(|_| draw(&mut tr, 1.0)).collect();
        let near = |c: f32| draws.iter().filter(|a| (**a - c).abs() < 0.05).count();
        assert_eq!(
            near(0.5) + near(-0.5),
            2000,
            "every draw is near a candidate"
        );
        assert!(
            (900..1100).contains(&near(0.5)),
            "{} of 2000 near 0.5",
            near(0.5)
        );
        let spread = |c: f32| {
            draws
                .iter()
                .filter(|a| (**a - c).abs() < 0.05)
                .map(|a| (a - c).abs())
                .sum::<f32>()
        };
        assert!(spread(0.5) > 0.0, "the candidate is perturbed");
        tr.env.elites = Some((0.5, 0.01, vec![vec![0.5]]));
        let replaced = (0..2000).filter(|_| draw(&mut tr, 1.0) != 2.0).count();
        assert!((900..1100).contains(&replaced), "{replaced} of 2000 at 0.5");
    }

    /// Where the gate is open, the environment's `gated_mean_chance` of the behaviour actions
    /// take their gated dimensions from tanh(mu); at 0 no random draw is made.
    #[test]
    fn gated_mean_chance_replaces_the_gated_dims_with_the_actors_mean() {
        let hook = |tr: &mut Trainer<HookedPendulum>| tr.mean_gated_dims();
        let draw = |tr: &mut Trainer<HookedPendulum>, gate: f32| gated_draw(tr, gate, hook);
        // At chance 0 the sample stays and no random number is drawn.
        let mut tr = leaves_the_sample_and_the_stream(hook);
        let mut mean = [0.0f32];
        tr.env.gated_mean_chance = 1.0;
        assert_eq!(draw(&mut tr, 0.0), 2.0, "a closed gate leaves the sample");
        let a = draw(&mut tr, 1.0);
        tr.agent.act(&tr.obs.clone(), true, &mut mean);
        assert_eq!(a, mean[0], "chance 1: the deterministic action");
        tr.env.gated_mean_chance = 0.5;
        let replaced = (0..2000).filter(|_| draw(&mut tr, 1.0) != 2.0).count();
        assert!((900..1100).contains(&replaced), "{replaced} of 2000 at 0.5");
    }

    /// An environment whose observation carries the time left: its time limit is stored as
    /// terminal (no bootstrap), and only there.
    #[test]
    fn time_limit_is_terminal_when_the_environment_says_so() {
        let mut tr = Trainer::new(HookedPendulum::new(true, 0.0), &tiny(), 0);
        for _ in 0..400 {
            tr.step().unwrap();
        }
        for i in 0..400 {
            let terminal = tr.buffer.get(i).4;
            assert_eq!(terminal, i == 199 || i == 399, "transition {i}");
        }
    }

    #[test]
    fn same_seed_same_run() {
        let run = |seed| {
            let mut tr = Trainer::new(Pendulum::new(seed), &tiny(), seed);
            for _ in 0..60 {
                tr.step().unwrap();
            }
            let mut o = vec![0.0f32; 1];
            tr.agent.act(&[1.0, 0.0, 0.0], true, &mut o);
            (tr.buffer.get(59).0.to_vec(), o)
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3), run(4));
    }
}
