//! The environment interface SAC trains against, and its implementations.
//!
//! SAC never knows which task it drives: an [`Environment`] exposes its observation and action
//! [`BoxSpec`]s, a `reset` and a `step`. Observations and actions are `f32` vectors in the
//! environment's own units; the agent works in [-1, 1]^|A| and rescales with
//! [`BoxSpec::unscale`] (as Stable-Baselines3 does). Observations are written into a buffer the
//! caller owns, so stepping allocates nothing.
//!
//! Episode ends follow Gymnasium: `terminated` means the MDP reached a terminal state (no
//! bootstrapping past it), `truncated` means a time limit or an outside reason cut the episode
//! (the next state still has a value). The replay buffer stores only `terminated`.

pub mod pendulum;

pub use pendulum::Pendulum;

/// An axis-aligned box: per-dimension lower and upper bounds.
#[derive(Debug, Clone, PartialEq)]
pub struct BoxSpec {
    pub low: Vec<f32>,
    pub high: Vec<f32>,
}

impl BoxSpec {
    /// A box; panics if the bounds differ in length or are not ordered (specs are constants of
    /// an environment, so a bad one is a programming error).
    pub fn new(low: Vec<f32>, high: Vec<f32>) -> Self {
        assert_eq!(low.len(), high.len(), "box bounds differ in length");
        assert!(
            low.iter().zip(&high).all(|(l, h)| l <= h),
            "box lower bound above upper bound"
        );
        Self { low, high }
    }

    /// Number of dimensions.
    pub fn dim(&self) -> usize {
        self.low.len()
    }

    /// Maps `unit` in [-1, 1]^dim to the box (affine, per dimension), writing into `out`.
    pub fn unscale(&self, unit: &[f32], out: &mut [f32]) {
        for (i, o) in out.iter_mut().enumerate() {
            let (l, h) = (self.low[i], self.high[i]);
            *o = l + 0.5 * (unit[i].clamp(-1.0, 1.0) + 1.0) * (h - l);
        }
    }
}

/// What one step reports besides the next observation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition {
    pub reward: f64,
    /// The MDP reached a terminal state: the target does not bootstrap from the next state.
    pub terminated: bool,
    /// The episode was cut (time limit): the next state is not terminal, it just is not followed.
    pub truncated: bool,
}

/// Why an environment could not reset or step.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error("action has {got} dimensions, the action spec has {expected}")]
    ActionShape { expected: usize, got: usize },
    #[error("observation buffer has {got} elements, the observation spec has {expected}")]
    ObservationShape { expected: usize, got: usize },
    #[error("step called before reset or after the episode ended")]
    NotRunning,
    /// The backend (simulator, robot link) failed; the message says what.
    #[error("environment backend: {0}")]
    Backend(String),
}

/// Action dimensions that act only in some states: where observation component `obs_index` is
/// 0 the environment ignores `dims`, and 1 where it reads them. SAC feeds its critics the
/// gated action (those dimensions times the component), so the critics do not have to learn
/// that the ignored dimensions do nothing and the actor cannot chase their errors there.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ActionGate {
    pub obs_index: usize,
    pub dims: std::ops::Range<usize>,
}

/// Candidates an environment offers for its gated dimensions (see
/// [`Environment::gated_elites`]).
#[derive(Debug, Clone, PartialEq)]
pub struct GatedElites<'a> {
    /// The chance that this step's gated dimensions take a perturbed candidate.
    pub chance: f64,
    /// Standard deviation of the Gaussian perturbation, before the tanh squash.
    pub std: f64,
    /// The candidates, in action units and the gated dimensions' order.
    pub vectors: Vec<&'a [f64]>,
}

/// A reinforcement-learning environment with continuous boxes for observation and action.
pub trait Environment {
    /// A short name, part of the checkpoint's configuration hash.
    fn name(&self) -> &str;
    fn observation_spec(&self) -> &BoxSpec;
    fn action_spec(&self) -> &BoxSpec;
    /// Starts an episode and writes the first observation into `obs`. `Some(seed)` reseeds the
    /// environment's own random generator first (Gymnasium's `reset(seed=...)`).
    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<(), EnvError>;
    /// Applies `action` (environment units, clipped by the environment) for one step and writes
    /// the next observation into `obs`.
    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<Transition, EnvError>;
    /// Action dimensions that only act in some states (see [`ActionGate`]); `None` (the
    /// default): every dimension acts at every step.
    fn action_gate(&self) -> Option<ActionGate> {
        None
    }
    /// The chance that this step's gated dimensions should be the policy's deterministic
    /// action (tanh of its mean) instead of a sample; 0 (the default): a sample.
    fn gated_mean_chance(&self) -> f64 {
        0.0
    }
    /// Candidates for this step's gated dimensions from the environment's own search, one of
    /// which, perturbed, replaces the policy's sample with the given chance; `None` (the
    /// default): none.
    fn gated_elites(&self) -> Option<GatedElites<'_>> {
        None
    }
    /// True if the observation tells the agent how much of the episode is left, so the time
    /// limit is a real terminal state of the MDP the agent sees and the TD target must not
    /// bootstrap through it (Pardo et al. 2018, "Time Limits in Reinforcement Learning"): the
    /// state at the limit never appears as a training input, so a bootstrap there reads an
    /// untrained extrapolation of the critic. False (the default, Gymnasium's convention for an
    /// observation without time): truncation bootstraps.
    fn time_limit_is_terminal(&self) -> bool {
        false
    }
    /// The full state (including its random generator), so a checkpoint can resume mid-episode
    /// exactly. `None` (the default) means the environment cannot: a resumed run starts a new
    /// episode instead.
    fn snapshot(&self) -> Option<serde_json::Value> {
        None
    }
    /// Restores what [`Environment::snapshot`] returned.
    fn restore(&mut self, _state: &serde_json::Value) -> Result<(), EnvError> {
        Err(EnvError::Backend(format!(
            "{} cannot restore a snapshot",
            self.name()
        )))
    }
}

/// Checks buffer lengths against the specs; for implementations.
pub fn check_shapes(
    env: &dyn Environment,
    action: Option<&[f32]>,
    obs: &[f32],
) -> Result<(), EnvError> {
    if let Some(a) = action
        && a.len() != env.action_spec().dim()
    {
        return Err(EnvError::ActionShape {
            expected: env.action_spec().dim(),
            got: a.len(),
        });
    }
    if obs.len() != env.observation_spec().dim() {
        return Err(EnvError::ObservationShape {
            expected: env.observation_spec().dim(),
            got: obs.len(),
        });
    }
    Ok(())
}
