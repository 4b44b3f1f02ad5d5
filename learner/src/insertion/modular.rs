//! The modular learning strategy of Algorithm 1 (paper section 4.2).
//!
//! While no success has been seen, the 12 DMP dimensions of the SAC action (C_t 6, delta-omega 6)
//! are free: they are taken from the agent at the first step of each episode. On a success they
//! are frozen (flag = 1) at the values that succeeded and only the 14 controller dimensions keep
//! learning; after `kappa` consecutive failures with frozen values they are released again
//! (flag = 0). The end-to-end variant of the ablation (section 5.4.3) never freezes them.
//!
//! `recall` (not in the paper, off by default) brings back the released vector with the most
//! successes when the actor's free proposals keep failing after a release (docs/learning.md,
//! "Recall").
//!
//! `pitch_bins` (not in the paper, 1 by default) gives each part of the start-pitch range its
//! own flag, counter and frozen vector: one vector that inserts from half the pitch range and
//! fails from the other is then kept for the half it serves, while the other half's episodes
//! search on (docs/learning.md, "Pitch bins"). With `share_vectors` a vector found in one bin is
//! first tried in the bins that have none.
//!
//! `elite_proposals` (not in the paper, off by default) keeps the DMP vectors whose episodes came
//! closest to the goal and offers perturbed copies of the best ones as free proposals
//! (docs/learning.md, "Elite proposals").
//!
//! `keep_rate` (not in the paper, off by default) keeps a frozen vector through `kappa`
//! failures in a row while it still inserts that share of its last `KEEP_WINDOW` episodes
//! (docs/learning.md, "Keeping a proven vector").

use shared::config::ModularConfig;

/// Number of DMP dimensions of the action.
pub const DMP_PARAMS: usize = 12;

/// Successes while frozen that make a released vector one `recall` may bring back. A vector
/// that inserted once and was released at once (the lucky draws before SAC has learned
/// anything) is not worth returning to: recalled, it cut the actor's search after every release
/// to `recall` episodes. Five successes before kappa = 3 failures in a row means the vector
/// inserted about half of the starts or more.
pub const RECALL_MIN_SUCCESSES: u32 = 5;

/// The vectors with the closest mean approach that `elite_proposals` draws from. Five: a
/// vector that inserted once by luck and then failed its frozen episodes falls out of the few
/// best as its mean grows, and a handful keeps the draws from collapsing onto one vector.
pub const ELITE_SIZE: usize = 5;

/// Vectors whose approach is remembered (the best by mean, the rest forgotten): enough that a
/// frozen vector's entry survives the free episodes around it.
const ELITE_ARCHIVE: usize = 32;

/// The frozen episodes over which `keep_rate` judges a vector: Algorithm 1's convergence window.
/// Short enough that a vector the controller has stopped serving falls below the rate within a
/// few more failures; long enough that three failures in a row leave a vector that inserts
/// 85 % of its starts at 0.85.
pub const KEEP_WINDOW: usize = 20;

/// A DMP vector and the closest approach to the goal of the episodes run with it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EliteVector {
    pub params: [f64; DMP_PARAMS],
    /// Mean over `episodes` of each episode's closest distance to the goal, m.
    pub mean_closest_m: f64,
    pub episodes: u32,
}

/// Algorithm 1's state: of the run, or of one start-pitch bin with `pitch_bins` > 1.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
struct BinState {
    /// Algorithm 1's flag: `Some(params)` while the DMP parameters are frozen.
    frozen: Option<[f64; DMP_PARAMS]>,
    /// Algorithm 1's counter of consecutive failures while frozen.
    failures: u32,
    /// Successes of the frozen vector since it was frozen (with those it had before, for a
    /// recalled vector).
    #[serde(default)]
    frozen_successes: u32,
    /// The released vector with the most successes while frozen, and that count.
    #[serde(default)]
    best: Option<([f64; DMP_PARAMS], u32)>,
    /// Consecutive failures with free parameters since the last release or recall.
    #[serde(default)]
    free_failures: u32,
    /// Releases of this state's vectors, for `mean_proposals` (named apart from the run's
    /// `releases`, which the flattened active state sits beside in a snapshot).
    #[serde(default)]
    bin_releases: u32,
    /// Outcomes (true: inserted) of the frozen vector's last `KEEP_WINDOW` episodes, oldest
    /// first, the success that froze it included; empty for a vector frozen otherwise (shared
    /// from another bin, recalled, given to `freeze`).
    #[serde(default)]
    recent_outcomes: Vec<bool>,
}

