//! The replay buffer: preallocated, fixed capacity, overwriting the oldest transition when full.
//!
//! Transitions are stored column-wise in plain `Vec<f32>` (observations, actions, rewards,
//! next observations, terminal flags), allocated once. A batch is gathered into reusable
//! staging vectors and handed to libtorch with one copy per field (`Tensor::from_slice`).
//!
//! `terminated` says whether the next state is terminal: a time-limit truncation is not, so its
//! transition bootstraps like any other (Stable-Baselines3's `handle_timeout_termination`).
//! `episode_end` marks the last transition of every episode, terminal or truncated, so that an
//! n-step return stops there rather than summing the next episode's rewards.

use super::rng::Stream;
use tch::{Device, Tensor};

/// A sampled batch, each `[batch, dim]` on the agent's device.
#[derive(Debug)]
pub struct Batch {
    pub obs: Tensor,
    pub actions: Tensor,
    pub rewards: Tensor,
    pub next_obs: Tensor,
    /// 1.0 where the next state is terminal, 0.0 otherwise (also after a truncation).
    pub terminated: Tensor,
    /// gamma^k of each row's bootstrap, k the rewards summed into `rewards` (n-step returns);
    /// `None` for one-step rows, whose discount is gamma.
    pub discount: Option<Tensor>,
}

#[derive(Debug)]
pub struct ReplayBuffer {
    capacity: usize,
    obs_dim: usize,
    act_dim: usize,
    pub(crate) obs: Vec<f32>,
    pub(crate) actions: Vec<f32>,
    pub(crate) rewards: Vec<f32>,
    pub(crate) next_obs: Vec<f32>,
    pub(crate) terminated: Vec<f32>,
    /// 1.0 on the last transition of an episode (terminal or truncated).
    pub(crate) episode_end: Vec<f32>,
    /// Rewards per sampled return (1: one-step transitions) and their discount.
    n_step: usize,
    gamma: f64,
    /// Stored transitions (<= capacity).
    pub(crate) len: usize,
    /// Slot the next push writes.
    pub(crate) pos: usize,
    staging: Staging,
}

#[derive(Debug, Default)]
struct Staging {
    obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    next_obs: Vec<f32>,
    terminated: Vec<f32>,
    discount: Vec<f32>,
}

impl ReplayBuffer {
    /// Allocates `capacity` transitions (zeroed pages are only touched as they fill).
    pub fn new(capacity: usize, obs_dim: usize, act_dim: usize) -> Self {
        assert!(capacity > 0, "replay buffer capacity must be positive");
        Self {
            capacity,
            obs_dim,
            act_dim,
            obs: vec![0.0; capacity * obs_dim],
            actions: vec![0.0; capacity * act_dim],
            rewards: vec![0.0; capacity],
            next_obs: vec![0.0; capacity * obs_dim],
            terminated: vec![0.0; capacity],
            episode_end: vec![0.0; capacity],
            n_step: 1,
            gamma: 0.99,
            len: 0,
            pos: 0,
            staging: Staging::default(),
        }
    }

    /// Samples n-step returns discounted by `gamma` (n = 1: one-step transitions, the default).
    pub fn with_n_step(mut self, n: usize, gamma: f64) -> Self {
        assert!(n >= 1, "n-step returns need n >= 1");
        self.n_step = n;
        self.gamma = gamma;
        self
    }

