//! The modular learning strategy of Algorithm 1 (paper section 4.2).
//!
//! While no success has been seen, the 12 DMP dimensions of the SAC action (C_t 6, delta-omega 6)
//! are free: they are taken from the agent at the first step of each episode. On a success they
//! are frozen (flag = 1) at the values that succeeded and only the 14 controller dimensions keep
//! learning; after `kappa` consecutive failures with frozen values they are released again
//! (flag = 0). The end-to-end variant of the ablation (section 5.4.3) never freezes them.

use shared::config::ModularConfig;

/// Number of DMP dimensions of the action.
pub const DMP_PARAMS: usize = 12;

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ModularLearning {
    kappa: u32,
    end_to_end: bool,
    /// Algorithm 1's flag: `Some(params)` while the DMP parameters are frozen.
    frozen: Option<[f64; DMP_PARAMS]>,
    /// Algorithm 1's counter of consecutive failures while frozen.
    failures: u32,
    /// How often the parameters were released, for logging.
    releases: u32,
}

impl ModularLearning {
    pub fn new(config: &ModularConfig) -> Self {
        Self {
            kappa: config.kappa.max(1),
            end_to_end: config.end_to_end,
            frozen: None,
            failures: 0,
            releases: 0,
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

    /// The DMP parameters an episode uses: the frozen ones if the flag is set, else the agent's.
    pub fn episode_params(&self, proposed: &[f64; DMP_PARAMS]) -> [f64; DMP_PARAMS] {
        self.frozen.unwrap_or(*proposed)
    }

    /// Algorithm 1, lines 14-23, at the end of an episode that used `params`.
    pub fn end_episode(&mut self, success: bool, params: &[f64; DMP_PARAMS]) {
        if self.end_to_end {
            return;
        }
        if success {
            self.frozen = Some(*params);
            self.failures = 0;
        } else if self.frozen.is_some() {
            self.failures += 1;
            if self.failures >= self.kappa {
                self.frozen = None;
                self.failures = 0;
                self.releases += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(kappa: u32, end_to_end: bool) -> ModularConfig {
        ModularConfig { end_to_end, kappa }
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
    fn end_to_end_never_freezes() {
        let mut m = ModularLearning::new(&config(3, true));
        m.end_episode(true, &[0.1; DMP_PARAMS]);
        assert!(!m.is_frozen());
        assert_eq!(m.episode_params(&[0.5; DMP_PARAMS]), [0.5; DMP_PARAMS]);
    }
}