impl BinState {
    /// Freezes `vector` with fresh failure counters (Algorithm 1's flag set); the success count
    /// is the caller's.
    fn hold(&mut self, vector: [f64; DMP_PARAMS]) {
        self.frozen = Some(vector);
        self.failures = 0;
        self.free_failures = 0;
    }

    /// Freezes a vector new to this state: `hold`, with an empty `keep_rate` window.
    fn hold_new(&mut self, vector: [f64; DMP_PARAMS]) {
        self.hold(vector);
        self.recent_outcomes.clear();
    }

    fn book_outcome(&mut self, success: bool) {
        if self.recent_outcomes.len() >= KEEP_WINDOW {
            self.recent_outcomes.remove(0);
        }
        self.recent_outcomes.push(success);
    }

    /// The share of the frozen vector's recent episodes that inserted (0 with none booked).
    fn recent_success_rate(&self) -> f64 {
        if self.recent_outcomes.is_empty() {
            return 0.0;
        }
        let successes = self.recent_outcomes.iter().filter(|&&ok| ok).count();
        successes as f64 / self.recent_outcomes.len() as f64
    }
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ModularLearning {
    kappa: u32,
    end_to_end: bool,
    /// Free failed episodes after a release before the best vector is frozen again (0: never).
    #[serde(default)]
    recall: u32,
    /// The state of the active bin (of the run with one bin). Flattened, so a snapshot written
    /// before pitch bins existed restores as bin 0.
    #[serde(flatten)]
    state: BinState,
    /// How often the parameters were released, for logging (all bins).
    releases: u32,
    /// How often the best vector was frozen again (all bins).
    #[serde(default)]
    recalls: u32,
    /// Start-pitch bins with a state of their own (1: Algorithm 1 as in the paper).
    #[serde(default = "one")]
    pitch_bins: u32,
    /// A vector a bin newly freezes is frozen in every bin that has none.
    #[serde(default)]
    share_vectors: bool,
    /// With `pitch_bins` > 1, every bin's state; the active bin's entry is stale while `state`
    /// holds it.
    #[serde(default)]
    bins: Vec<BinState>,
    /// The bin `state` belongs to.
    #[serde(default)]
    active_bin: usize,
    /// The chance that a free episode of a state that has released a vector takes the actor's
    /// deterministic DMP parameters.
    #[serde(default)]
    mean_proposals: f64,
    /// The chance that a free episode takes a perturbed elite vector (`elite_proposals`).
    #[serde(default)]
    elite_proposals: f64,
    /// Pre-squash std of that perturbation.
    #[serde(default)]
    elite_std: f64,
    /// A released vector leaves `elites`.
    #[serde(default)]
    elite_forget_released: bool,
    /// A frozen vector whose recent success rate is at least this is not released (0: off).
    #[serde(default)]
    keep_rate: f64,
    /// Releases `keep_rate` put off (all bins), for logging: each is an episode that ended a
    /// run of `kappa` or more failures with the vector kept.
    #[serde(default)]
    kept: u32,
    /// The run's remembered vectors (all bins), best mean approach first.
    #[serde(default)]
    elites: Vec<EliteVector>,
}

fn one() -> u32 {
    1
}

/// The bin of `pitch_deg` among `bins` equal parts of `[min_deg, max_deg]`; a pitch outside the
/// range goes to the nearest end bin.
pub fn pitch_bin(pitch_deg: f64, min_deg: f64, max_deg: f64, bins: u32) -> usize {
    let bins = bins.max(1) as usize;
    let width = (max_deg - min_deg) / bins as f64;
    if width.is_nan() || width <= 0.0 || !pitch_deg.is_finite() {
        return 0;
    }
    (((pitch_deg - min_deg) / width).floor().max(0.0) as usize).min(bins - 1)
}

impl ModularLearning {
    pub fn new(config: &ModularConfig) -> Self {
        let pitch_bins = config.pitch_bins.max(1);
        Self {
            kappa: config.kappa.max(1),
            end_to_end: config.end_to_end,
            recall: config.recall,
            state: BinState::default(),
            releases: 0,
            recalls: 0,
            pitch_bins,
            share_vectors: config.share_vectors,
            bins: vec![BinState::default(); pitch_bins as usize],
            active_bin: 0,
            mean_proposals: config.mean_proposals.clamp(0.0, 1.0),
            elite_proposals: config.elite_proposals.clamp(0.0, 1.0),
            elite_std: config.elite_std,
            elite_forget_released: config.elite_forget_released,
            keep_rate: config.keep_rate.clamp(0.0, 1.0),
            kept: 0,
            elites: Vec::new(),
        }
    }

    /// Start-pitch bins with a state of their own.
    pub fn pitch_bins(&self) -> u32 {
        self.pitch_bins
    }