    pub fn n_step(&self) -> usize {
        self.n_step
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }
    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }
    /// The slot the next push overwrites.
    pub fn position(&self) -> usize {
        self.pos
    }

    /// Stores one transition; `action` is the agent's action in [-1, 1]^|A|. A terminal
    /// transition ends its episode; a truncated one is marked with [`ReplayBuffer::end_episode`].
    pub fn push(
        &mut self,
        obs: &[f32],
        action: &[f32],
        reward: f32,
        next_obs: &[f32],
        terminated: bool,
    ) {
        assert_eq!(obs.len(), self.obs_dim, "observation length");
        assert_eq!(next_obs.len(), self.obs_dim, "next observation length");
        assert_eq!(action.len(), self.act_dim, "action length");
        let (o, a, i) = (self.obs_dim, self.act_dim, self.pos);
        self.obs[i * o..(i + 1) * o].copy_from_slice(obs);
        self.next_obs[i * o..(i + 1) * o].copy_from_slice(next_obs);
        self.actions[i * a..(i + 1) * a].copy_from_slice(action);
        self.rewards[i] = reward;
        self.terminated[i] = if terminated { 1.0 } else { 0.0 };
        self.episode_end[i] = self.terminated[i];
        self.pos = (self.pos + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// Marks the newest transition as its episode's last (a time limit, which is not terminal).
    pub fn end_episode(&mut self) {
        if self.len > 0 {
            let newest = (self.pos + self.capacity - 1) % self.capacity;
            self.episode_end[newest] = 1.0;
        }
    }

    /// Whether transition `i` (0 = oldest stored) is the last of its episode.
    pub fn ends_episode(&self, i: usize) -> bool {
        assert!(i < self.len, "index {i} out of {} stored", self.len);
        self.episode_end[self.slot(i)] != 0.0
    }

    fn slot(&self, i: usize) -> usize {
        if self.len < self.capacity {
            i
        } else {
            (self.pos + i) % self.capacity
        }
    }

    /// The n-step return from slot `first`: (sum_{k<m} gamma^k r_k, the slot of the m-th
    /// transition, gamma^m), with m <= n cut short at the episode's end and at the newest
    /// stored transition, which has no successor yet.
    fn n_step_from(&self, first: usize) -> (f32, usize, f32) {
        let newest = (self.pos + self.capacity - 1) % self.capacity;
        let (mut j, mut ret, mut discount) = (first, f64::from(self.rewards[first]), self.gamma);
        for _ in 1..self.n_step {
            if self.episode_end[j] != 0.0 || j == newest {
                break;
            }
            j = (j + 1) % self.capacity;
            ret += discount * f64::from(self.rewards[j]);
            discount *= self.gamma;
        }
        (ret as f32, j, discount as f32)
    }

    /// Transition `i` (0 = oldest stored) as (obs, action, reward, next_obs, terminated).
    pub fn get(&self, i: usize) -> (&[f32], &[f32], f32, &[f32], bool) {
        assert!(i < self.len, "index {i} out of {} stored", self.len);
        let slot = self.slot(i);
        let (o, a) = (self.obs_dim, self.act_dim);
        (
            &self.obs[slot * o..(slot + 1) * o],
            &self.actions[slot * a..(slot + 1) * a],
            self.rewards[slot],
            &self.next_obs[slot * o..(slot + 1) * o],
            self.terminated[slot] != 0.0,
        )
    }

    /// Draws `batch` transitions uniformly with replacement (as Stable-Baselines3) and copies
    /// them to `device`; with n-step returns each row holds the return from the drawn
    /// transition and the state it bootstraps from. Panics on an empty buffer.
    pub fn sample(&mut self, batch: usize, rng: &mut Stream, device: Device) -> Batch {
        assert!(self.len > 0, "sampling from an empty replay buffer");
        let (o, a) = (self.obs_dim, self.act_dim);
        // Taken out for the loop, which reads the rest of `self`, and put back at the end.
        let mut s = std::mem::take(&mut self.staging);
        s.obs.clear();
        s.actions.clear();
        s.rewards.clear();
        s.next_obs.clear();
        s.terminated.clear();
        s.discount.clear();
        for _ in 0..batch {
            let i = rng.index(self.len);
            s.obs.extend_from_slice(&self.obs[i * o..(i + 1) * o]);
            s.actions
                .extend_from_slice(&self.actions[i * a..(i + 1) * a]);
            // One-step rows take the original path, so runs without n-step stay bit-identical.
            let (reward, last) = if self.n_step == 1 {
                (self.rewards[i], i)
            } else {
                let (ret, last, discount) = self.n_step_from(i);
                s.discount.push(discount);
                (ret, last)
            };
            s.next_obs
                .extend_from_slice(&self.next_obs[last * o..(last + 1) * o]);
            s.rewards.push(reward);
            s.terminated.push(self.terminated[last]);
        }
        let b = batch as i64;
        let t = |v: &[f32], d: usize| {
            let x = Tensor::from_slice(v).view([b, d as i64]);
            if device == Device::Cpu {
                x
            } else {
                x.to_device(device)
            }
        };
        let batch = Batch {
            obs: t(&s.obs, o),
            actions: t(&s.actions, a),
            rewards: t(&s.rewards, 1),
            next_obs: t(&s.next_obs, o),
            terminated: t(&s.terminated, 1),
            discount: (self.n_step > 1).then(|| t(&s.discount, 1)),
        };
        self.staging = s;
        batch
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn push_n(b: &mut ReplayBuffer, from: usize, to: usize) {
        for k in from..to {
            let x = k as f32;
            b.push(
                &[x, -x],
                &[x / 10.0],
                x * 2.0,
                &[x + 1.0, -x - 1.0],
                k % 3 == 0,
            );
        }
    }

    #[test]
    fn wraps_around_and_keeps_the_newest() {
        let mut b = ReplayBuffer::new(5, 2, 1);
        push_n(&mut b, 0, 3);
        assert_eq!((b.len(), b.position()), (3, 3));
        assert_eq!(b.get(0).0, &[0.0, 0.0]);
        push_n(&mut b, 3, 12);
        assert_eq!((b.len(), b.position()), (5, 2));
        // Oldest to newest: 7..12.
        for i in 0..5 {
            let k = (7 + i) as f32;
            let (o, a, r, n, t) = b.get(i);
            assert_eq!(o, &[k, -k]);
            assert_eq!(a, &[k / 10.0]);
            assert_eq!(r, 2.0 * k);
            assert_eq!(n, &[k + 1.0, -k - 1.0]);
            assert_eq!(t, (7 + i) % 3 == 0);
        }
    }

    #[test]
    fn samples_are_consistent_rows_from_the_stored_set() {
        let mut b = ReplayBuffer::new(50, 2, 1);
        push_n(&mut b, 0, 80);
        let mut rng = Stream::new(0, 0);
        let batch = b.sample(256, &mut rng, Device::Cpu);
        assert_eq!(batch.obs.size(), [256, 2]);
        assert_eq!(batch.actions.size(), [256, 1]);
        assert_eq!(batch.rewards.size(), [256, 1]);
        assert_eq!(batch.terminated.size(), [256, 1]);
        let obs = Vec::<f32>::try_from(batch.obs.view([-1])).unwrap();
        let next = Vec::<f32>::try_from(batch.next_obs.view([-1])).unwrap();
        let act = Vec::<f32>::try_from(batch.actions.view([-1])).unwrap();
        let rew = Vec::<f32>::try_from(batch.rewards.view([-1])).unwrap();
        let term = Vec::<f32>::try_from(batch.terminated.view([-1])).unwrap();
        let mut seen = std::collections::HashSet::new();
        for r in 0..256 {
            let k = obs[2 * r];
            // Only the 50 newest (30..80) survive the wrap.
            assert!((30.0..80.0).contains(&k), "{k}");
            assert_eq!(obs[2 * r + 1], -k);
            assert_eq!(next[2 * r], k + 1.0);
            assert_eq!(act[r], k / 10.0);
            assert_eq!(rew[r], 2.0 * k);
            assert_eq!(
                term[r],
                if (k as usize).is_multiple_of(3) {
                    1.0
                } else {
                    0.0
                }
            );
            seen.insert(k as usize);
        }
        // Uniform draws of 256 from 50 hit nearly all of them.
        assert!(seen.len() > 40, "{}", seen.len());
    }

    /// Episodes of lengths 4 (terminal) and 3 (truncated), then 2 steps of a third still
    /// running; rewards 1, 2, 3, ... in order, observation k for the k-th transition.
    fn episodes(n_step: usize, capacity: usize) -> ReplayBuffer {
        let mut b = ReplayBuffer::new(capacity, 1, 1).with_n_step(n_step, 0.5);
        let mut k = 0.0;
        for (len, terminal, ended) in [(4, true, true), (3, false, true), (2, false, false)] {
            for step in 0..len {
                let last = step == len - 1;
                b.push(&[k], &[0.0], k + 1.0, &[k + 0.5], terminal && last);
                if last && ended {
                    b.end_episode();
                }
                k += 1.0;
            }
        }
        b
    }

    /// Every row of a large batch, keyed by its observation: (return, next obs, terminal,
    /// discount).
    fn rows(b: &mut ReplayBuffer) -> std::collections::BTreeMap<i64, (f32, f32, f32, f32)> {
        let batch = b.sample(512, &mut Stream::new(1, 0), Device::Cpu);
        let v = |t: &Tensor| Vec::<f32>::try_from(t.view([-1])).unwrap();
        let (obs, rew, next, term) = (
            v(&batch.obs),
            v(&batch.rewards),
            v(&batch.next_obs),
            v(&batch.terminated),
        );
        let disc = v(batch
            .discount
            .as_ref()
            .expect("n-step rows carry their discount"));
        (0..obs.len())
            .map(|r| (obs[r] as i64, (rew[r], next[r], term[r], disc[r])))
            .collect()
    }

    #[test]
    fn n_step_returns_stop_at_episode_ends_and_at_the_newest_transition() {
        let mut b = episodes(3, 100);
        let got = rows(&mut b);
        assert_eq!(got.len(), 9, "all 9 transitions drawn");
        // (first transition, return, bootstrap's next obs, terminal, discount), gamma 0.5.
        let want = [
            (0, 1.0 + 0.5 * 2.0 + 0.25 * 3.0, 2.5, 0.0, 0.125),
            (1, 2.0 + 0.5 * 3.0 + 0.25 * 4.0, 3.5, 1.0, 0.125),
            // Episode 1 ends in a collision after transition 3: no reward of episode 2 leaks in.
            (2, 3.0 + 0.5 * 4.0, 3.5, 1.0, 0.25),
            (3, 4.0, 3.5, 1.0, 0.5),
            (4, 5.0 + 0.5 * 6.0 + 0.25 * 7.0, 6.5, 0.0, 0.125),
            // Episode 2 ends at a time limit: cut short, but not terminal (it bootstraps).
            (5, 6.0 + 0.5 * 7.0, 6.5, 0.0, 0.25),
            (6, 7.0, 6.5, 0.0, 0.5),
            // The running episode: its newest transition has no successor yet.
            (7, 8.0 + 0.5 * 9.0, 8.5, 0.0, 0.25),
            (8, 9.0, 8.5, 0.0, 0.5),
        ];
        for (k, ret, next, term, disc) in want {
            assert_eq!(got[&k], (ret, next, term, disc), "transition {k}");
        }
    }

    #[test]
    fn n_step_returns_follow_the_ring_across_the_wrap() {
        // Capacity 5 keeps transitions 4..9, stored in slots 4, 0, 1, 2, 3: episode 2 (4, 5, 6)
        // runs across the end of the storage, and the oldest (4) follows the newest (8) there.
        let mut b = episodes(3, 5);
        assert_eq!(b.position(), 4);
        let got = rows(&mut b);
        assert_eq!(got.keys().copied().collect::<Vec<_>>(), [4, 5, 6, 7, 8]);
        assert_eq!(got[&4], (5.0 + 0.5 * 6.0 + 0.25 * 7.0, 6.5, 0.0, 0.125));
        assert_eq!(got[&8], (9.0, 8.5, 0.0, 0.5));
        assert!(b.ends_episode(2) && !b.ends_episode(1) && !b.ends_episode(4));
    }

    #[test]
    fn one_step_sampling_is_unchanged_by_the_episode_marks() {
        let mut one = episodes(1, 100);
        let batch = one.sample(64, &mut Stream::new(1, 0), Device::Cpu);
        assert!(batch.discount.is_none());
        let obs = Vec::<f32>::try_from(batch.obs.view([-1])).unwrap();
        let rew = Vec::<f32>::try_from(batch.rewards.view([-1])).unwrap();
        let next = Vec::<f32>::try_from(batch.next_obs.view([-1])).unwrap();
        for r in 0..64 {
            assert_eq!((rew[r], next[r]), (obs[r] + 1.0, obs[r] + 0.5));
        }
    }
}
