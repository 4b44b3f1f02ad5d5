//! Training start poses weighted toward the start-pose groups the policy fails (`[starts]
//! focus`, docs/learning.md "Start focus").
//!
//! The paper draws every training start uniformly from the task's start distribution. On USB and
//! plug the policies SAC learns that way insert from most starts and keep failing one group (the
//! steep starts, 20-30 deg: docs/RESULTS.md), a group that gets a quarter of the episodes however
//! often it fails. With a focus, an episode first picks one of `learner eval`'s four groups
//! ([`super::eval::start_groups`]) with a probability that grows with the group's recent failure
//! rate, then draws its pose uniformly inside that group with the simulator's own sampler, so a
//! group's poses are the ones uniform starts would have drawn there.
//!
//! The group an episode uses is a pure function of the run's seed and the episode number (a
//! hash, not a random stream), so a run is reproducible and choosing a group draws nothing from
//! the simulator's stream but the pose itself.

use super::eval::{StartGroup, start_groups};
use serde::{Deserialize, Serialize};
use shared::Pose;
use shared::config::{StartDistribution, StartsConfig};
use std::collections::VecDeque;

/// The groups of `start` an episode can be told apart by, and the group index of a start pose.
#[derive(Debug, Clone)]
pub struct GroupClassifier {
    groups: Vec<StartGroup>,
}

impl GroupClassifier {
    pub fn new(start: &StartDistribution) -> Self {
        Self {
            groups: start_groups(start),
        }
    }

    pub fn groups(&self) -> &[StartGroup] {
        &self.groups
    }

    /// The index (from 0) of the group `start` lies in, judged by its distance from `goal` and
    /// its rotation angle to it; a pose outside every group (a start the sampler had to raise
    /// clear of the fixture) goes to the group of its nearest boundaries.
    pub fn group_of(&self, start: &Pose, goal: &Pose) -> usize {
        let distance = start.distance(goal);
        let pitch_deg = start.angle_to(goal).to_degrees();
        // Groups are (near, small), (near, large), (far, small), (far, large): a 2 x 2 grid.
        let far = distance >= self.groups[2].distance_m[0];
        let steep = pitch_deg >= self.groups[1].pitch_deg[0];
        2 * usize::from(far) + usize::from(steep)
    }
}

/// The failure-weighted choice of each training episode's start-pose group, and the outcomes it
/// is weighted by.
#[derive(Debug, Clone)]
pub struct StartFocus {
    focus: f64,
    stratified: bool,
    window: usize,
    seed: u64,
    classifier: GroupClassifier,
    task_start: StartDistribution,
    /// Per group, the newest `window` training outcomes (true: success).
    outcomes: Vec<VecDeque<bool>>,
}

/// The part of [`StartFocus`] a checkpoint keeps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StartFocusState {
    pub outcomes: Vec<Vec<bool>>,
}

impl StartFocus {
    /// The focus of `cfg` over the groups of `start` (the task's training distribution), for the
    /// run of `seed`.
    pub fn new(cfg: &StartsConfig, start: &StartDistribution, seed: u64) -> Self {
        let classifier = GroupClassifier::new(start);
        let groups = classifier.groups().len();
        Self {
            focus: cfg.focus,
            stratified: cfg.stratified,
            window: cfg.window.max(1) as usize,
            seed,
            classifier,
            task_start: start.clone(),
            outcomes: vec![VecDeque::new(); groups],
        }
    }

    /// True if it changes the starts at all (`focus > 0`, or `stratified`).
    pub fn is_on(&self) -> bool {
        self.focus > 0.0 || self.stratified
    }

    /// The probability of each group for the next episode.
    pub fn weights(&self) -> Vec<f64> {
        let n = self.outcomes.len() as f64;
        let failure: Vec<f64> = self
            .outcomes
            .iter()
            .map(|o| {
                let failures = o.iter().filter(|s| !**s).count() as f64;
                (failures + 1.0) / (o.len() as f64 + 2.0)
            })
            .collect();
        let total: f64 = failure.iter().sum();
        failure
            .iter()
            .map(|w| (1.0 - self.focus) / n + self.focus * w / total)
            .collect()
    }

    /// The group episode `episode` starts in: the one whose cumulative weight first exceeds a
    /// uniform number derived from the seed and the episode.
    pub fn choose(&self, episode: u64) -> usize {
        let u = unit_hash(self.seed, episode);
        let weights = self.weights();
        let mut cumulative = 0.0;
        for (g, w) in weights.iter().enumerate() {
            cumulative += w;
            if u < cumulative {
                return g;
            }
        }
        weights.len() - 1
    }

    /// The start distribution of group `g`: the task's, narrowed to it.
    pub fn distribution(&self, g: usize) -> StartDistribution {
        self.classifier.groups()[g].restrict(&self.task_start)
    }

    /// Books a finished training episode that started in group `g`.
    pub fn record(&mut self, g: usize, success: bool) {
        if let Some(o) = self.outcomes.get_mut(g) {
            o.push_back(success);
            while o.len() > self.window {
                o.pop_front();
            }
        }
    }

