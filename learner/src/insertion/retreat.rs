//! The stall retreat (`[retreat]`, on by default since 2026-12-25; not in the paper): when the
//! part has pressed against something for a while without getting nearer the goal, its subgoal
//! backs it off for a moment, up and away from the goal, before the IL agent's subgoal takes over
//! again.
//!
//! Why: on A2 the policies that miss the bar miss the near, shallow starts over the slot, where
//! the tilted foot's toe lands on the lip's top and rests there for the rest of the episode: the
//! skill policy's subgoal points straight down into the lip and SAC's mean action keeps pressing
//! forward (docs/RESULTS.md, "Stratified training starts, and where A2's misses stall"). Nothing
//! in the observation tells the policy that it has been stuck for 200 steps; the retreat does.

use nalgebra::Vector3;
use shared::Pose;
use shared::config::RetreatConfig;
use std::collections::VecDeque;

/// One episode's stall detector and retreat (see [`RetreatConfig`]).
#[derive(Debug, Clone)]
pub(crate) struct StallRetreat {
    cfg: RetreatConfig,
    /// Distances to the goal of the newest `window_steps + 1` steps, m.
    distances: VecDeque<f64>,
    stalled_steps: u32,
    /// The retreat's subgoal and the steps it is still held for after this one.
    holding: Option<(Pose, u32)>,
    retreats: u32,
}

impl StallRetreat {
    /// `None` when `cfg` turns the retreat off.
    pub(crate) fn new(cfg: &RetreatConfig) -> Option<Self> {
        (cfg.after_steps > 0).then(|| Self {
            cfg: cfg.clone(),
            distances: VecDeque::with_capacity(cfg.window_steps as usize + 1),
            stalled_steps: 0,
            holding: None,
            retreats: 0,
        })
    }

    pub(crate) fn begin_episode(&mut self) {
        self.distances.clear();
        self.stalled_steps = 0;
        self.holding = None;
        self.retreats = 0;
    }

    /// Retreats made in this episode so far.
    pub(crate) fn retreats(&self) -> u32 {
        self.retreats
    }

    /// Books this step's pose and contact force (N); returns the subgoal to use in place of the
    /// IL agent's while a retreat is in force.
    pub(crate) fn subgoal(&mut self, pose: &Pose, goal: &Pose, force_n: f64) -> Option<Pose> {
        if let Some((target, left)) = &mut self.holding {
            if *left > 0 {
                *left -= 1;
                return Some(*target);
            }
            // Back to the IL agent: a new stall has to build up from scratch.
            self.holding = None;
            self.distances.clear();
            self.stalled_steps = 0;
        }
        let distance = pose.distance(goal);
        let window = self.cfg.window_steps as usize;
        self.distances.push_back(distance);
        if self.distances.len() > window + 1 {
            self.distances.pop_front();
        }
        let above_mm = (pose.position.z - goal.position.z) * 1e3;
        let stalled = force_n > self.cfg.force_n
            && above_mm > self.cfg.min_height_mm
            && self.distances.len() == window + 1
            && self.distances[0] - distance < self.cfg.progress_mm * 1e-3;
        self.stalled_steps = if stalled { self.stalled_steps + 1 } else { 0 };
        if self.stalled_steps < self.cfg.after_steps || self.retreats >= self.cfg.max_per_episode {
            return None;
        }
        self.retreats += 1;
        self.stalled_steps = 0;
        let target = self.retreat_target(pose, goal);
        self.holding = Some((target, self.cfg.hold_steps - 1));
        Some(target)
    }

