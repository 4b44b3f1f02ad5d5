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

use shared::config::ModularConfig;

/// Number of DMP dimensions of the action.
pub const DMP_PARAMS: usize = 12;

/// Successes while frozen that make a released vector one `recall` may bring back. A vector
/// that inserted once and was released at once (the lucky draws before SAC has learned
/// anything) is not worth returning to: recalled, it cut the actor's search after every release
/// to `recall` episodes. Five successes before kappa = 3 failures in a row means the vector
/// inserted about half of the starts or more.
pub const RECALL_MIN_SUCCESSES: u32 = 5;

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ModularLearning {
    kappa: u32,
    end_to_end: bool,
    /// Free failed episodes after a release before the best vector is frozen again (0: never).
    #[serde(default)]
    recall: u32,
    /// Algorithm 1's flag: `Some(params)` while the DMP parameters are frozen.
    frozen: Option<[f64; DMP_PARAMS]>,
    /// Algorithm 1's counter of consecutive failures while frozen.
    failures: u32,
    /// How often the parameters were released, for logging.
    releases: u32,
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
    /// How often the best vector was frozen again.
    #[serde(default)]
    recalls: u32,
}

impl ModularLearning {
    pub fn new(config: &ModularConfig) -> Self {
        Self {
            kappa: config.kappa.max(1),
            end_to_end: config.end_to_end,
            recall: config.recall,
            frozen: None,
            failures: 0,
            releases: 0,
            frozen_successes: 0,
            best: None,
            free_failures: 0,
            recalls: 0,
        }
    }

    /// Algorithm 1's flag: true while the DMP parameters are fixed.
    pub fn is_frozen(&self) -> bool {
        self.frozen.is_some()
    }

    pub fn consecutive_failures(&self) -> u32 {
        self.failures
    }

    pub fn releases(&self) -> u32 {
        self.releases
    }

    pub fn recalls(&self) -> u32 {
        self.recalls
    }

    /// Sets the flag with `params` as the frozen parameters, as a success with them would (the
    /// failure counter restarts). `learner eval --dmp` evaluates a given vector with it; in
    /// evaluation mode no episode releases it.
    pub fn freeze(&mut self, params: [f64; DMP_PARAMS]) {
        self.frozen = Some(params);
        self.failures = 0;
        self.free_failures = 0;
    }

    /// The DMP parameters an episode uses: the frozen ones if the flag is set, else the agent's.
    pub fn episode_params(&self, proposed: &[f64; DMP_PARAMS]) -> [f64; DMP_PARAMS] {
        self.frozen.unwrap_or(*proposed)
    }

    /// Algorithm 1, lines 14-23, at the end of an episode that used `params`; with `recall`
    /// set, a run whose free proposals keep failing after a release gets its best vector back.
    pub fn end_episode(&mut self, success: bool, params: &[f64; DMP_PARAMS]) {
        if self.end_to_end {
            return;
        }
        if success {
            if self.frozen.is_some() {
                self.frozen_successes += 1;
            } else {
                self.frozen_successes = 1;
            }
            self.frozen = Some(*params);
            self.failures = 0;
            self.free_failures = 0;
        } else if let Some(vector) = self.frozen {
            self.failures += 1;
            if self.failures >= self.kappa {
                if self.frozen_successes >= RECALL_MIN_SUCCESSES
                    && self.best.is_none_or(|(_, n)| self.frozen_successes >= n)
                {
                    self.best = Some((vector, self.frozen_successes));
                }
                self.frozen = None;
                self.failures = 0;
                self.free_failures = 0;
                self.releases += 1;
            }
        } else if self.recall > 0 {
            self.free_failures += 1;
            if let Some((vector, successes)) = self.best
                && self.free_failures >= self.recall
            {
                self.frozen = Some(vector);
                self.frozen_successes = successes;
                self.failures = 0;
                self.free_failures = 0;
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

    #[test]
    fn end_to_end_never_freezes() {
        let mut m = ModularLearning::new(&config(3, true));
        m.end_episode(true, &[0.1; DMP_PARAMS]);
        assert!(!m.is_frozen());
        assert_eq!(m.episode_params(&[0.5; DMP_PARAMS]), [0.5; DMP_PARAMS]);
    }
}