    /// Makes bin `bin` (of a start in that part of the pitch range) the one the next episode
    /// uses and updates. With one bin it does nothing.
    pub fn select_bin(&mut self, bin: usize) {
        let n = self.pitch_bins.max(1) as usize;
        let bin = bin.min(n - 1);
        if n == 1 || bin == self.active_bin {
            return;
        }
        self.fit_bins();
        let active = self.active_bin.min(n - 1);
        self.bins[active] = std::mem::take(&mut self.state);
        self.state = std::mem::take(&mut self.bins[bin]);
        self.active_bin = bin;
    }

    /// One stored state per bin: a snapshot from a run with fewer bins (or none recorded) gets
    /// fresh ones.
    fn fit_bins(&mut self) {
        let n = self.pitch_bins.max(1) as usize;
        if self.bins.len() != n {
            self.bins.resize(n, BinState::default());
        }
    }

    /// The frozen vector of every bin (`None` where the bin's flag is not set).
    pub fn frozen_vectors(&self) -> Vec<Option<[f64; DMP_PARAMS]>> {
        let n = self.pitch_bins.max(1) as usize;
        (0..n)
            .map(|b| {
                if b == self.active_bin {
                    self.state.frozen
                } else {
                    self.bins.get(b).and_then(|s| s.frozen)
                }
            })
            .collect()
    }

    /// Algorithm 1's flag (of the active bin): true while the DMP parameters are fixed.
    pub fn is_frozen(&self) -> bool {
        self.state.frozen.is_some()
    }

    pub fn consecutive_failures(&self) -> u32 {
        self.state.failures
    }

    pub fn releases(&self) -> u32 {
        self.releases
    }

    pub fn recalls(&self) -> u32 {
        self.recalls
    }

    /// Episodes in which `keep_rate` kept a vector that Algorithm 1 alone would have released
    /// (counted on every failure from the `kappa`-th in a row on).
    pub fn kept(&self) -> u32 {
        self.kept
    }

    /// Sets the flag of every bin with `params` as the frozen parameters, as a success with them
    /// would (the failure counters restart). `learner eval --dmp` evaluates a given vector with
    /// it; in evaluation mode no episode releases it.
    pub fn freeze(&mut self, params: [f64; DMP_PARAMS]) {
        for s in std::iter::once(&mut self.state).chain(self.bins.iter_mut()) {
            s.hold_new(params);
        }
    }

    /// The chance that this episode's free DMP parameters should be the actor's deterministic
    /// ones rather than a sample: `mean_proposals` once the active state has released a vector
    /// and while it holds none, else 0. Before the first release the samples are the search
    /// for a first vector; after it, the actor's mean has been trained on the episodes that
    /// inserted (docs/learning.md, "Mean proposals").
    pub fn mean_proposal_chance(&self) -> f64 {
        if self.end_to_end || self.state.frozen.is_some() || self.state.bin_releases == 0 {
            0.0
        } else {
            self.mean_proposals
        }
    }

    /// The chance that this episode's free DMP parameters should be a perturbed elite vector:
    /// `elite_proposals` while the active state holds no vector and `ELITE_SIZE` vectors are
    /// known, else 0.
    pub fn elite_chance(&self) -> f64 {
        if self.end_to_end || self.state.frozen.is_some() || self.elites.len() < ELITE_SIZE {
            0.0
        } else {
            self.elite_proposals
        }
    }

    /// Pre-squash std of an elite proposal's perturbation.
    pub fn elite_std(&self) -> f64 {
        self.elite_std
    }

    /// The `ELITE_SIZE` (or fewer) vectors with the closest mean approach, best first.
    pub fn elites(&self) -> &[EliteVector] {
        &self.elites[..self.elites.len().min(ELITE_SIZE)]
    }

    /// Books an episode's closest approach to the goal against the vector it ran with (frozen
    /// or free; the end-to-end variant keeps none). Only a run with `elite_proposals` keeps the
    /// archive, so a snapshot without it stays as it was.
    pub fn record_approach(&mut self, params: &[f64; DMP_PARAMS], closest_m: f64) {
        if self.end_to_end || self.elite_proposals <= 0.0 || !closest_m.is_finite() {
            return;
        }
        match self.elites.iter_mut().find(|e| e.params == *params) {
            Some(e) => {
                e.mean_closest_m += (closest_m - e.mean_closest_m) / f64::from(e.episodes + 1);
                e.episodes += 1;
            }
            None => self.elites.push(EliteVector {
                params: *params,
                mean_closest_m: closest_m,
                episodes: 1,
            }),
        }
        // A stable sort: among equal means the vector seen first stays ahead.
        self.elites
            .sort_by(|a, b| a.mean_closest_m.total_cmp(&b.mean_closest_m));
        self.elites.truncate(ELITE_ARCHIVE);
    }