    /// The stalled pose raised by `lift_mm` and moved `back_mm` horizontally away from the goal
    /// (not at all horizontally when the pose is right above or below it), orientation kept.
    fn retreat_target(&self, pose: &Pose, goal: &Pose) -> Pose {
        let mut away = pose.position - goal.position;
        away.z = 0.0;
        let back = away
            .try_normalize(1e-6)
            .map_or(Vector3::zeros(), |u| u * self.cfg.back_mm * 1e-3);
        let lift = Vector3::z() * self.cfg.lift_mm * 1e-3;
        Pose::new(pose.position + lift + back, pose.orientation)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn on(after_steps: u32) -> StallRetreat {
        StallRetreat::new(&RetreatConfig {
            after_steps,
            window_steps: 5,
            hold_steps: 3,
            max_per_episode: 2,
            ..RetreatConfig::default()
        })
        .expect("on")
    }

    fn at(x: f64, z: f64) -> Pose {
        Pose::from_translation(x, 0.0, z)
    }

    #[test]
    fn on_by_default_and_off_at_zero() {
        let default = StallRetreat::new(&RetreatConfig::default()).expect("on by default");
        assert_eq!(default.cfg.after_steps, 20);
        let off = RetreatConfig {
            after_steps: 0,
            ..RetreatConfig::default()
        };
        assert!(StallRetreat::new(&off).is_none());
    }

    #[test]
    fn a_stall_in_contact_backs_off_up_and_away_then_hands_back() {
        let goal = at(0.0, 0.0);
        let stuck = at(-0.01, 0.015);
        let mut r = on(4);
        // The window fills (5 steps + the newest) before a step can count as stalled.
        let mut first = None;
        for step in 0..40 {
            if let Some(t) = r.subgoal(&stuck, &goal, 38.0) {
                first = Some((step, t));
                break;
            }
        }
        let (step, target) = first.expect("a retreat");
        assert_eq!(step, 5 + 4 - 1, "window of 5, then 4 stalled steps");
        assert!((target.position.z - 0.018).abs() < 1e-12, "lifted 3 mm");
        assert!(
            (target.position.x + 0.014).abs() < 1e-12,
            "4 mm further from the goal"
        );
        assert!(r.holding.is_some());
        // Held for hold_steps in all, then the IL agent's subgoal again.
        assert_eq!(r.subgoal(&stuck, &goal, 38.0), Some(target));
        assert_eq!(r.subgoal(&stuck, &goal, 38.0), Some(target));
        assert_eq!(r.subgoal(&stuck, &goal, 38.0), None);
        assert!(r.holding.is_none());
        assert_eq!(r.retreats(), 1);
    }

    #[test]
    fn progress_or_no_contact_is_not_a_stall() {
        let goal = at(0.0, 0.0);
        let mut pressing_but_moving = on(2);
        let mut still_but_free = on(2);
        for k in 0..100 {
            // Straight at the goal, 0.45 mm per 5-step window, pressing all the way.
            let f = 1.0 - f64::from(k) / 200.0;
            let sliding = at(-0.01 * f, 0.015 * f);
            assert_eq!(pressing_but_moving.subgoal(&sliding, &goal, 38.0), None);
            assert_eq!(still_but_free.subgoal(&at(-0.01, 0.015), &goal, 5.0), None);
        }
    }

    #[test]
    fn a_stall_down_in_the_slot_is_left_to_the_policy() {
        let goal = at(0.0, 0.0);
        // A2's last slide under the lip stalls 6.5 mm behind the goal, at its height.
        let sliding_under_the_lip = at(-0.0065, 0.0001);
        let mut r = on(1);
        for _ in 0..100 {
            assert_eq!(r.subgoal(&sliding_under_the_lip, &goal, 38.0), None);
        }
    }

    #[test]
    fn retreats_per_episode_are_capped_and_reset() {
        let goal = at(0.0, 0.0);
        let stuck = at(-0.01, 0.015);
        let mut r = on(1);
        for _ in 0..200 {
            r.subgoal(&stuck, &goal, 38.0);
        }
        assert_eq!(r.retreats(), 2);
        r.begin_episode();
        assert_eq!(r.retreats(), 0);
        assert!(r.holding.is_none());
    }

    #[test]
    fn right_above_the_goal_it_only_lifts() {
        let goal = at(0.0, 0.0);
        let over = at(0.0, 0.015);
        let mut r = on(1);
        let target = (0..20)
            .find_map(|_| r.subgoal(&over, &goal, 38.0))
            .expect("a retreat");
        assert!((target.position - Vector3::new(0.0, 0.0, 0.018)).norm() < 1e-12);
    }
}
