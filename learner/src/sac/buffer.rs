//! The replay buffer: preallocated, fixed capacity, overwriting the oldest transition when full.
//!
//! Transitions are stored column-wise in plain `Vec<f32>` (observations, actions, rewards,
//! next observations, terminal flags), allocated once. A batch is gathered into reusable
//! staging vectors and handed to libtorch with one copy per field (`Tensor::from_slice`).
//!
//! Only `terminated` is stored: a time-limit truncation is not a terminal state, so its
//! transition bootstraps like any other (Stable-Baselines3's `handle_timeout_termination`).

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
            len: 0,
            pos: 0,
            staging: Staging::default(),
        }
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

    /// Stores one transition; `action` is the agent's action in [-1, 1]^|A|.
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
        self.pos = (self.pos + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// Transition `i` (0 = oldest stored) as (obs, action, reward, next_obs, terminated).
    pub fn get(&self, i: usize) -> (&[f32], &[f32], f32, &[f32], bool) {
        assert!(i < self.len, "index {i} out of {} stored", self.len);
        let slot = if self.len < self.capacity {
            i
        } else {
            (self.pos + i) % self.capacity
        };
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
    /// them to `device`. Panics on an empty buffer.
    pub fn sample(&mut self, batch: usize, rng: &mut Stream, device: Device) -> Batch {
        assert!(self.len > 0, "sampling from an empty replay buffer");
        let (o, a) = (self.obs_dim, self.act_dim);
        let s = &mut self.staging;
        s.obs.clear();
        s.actions.clear();
        s.rewards.clear();
        s.next_obs.clear();
        s.terminated.clear();
        for _ in 0..batch {
            let i = rng.index(self.len);
            s.obs.extend_from_slice(&self.obs[i * o..(i + 1) * o]);
            s.next_obs
                .extend_from_slice(&self.next_obs[i * o..(i + 1) * o]);
            s.actions
                .extend_from_slice(&self.actions[i * a..(i + 1) * a]);
            s.rewards.push(self.rewards[i]);
            s.terminated.push(self.terminated[i]);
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
        Batch {
            obs: t(&s.obs, o),
            actions: t(&s.actions, a),
            rewards: t(&s.rewards, 1),
            next_obs: t(&s.next_obs, o),
            terminated: t(&s.terminated, 1),
        }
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
}