    /// The DMP parameters an episode uses: the frozen ones if the flag is set, else the agent's.
    pub fn episode_params(&self, proposed: &[f64; DMP_PARAMS]) -> [f64; DMP_PARAMS] {
        self.state.frozen.unwrap_or(*proposed)
    }

    /// Algorithm 1, lines 14-23, at the end of an episode that used `params`; with `recall`
    /// set, a run whose free proposals keep failing after a release gets its best vector back.
    pub fn end_episode(&mut self, success: bool, params: &[f64; DMP_PARAMS]) {
        if self.end_to_end {
            return;
        }
        self.fit_bins();
        let s = &mut self.state;
        if success {
            if s.frozen.is_none() && self.share_vectors {
                for (b, other) in self.bins.iter_mut().enumerate() {
                    if b != self.active_bin && other.frozen.is_none() {
                        other.hold_new(*params);
                        other.frozen_successes = 0;
                    }
                }
            }
            if s.frozen.is_some() {
                s.frozen_successes += 1;
                s.hold(*params);
            } else {
                s.frozen_successes = 1;
                s.hold_new(*params);
            }
            s.book_outcome(true);
        } else if let Some(vector) = s.frozen {
            s.failures += 1;
            s.book_outcome(false);
            // The counter keeps counting while the vector is kept, so the release comes with the
            // first failure that leaves its recent rate below `keep_rate`.
            let proven = self.keep_rate > 0.0 && s.recent_success_rate() >= self.keep_rate;
            if s.failures >= self.kappa && proven {
                self.kept += 1;
            } else if s.failures >= self.kappa {
                if s.frozen_successes >= RECALL_MIN_SUCCESSES
                    && s.best.is_none_or(|(_, n)| s.frozen_successes >= n)
                {
                    s.best = Some((vector, s.frozen_successes));
                }
                s.frozen = None;
                s.failures = 0;
                s.free_failures = 0;
                s.bin_releases += 1;
                self.releases += 1;
                if self.elite_forget_released {
                    self.elites.retain(|e| e.params != vector);
                }
            }
        } else if self.recall > 0 {
            s.free_failures += 1;
            if let Some((vector, successes)) = s.best
                && s.free_failures >= self.recall
            {
                s.hold_new(vector);
                s.frozen_successes = successes;
                self.recalls += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(kappa: u32, end_to_end: bool) -> ModularConfig {
        ModularConfig {
            end_to_end,
            kappa,
            recall: 0,
            pitch_bins: 1,
            share_vectors: true,
            mean_proposals: 0.0,
            ..ModularConfig::default()
        }
    }

    #[test]
    fn success_freezes_and_kappa_failures_release() {
        let mut m = ModularLearning::new(&config(3, false));
        let a = [0.1; DMP_PARAMS];
        let b = [0.7; DMP_PARAMS];
        assert_eq!(m.episode_params(&b), b);
        m.end_episode(false, &b);
        assert!(!m.is_frozen(), "failures before any success do not freeze");
        m.end_episode(true, &a);
        assert!(m.is_frozen());
        assert_eq!(
            m.episode_params(&b),
            a,
            "frozen parameters override the agent's"
        );
        m.end_episode(false, &a);
        m.end_episode(false, &a);
        assert!(m.is_frozen());
        assert_eq!(m.consecutive_failures(), 2);
        m.end_episode(true, &a);
        assert_eq!(m.consecutive_failures(), 0, "a success resets the counter");
        for _ in 0..3 {
            m.end_episode(false, &a);
        }
        assert!(!m.is_frozen());
        assert_eq!(m.releases(), 1);
        assert_eq!(m.episode_params(&b), b);
    }

    #[test]
    fn recall_refreezes_the_vector_with_the_most_successes() {
        let mut m = ModularLearning::new(&ModularConfig {
            end_to_end: false,
            kappa: 2,
            recall: 3,
            pitch_bins: 1,
            share_vectors: true,
            mean_proposals: 0.0,
            ..ModularConfig::default()
        });
        let good = [0.4; DMP_PARAMS];
        let lucky = [-0.6; DMP_PARAMS];
        let proposal = [0.9; DMP_PARAMS];
        // `good` inserts five times, then fails twice and is released.
        for _ in 0..RECALL_MIN_SUCCESSES {
            m.end_episode(true, &good);
        }
        m.end_episode(false, &good);
        m.end_episode(false, &good);
        assert!(!m.is_frozen());
        // `lucky` inserts once and is released: too few successes to replace `good`.
        m.end_episode(true, &lucky);
        m.end_episode(false, &lucky);
        m.end_episode(false, &lucky);
        assert_eq!(m.releases(), 2);
        // Two free failures are not yet `recall` of them.
        m.end_episode(false, &proposal);
        m.end_episode(false, &proposal);
        assert!(!m.is_frozen());
        m.end_episode(false, &proposal);
        assert!(m.is_frozen());
        assert_eq!(m.recalls(), 1);
        assert_eq!(m.episode_params(&proposal), good);
        // The recalled vector keeps its count: one more success makes six, so a vector with
        // five successes found later does not replace it.
        m.end_episode(true, &good);
        m.end_episode(false, &good);
        m.end_episode(false, &good);
        for _ in 0..RECALL_MIN_SUCCESSES {
            m.end_episode(true, &lucky);
        }
        m.end_episode(false, &lucky);
        m.end_episode(false, &lucky);
        for _ in 0..3 {
            m.end_episode(false, &proposal);
        }
        assert_eq!(m.episode_params(&proposal), good);
    }

    /// A run with `recall` (kappa 1) whose vector inserted `successes` times, was released by
    /// one failure, and then failed `free_failures` free episodes.
    fn released_then_failing(recall: u32, successes: u32, free_failures: u32) -> ModularLearning {
        let mut m = ModularLearning::new(&ModularConfig {
            end_to_end: false,
            kappa: 1,
            recall,
            pitch_bins: 1,
            share_vectors: true,
            mean_proposals: 0.0,
            ..ModularConfig::default()
        });
        for _ in 0..successes {
            m.end_episode(true, &[0.4; DMP_PARAMS]);
        }
        m.end_episode(false, &[0.4; DMP_PARAMS]);
        for _ in 0..free_failures {
            m.end_episode(false, &[0.9; DMP_PARAMS]);
        }
        m
    }

    #[test]
    fn a_vector_with_few_successes_is_not_recalled() {
        let m = released_then_failing(2, RECALL_MIN_SUCCESSES - 1, 10);
        assert!(!m.is_frozen());
        assert_eq!(m.recalls(), 0);
    }

    #[test]
    fn without_recall_a_released_run_stays_free() {
        let m = released_then_failing(0, 2 * RECALL_MIN_SUCCESSES, 100);
        assert!(!m.is_frozen());
        assert_eq!(m.recalls(), 0);
    }

    /// Kappa 3 and `keep_rate`; `PROVEN` frozen by its first success and inserting `successes`
    /// times in all.
    fn keeping(keep_rate: f64, successes: u32) -> ModularLearning {
        let mut m = ModularLearning::new(&ModularConfig {
            kappa: 3,
            keep_rate,
            ..ModularConfig::default()
        });
        run_outcomes(&mut m, &PROVEN, true, successes);
        m
    }

    const PROVEN: [f64; DMP_PARAMS] = [0.3; DMP_PARAMS];

    fn run_outcomes(m: &mut ModularLearning, params: &[f64; DMP_PARAMS], success: bool, n: u32) {
        for _ in 0..n {
            m.end_episode(success, params);
        }
    }

    #[test]
    fn a_proven_vector_is_kept_through_kappa_failures() {
        // 17 insertions in a row, then three failures: 17 of the last 20.
        let mut m = keeping(0.6, 17);
        run_outcomes(&mut m, &PROVEN, false, 3);
        assert!(m.is_frozen(), "17 of its last 20 is above 0.6");
        assert_eq!(m.releases(), 0);
        assert_eq!(m.kept(), 1);
        // Without keep_rate the same episodes release it, as Algorithm 1 does.
        let mut paper = keeping(0.0, 17);
        run_outcomes(&mut paper, &PROVEN, false, 3);
        assert!(!paper.is_frozen());
        assert_eq!(paper.releases(), 1);
        assert_eq!(paper.kept(), 0);
    }

    #[test]
    fn a_kept_vector_is_released_once_its_recent_rate_falls() {
        let mut m = keeping(0.6, 17);
        // The window holds the last 20: after f failures in a row it holds 20 - f successes,
        // and 12 of 20 is still 0.6; the ninth failure leaves 11 of 20 and releases it.
        for f in 1..=8 {
            m.end_episode(false, &PROVEN);
            assert!(m.is_frozen(), "released after {f} failures");
        }
        m.end_episode(false, &PROVEN);
        assert!(!m.is_frozen());
        assert_eq!(m.releases(), 1);
        assert_eq!(m.kept(), 6, "failures 3 to 8 each put the release off");
    }

    #[test]
    fn a_lucky_vector_is_released_at_kappa() {
        // Frozen by one success, then S F F F: 2 of 5 is below the rate.
        let mut m = keeping(0.6, 2);
        run_outcomes(&mut m, &PROVEN, false, 3);
        assert!(!m.is_frozen());
        assert_eq!(m.kept(), 0);
        // A new vector starts with a window of its own: one success, no history of `PROVEN`.
        let next = [0.8; DMP_PARAMS];
        run_outcomes(&mut m, &next, true, 1);
        run_outcomes(&mut m, &next, false, 3);
        assert!(!m.is_frozen(), "1 of 4 is below the rate");
        assert_eq!(m.releases(), 2);
    }

    #[test]
    fn the_keep_window_survives_a_snapshot() {
        let mut m = keeping(0.6, 17);
        let mut restored: ModularLearning =
            serde_json::from_value(serde_json::to_value(&m).unwrap()).unwrap();
        run_outcomes(&mut m, &PROVEN, false, 3);
        run_outcomes(&mut restored, &PROVEN, false, 3);
        assert_eq!(restored, m);
        assert!(restored.is_frozen());
    }

    #[test]
    fn end_to_end_never_freezes() {
        let mut m = ModularLearning::new(&config(3, true));
        m.end_episode(true, &[0.1; DMP_PARAMS]);
        assert!(!m.is_frozen());
        assert_eq!(m.episode_params(&[0.5; DMP_PARAMS]), [0.5; DMP_PARAMS]);
    }

    /// Kappa 2, no recall, `pitch_bins` bins.
    fn binned(pitch_bins: u32, share_vectors: bool) -> ModularLearning {
        ModularLearning::new(&ModularConfig {
            end_to_end: false,
            kappa: 2,
            recall: 0,
            pitch_bins,
            share_vectors,
            mean_proposals: 0.0,
            ..ModularConfig::default()
        })
    }

    #[test]
    fn mean_proposals_only_after_a_release_of_the_episodes_own_state() {
        let mut m = ModularLearning::new(&ModularConfig {
            kappa: 2,
            pitch_bins: 2,
            share_vectors: false,
            mean_proposals: 0.5,
            ..ModularConfig::default()
        });
        let v = [0.3; DMP_PARAMS];
        m.select_bin(0);
        assert_eq!(m.mean_proposal_chance(), 0.0, "no release yet: samples");
        m.end_episode(false, &v);
        assert_eq!(
            m.mean_proposal_chance(),
            0.0,
            "free failures are not releases"
        );
        m.end_episode(true, &v);
        assert_eq!(
            m.mean_proposal_chance(),
            0.0,
            "a frozen vector reads no proposal"
        );
        m.end_episode(false, &v);
        m.end_episode(false, &v);
        assert!(!m.is_frozen());
        assert_eq!(
            m.mean_proposal_chance(),
            0.5,
            "released: the mean half of the time"
        );
        m.select_bin(1);
        assert_eq!(
            m.mean_proposal_chance(),
            0.0,
            "the other bin has released nothing"
        );
        m.select_bin(0);
        assert_eq!(m.mean_proposal_chance(), 0.5, "the bin keeps its count");
        let restored: ModularLearning =
            serde_json::from_value(serde_json::to_value(&m).unwrap()).unwrap();
        assert_eq!(
            restored.mean_proposal_chance(),
            0.5,
            "and so does a snapshot"
        );
        let mut e2e = ModularLearning::new(&ModularConfig {
            end_to_end: true,
            mean_proposals: 1.0,
            ..ModularConfig::default()
        });
        e2e.end_episode(true, &v);
        assert_eq!(e2e.mean_proposal_chance(), 0.0);
    }

    #[test]
    fn pitch_bins_split_the_range_evenly() {
        assert_eq!(pitch_bin(10.0, 10.0, 30.0, 2), 0);
        assert_eq!(pitch_bin(19.9, 10.0, 30.0, 2), 0);
        assert_eq!(pitch_bin(20.0, 10.0, 30.0, 2), 1);
        assert_eq!(
            pitch_bin(30.0, 10.0, 30.0, 2),
            1,
            "the top end is in the last bin"
        );
        assert_eq!(pitch_bin(35.0, 10.0, 30.0, 2), 1);
        assert_eq!(pitch_bin(5.0, 10.0, 30.0, 2), 0);
        assert_eq!(pitch_bin(25.0, 10.0, 30.0, 4), 3);
        assert_eq!(pitch_bin(25.0, 10.0, 30.0, 1), 0);
        assert_eq!(pitch_bin(f64::NAN, 10.0, 30.0, 2), 0);
        assert_eq!(
            pitch_bin(20.0, 20.0, 20.0, 2),
            0,
            "an empty range has one bin"
        );
    }

    #[test]
    fn each_pitch_bin_freezes_and_releases_on_its_own() {
        let mut m = binned(2, false);
        let low = [0.2; DMP_PARAMS];
        let high = [-0.3; DMP_PARAMS];
        let proposal = [0.9; DMP_PARAMS];
        m.select_bin(0);
        m.end_episode(true, &low);
        assert!(m.is_frozen());
        m.select_bin(1);
        assert!(!m.is_frozen(), "bin 1 has seen no success");
        assert_eq!(m.episode_params(&proposal), proposal);
        // Two failures in bin 1 while free neither freeze it nor count against bin 0.
        m.end_episode(false, &proposal);
        m.end_episode(false, &proposal);
        m.end_episode(true, &high);
        assert_eq!(m.frozen_vectors(), vec![Some(low), Some(high)]);
        // One failure in each bin: below kappa in both, so both stay frozen.
        m.end_episode(false, &high);
        m.select_bin(0);
        assert_eq!(m.episode_params(&proposal), low);
        m.end_episode(false, &low);
        assert_eq!(m.consecutive_failures(), 1);
        m.select_bin(1);
        assert_eq!(m.consecutive_failures(), 1);
        m.end_episode(false, &high);
        assert_eq!(m.frozen_vectors(), vec![Some(low), None]);
        assert_eq!(m.releases(), 1);
        m.select_bin(0);
        assert_eq!(m.episode_params(&proposal), low);
    }

    #[test]
    fn one_bin_ignores_bin_selection() {
        let mut one = ModularLearning::new(&config(2, false));
        let reference = one.clone();
        one.select_bin(1);
        assert_eq!(one, reference);
        one.end_episode(true, &[0.1; DMP_PARAMS]);
        one.select_bin(3);
        assert!(one.is_frozen());
    }

    #[test]
    fn freeze_sets_every_bin() {
        let mut m = binned(3, false);
        let given = [0.5; DMP_PARAMS];
        m.freeze(given);
        assert_eq!(m.frozen_vectors(), vec![Some(given); 3]);
        m.select_bin(2);
        assert_eq!(m.episode_params(&[0.0; DMP_PARAMS]), given);
    }

    #[test]
    fn a_snapshot_without_bins_restores_as_bin_zero() {
        let mut old = ModularLearning::new(&config(3, false));
        old.end_episode(true, &[0.25; DMP_PARAMS]);
        let mut json = serde_json::to_value(&old).unwrap();
        let map = json.as_object_mut().unwrap();
        for key in ["pitch_bins", "bins", "active_bin"] {
            map.remove(key);
        }
        map.insert("pitch_bins".into(), serde_json::json!(2));
        let mut m: ModularLearning = serde_json::from_value(json).unwrap();
        assert!(m.is_frozen());
        m.select_bin(1);
        assert!(!m.is_frozen());
        m.select_bin(0);
        assert_eq!(m.episode_params(&[0.0; DMP_PARAMS]), [0.25; DMP_PARAMS]);
    }

    #[test]
    fn a_shared_vector_is_tried_and_released_per_bin() {
        let mut m = binned(3, true);
        let found = [0.3; DMP_PARAMS];
        let other = [-0.8; DMP_PARAMS];
        let proposal = [0.9; DMP_PARAMS];
        m.select_bin(1);
        m.end_episode(true, &found);
        assert_eq!(
            m.frozen_vectors(),
            vec![Some(found); 3],
            "shared with the empty bins"
        );
        // Bin 0 releases it after kappa failures; bin 2 keeps it.
        m.select_bin(0);
        m.end_episode(false, &found);
        m.end_episode(false, &found);
        assert_eq!(m.frozen_vectors(), vec![None, Some(found), Some(found)]);
        // Successes with a frozen vector share nothing: bin 0 keeps searching.
        m.select_bin(1);
        m.end_episode(true, &found);
        assert_eq!(m.frozen_vectors()[0], None);
        // A new vector found in bin 0 goes to no bin that has one.
        m.select_bin(0);
        assert_eq!(m.episode_params(&proposal), proposal);
        m.end_episode(true, &other);
        assert_eq!(
            m.frozen_vectors(),
            vec![Some(other), Some(found), Some(found)]
        );
    }

    fn elite_search(kappa: u32) -> ModularLearning {
        ModularLearning::new(&ModularConfig {
            kappa,
            elite_proposals: 0.5,
            elite_std: 0.2,
            ..ModularConfig::default()
        })
    }

    #[test]
    fn elites_are_the_vectors_with_the_closest_mean_approach() {
        let mut m = elite_search(3);
        assert_eq!(m.elite_chance(), 0.0, "no vectors known yet");
        for i in 0..ELITE_SIZE - 1 {
            let v = [i as f64 / 10.0; DMP_PARAMS];
            m.record_approach(&v, 0.02 + i as f64 / 1000.0);
            m.end_episode(false, &v);
        }
        assert_eq!(m.elite_chance(), 0.0, "fewer than ELITE_SIZE vectors");
        let lucky = [0.9; DMP_PARAMS];
        m.record_approach(&lucky, 0.001);
        assert_eq!(m.elites()[0].params, lucky, "the closest approach leads");
        m.end_episode(true, &lucky);
        assert_eq!(m.elite_chance(), 0.0, "frozen: no free proposal");
        // Its frozen failures stop short: its mean approach grows past the others'.
        for _ in 0..3 {
            m.record_approach(&lucky, 0.05);
            m.end_episode(false, &lucky);
        }
        assert!(!m.is_frozen());
        assert_eq!(m.elite_chance(), 0.5, "released, ELITE_SIZE known");
        let last = m.elites().last().unwrap();
        assert_eq!(last.params, lucky, "now the farthest of the five");
        assert_eq!(last.episodes, 4);
        assert!((last.mean_closest_m - (0.001 + 3.0 * 0.05) / 4.0).abs() < 1e-12);
        assert_eq!(m.elites()[0].params, [0.0; DMP_PARAMS]);
        // The archive is bounded; the elites stay the best ELITE_SIZE.
        for i in 0..100 {
            m.record_approach(&[-0.5 + i as f64 / 1000.0; DMP_PARAMS], 0.05);
        }
        assert_eq!(m.elites.len(), ELITE_ARCHIVE);
        assert_eq!(m.elites().len(), ELITE_SIZE);
        assert_eq!(m.elites()[0].params, [0.0; DMP_PARAMS]);
    }

    /// A vector that inserted five times and then failed kappa = 3 times in a row, among four
    /// free vectors that came no closer than 20 mm.
    fn released_after_successes(forget: bool) -> (ModularLearning, [f64; DMP_PARAMS]) {
        let mut m = ModularLearning::new(&ModularConfig {
            elite_proposals: 0.5,
            elite_forget_released: forget,
            ..ModularConfig::default()
        });
        for i in 0..ELITE_SIZE {
            let v = [i as f64 / 10.0; DMP_PARAMS];
            m.record_approach(&v, 0.02 + i as f64 / 1000.0);
            m.end_episode(false, &v);
        }
        let good = [0.9; DMP_PARAMS];
        for _ in 0..5 {
            m.record_approach(&good, 0.001);
            m.end_episode(true, &good);
        }
        for _ in 0..3 {
            m.record_approach(&good, 0.03);
            m.end_episode(false, &good);
        }
        assert!(!m.is_frozen(), "released after kappa failures");
        (m, good)
    }

    #[test]
    fn a_released_vector_stays_an_elite_unless_forgotten() {
        let (kept, good) = released_after_successes(false);
        assert_eq!(kept.elites()[0].params, good, "its successes keep it first");
        let (forgot, good) = released_after_successes(true);
        assert!(forgot.elites.iter().all(|e| e.params != good));
        assert_eq!(forgot.elites()[0].params, [0.0; DMP_PARAMS]);
        assert_eq!(forgot.elites().len(), ELITE_SIZE);
        assert_eq!(forgot.elite_chance(), 0.5);
    }

    #[test]
    fn without_elite_proposals_no_archive_is_kept() {
        let mut m = ModularLearning::new(&config(3, false));
        for i in 0..10 {
            m.record_approach(&[i as f64 / 10.0; DMP_PARAMS], 0.01);
        }
        assert!(m.elites().is_empty());
        assert_eq!(m.elite_chance(), 0.0);
        let mut e2e = ModularLearning::new(&ModularConfig {
            elite_proposals: 1.0,
            ..config(3, true)
        });
        for i in 0..10 {
            e2e.record_approach(&[i as f64 / 10.0; DMP_PARAMS], 0.01);
        }
        assert!(e2e.elites().is_empty(), "end-to-end keeps none");
        assert_eq!(e2e.elite_chance(), 0.0);
    }

    #[test]
    fn the_elite_archive_survives_a_snapshot() {
        let mut m = elite_search(3);
        for i in 0..ELITE_SIZE {
            m.record_approach(&[i as f64 / 10.0; DMP_PARAMS], 0.01 * i as f64);
        }
        let restored: ModularLearning =
            serde_json::from_value(serde_json::to_value(&m).unwrap()).unwrap();
        assert_eq!(restored, m);
        assert_eq!(restored.elite_chance(), 0.5);
    }
}