    pub fn state(&self) -> StartFocusState {
        StartFocusState {
            outcomes: self
                .outcomes
                .iter()
                .map(|o| o.iter().copied().collect())
                .collect(),
        }
    }

    /// Restores [`StartFocus::state`]; a state of another number of groups is an error. A
    /// window shorter than the state's keeps the newest outcomes.
    pub fn restore(&mut self, state: &StartFocusState) -> Result<(), String> {
        if state.outcomes.len() != self.outcomes.len() {
            return Err(format!(
                "{} start-pose groups, this run has {}",
                state.outcomes.len(),
                self.outcomes.len()
            ));
        }
        for (g, o) in state.outcomes.iter().enumerate() {
            self.outcomes[g].clear();
            for &s in o {
                self.record(g, s);
            }
        }
        Ok(())
    }
}

/// A number in [0, 1) from `seed` and `episode` (SplitMix64's finaliser over both).
fn unit_hash(seed: u64, episode: u64) -> f64 {
    let mut z = seed
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(episode)
        .wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn focus(f: f64) -> StartFocus {
        StartFocus::new(
            &StartsConfig {
                focus: f,
                window: 10,
                stratified: false,
            },
            &StartDistribution::default(),
            7,
        )
    }

    #[test]
    fn weights_favour_the_failing_group_and_keep_a_floor() {
        let mut sf = focus(0.5);
        let w = sf.weights();
        assert!(w.iter().all(|w| (w - 0.25).abs() < 1e-12), "{w:?}");
        for _ in 0..10 {
            sf.record(0, true);
            sf.record(1, false);
            sf.record(2, true);
            sf.record(3, true);
        }
        let w = sf.weights();
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        // failure weights 1/12, 11/12, 1/12, 1/12: group 1 gets 0.125 + 0.5 * 11/14.
        assert!((w[1] - (0.125 + 0.5 * 11.0 / 14.0)).abs() < 1e-12, "{w:?}");
        assert!(w[0] > 0.125 && w[0] < 0.2, "{w:?}");
        // The choice follows the weights.
        let hits = (0..4000).filter(|&e| sf.choose(e) == 1).count() as f64 / 4000.0;
        assert!(
            (hits - w[1]).abs() < 0.03,
            "group 1 chosen {hits}, weight {}",
            w[1]
        );
    }

    #[test]
    fn without_focus_the_groups_are_chosen_alike() {
        let mut sf = focus(0.0);
        for _ in 0..10 {
            sf.record(3, false);
        }
        assert!(!sf.is_on());
        let mut counts = [0usize; 4];
        for e in 0..8000 {
            counts[sf.choose(e)] += 1;
        }
        for c in counts {
            assert!((c as f64 / 8000.0 - 0.25).abs() < 0.02, "{counts:?}");
        }
    }

    #[test]
    fn stratified_without_focus_picks_the_groups_alike_whatever_fails() {
        let mut sf = StartFocus::new(
            &StartsConfig {
                focus: 0.0,
                window: 10,
                stratified: true,
            },
            &StartDistribution::default(),
            7,
        );
        assert!(sf.is_on(), "stratified changes the starts");
        for _ in 0..10 {
            sf.record(0, false);
            sf.record(3, true);
        }
        assert!(sf.weights().iter().all(|w| (w - 0.25).abs() < 1e-12));
        let mut counts = [0usize; 4];
        for e in 0..8000 {
            counts[sf.choose(e)] += 1;
        }
        for c in counts {
            assert!((c as f64 / 8000.0 - 0.25).abs() < 0.02, "{counts:?}");
        }
    }

    #[test]
    fn the_window_keeps_the_newest_outcomes_and_the_state_round_trips() {
        let mut sf = focus(1.0);
        for _ in 0..10 {
            sf.record(2, false);
        }
        for _ in 0..10 {
            sf.record(2, true);
        }
        // Ten newest are successes: group 2's failure weight is back to 1/12.
        let w = sf.weights();
        assert!(w[2] < w[0], "{w:?}");
        let mut other = focus(1.0);
        other.restore(&sf.state()).unwrap();
        assert_eq!(other.weights(), sf.weights());
        assert!(
            other
                .restore(&StartFocusState {
                    outcomes: vec![vec![]]
                })
                .is_err()
        );
    }

    #[test]
    fn a_group_distribution_classifies_into_its_group() {
        let sf = focus(0.5);
        let goal = Pose::IDENTITY;
        for g in 0..4 {
            let d = sf.distribution(g);
            let mid_distance = 0.5 * (d.distance_min + d.distance_max);
            let mid_pitch = 0.5 * (d.pitch_min_deg + d.pitch_max_deg);
            let start = Pose::new(
                goal.position + nalgebra::Vector3::z() * mid_distance,
                nalgebra::UnitQuaternion::from_scaled_axis(
                    nalgebra::Vector3::y() * mid_pitch.to_radians(),
                ),
            );
            assert_eq!(sf.classifier.group_of(&start, &goal), g);
        }
    }
}
