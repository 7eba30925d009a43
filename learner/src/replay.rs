//! Replay of vector transitions: a fixed-capacity ring per data source
//! (online, prior) and symmetric sampling across the two.
//!
//! Frame storage (each uint8 frame once, stacks rebuilt by index within the
//! episode) is still to come; this buffer holds the vector part.

use rand::Rng;
use tch::{Device, Kind, Tensor};

use crate::nets::encoder::ObsBatch;
use crate::rlpd::Batch;

/// A ring buffer of vector transitions.
#[derive(Debug, Clone)]
pub struct VectorReplay {
    capacity: usize,
    obs_dim: usize,
    action_dim: usize,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    masks: Vec<f32>,
    len: usize,
    next: usize,
}

/// A transition that does not fit the buffer.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field} has {got} values, the buffer stores {expected}")]
pub struct ReplayShapeError {
    /// Which field.
    pub field: &'static str,
    /// Configured length.
    pub expected: usize,
    /// Given length.
    pub got: usize,
}

impl VectorReplay {
    /// An empty buffer of `capacity` transitions.
    pub fn new(capacity: usize, obs_dim: usize, action_dim: usize) -> Self {
        Self {
            capacity: capacity.max(1),
            obs_dim,
            action_dim,
            obs: Vec::new(),
            next_obs: Vec::new(),
            actions: Vec::new(),
            rewards: Vec::new(),
            masks: Vec::new(),
            len: 0,
            next: 0,
        }
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether nothing is held.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Bytes held per transition.
    pub fn bytes_per_transition(&self) -> usize {
        (2 * self.obs_dim + self.action_dim + 2) * size_of::<f32>()
    }

    /// Appends a transition, overwriting the oldest when full.
    pub fn push(
        &mut self,
        obs: &[f32],
        action: &[f32],
        reward: f32,
        next_obs: &[f32],
        terminal: bool,
    ) -> Result<(), ReplayShapeError> {
        for (field, got, expected) in [
            ("obs", obs.len(), self.obs_dim),
            ("next_obs", next_obs.len(), self.obs_dim),
            ("action", action.len(), self.action_dim),
        ] {
            if got != expected {
                return Err(ReplayShapeError {
                    field,
                    expected,
                    got,
                });
            }
        }
        let mask = if terminal { 0.0 } else { 1.0 };
        if self.len < self.capacity {
            self.obs.extend_from_slice(obs);
            self.next_obs.extend_from_slice(next_obs);
            self.actions.extend_from_slice(action);
            self.rewards.push(reward);
            self.masks.push(mask);
            self.len += 1;
        } else {
            let i = self.next;
            self.obs[i * self.obs_dim..(i + 1) * self.obs_dim].copy_from_slice(obs);
            self.next_obs[i * self.obs_dim..(i + 1) * self.obs_dim].copy_from_slice(next_obs);
            self.actions[i * self.action_dim..(i + 1) * self.action_dim].copy_from_slice(action);
            self.rewards[i] = reward;
            self.masks[i] = mask;
        }
        self.next = (self.next + 1) % self.capacity;
        Ok(())
    }

    fn gather_into(&self, rows: &[usize], out: &mut Gathered) {
        for &i in rows {
            out.obs
                .extend_from_slice(&self.obs[i * self.obs_dim..(i + 1) * self.obs_dim]);
            out.next_obs
                .extend_from_slice(&self.next_obs[i * self.obs_dim..(i + 1) * self.obs_dim]);
            out.actions
                .extend_from_slice(&self.actions[i * self.action_dim..(i + 1) * self.action_dim]);
            out.rewards.push(self.rewards[i]);
            out.masks.push(self.masks[i]);
        }
    }
}

#[derive(Debug, Default)]
struct Gathered {
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    masks: Vec<f32>,
}

/// `n` transitions: half from `online` and half from `prior` when the prior
/// buffer holds data (RLPD's symmetric sampling), else all from `online`.
/// Rows alternate in blocks so each of `utd` minibatches is itself half and
/// half. Returns `None` while the needed buffers are empty.
pub fn sample_symmetric<R: Rng>(
    online: &VectorReplay,
    prior: Option<&VectorReplay>,
    n: usize,
    minibatches: usize,
    rng: &mut R,
    device: Device,
) -> Option<Batch> {
    let prior = prior.filter(|p| !p.is_empty());
    if online.is_empty() && prior.is_none() {
        return None;
    }
    let mut out = Gathered::default();
    let per_minibatch = n / minibatches.max(1);
    for _ in 0..minibatches.max(1) {
        match prior {
            Some(p) if !online.is_empty() => {
                let half = per_minibatch / 2;
                let rows: Vec<usize> = (0..per_minibatch - half)
                    .map(|_| rng.random_range(0..online.len()))
                    .collect();
                online.gather_into(&rows, &mut out);
                let rows: Vec<usize> = (0..half).map(|_| rng.random_range(0..p.len())).collect();
                p.gather_into(&rows, &mut out);
            }
            Some(p) => {
                let rows: Vec<usize> = (0..per_minibatch)
                    .map(|_| rng.random_range(0..p.len()))
                    .collect();
                p.gather_into(&rows, &mut out);
            }
            None => {
                let rows: Vec<usize> = (0..per_minibatch)
                    .map(|_| rng.random_range(0..online.len()))
                    .collect();
                online.gather_into(&rows, &mut out);
            }
        }
    }
    let rows = out.rewards.len() as i64;
    let obs_dim = online.obs_dim as i64;
    let action_dim = online.action_dim as i64;
    let tensor = |v: &[f32], cols: i64| {
        Tensor::from_slice(v)
            .view([rows, cols])
            .to_kind(Kind::Float)
            .to_device(device)
    };
    Some(Batch {
        obs: ObsBatch::vectors_only(tensor(&out.obs, obs_dim)),
        actions: tensor(&out.actions, action_dim),
        rewards: Tensor::from_slice(&out.rewards).to_device(device),
        masks: Tensor::from_slice(&out.masks).to_device(device),
        next_obs: ObsBatch::vectors_only(tensor(&out.next_obs, obs_dim)),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    fn filled(reward: f32, n: usize) -> VectorReplay {
        let mut r = VectorReplay::new(100, 2, 1);
        for i in 0..n {
            r.push(&[i as f32, 0.0], &[0.5], reward, &[0.0, i as f32], false)
                .expect("fits");
        }
        r
    }

    #[test]
    fn symmetric_sampling_takes_half_from_each_source() {
        let online = filled(0.0, 50);
        let prior = filled(1.0, 30);
        let mut rng = StdRng::seed_from_u64(0);
        let batch =
            sample_symmetric(&online, Some(&prior), 1024, 4, &mut rng, Device::Cpu).expect("data");
        assert_eq!(batch.len(), 1024);
        // Every minibatch of 256 is exactly half prior.
        for m in 0..4 {
            let r = batch.rewards.narrow(0, m * 256, 256).sum(Kind::Float);
            assert_eq!(r.double_value(&[]), 128.0);
        }
        // Without prior data everything comes from the online buffer.
        let batch = sample_symmetric(&online, None, 512, 2, &mut rng, Device::Cpu).expect("data");
        assert_eq!(batch.rewards.sum(Kind::Float).double_value(&[]), 0.0);
        let empty = VectorReplay::new(10, 2, 1);
        assert!(sample_symmetric(&empty, None, 8, 1, &mut rng, Device::Cpu).is_none());
    }

    #[test]
    fn the_ring_overwrites_the_oldest_and_checks_shapes() {
        let mut r = VectorReplay::new(3, 1, 1);
        for i in 0..5 {
            r.push(&[i as f32], &[0.0], i as f32, &[0.0], i == 4)
                .expect("fits");
        }
        assert_eq!(r.len(), 3);
        let mut rewards = r.rewards.clone();
        rewards.sort_by(f32::total_cmp);
        assert_eq!(rewards, vec![2.0, 3.0, 4.0]);
        assert_eq!(r.masks.iter().filter(|m| **m == 0.0).count(), 1);
        let err = r
            .push(&[0.0, 1.0], &[0.0], 0.0, &[0.0], false)
            .expect_err("shape");
        assert_eq!(err.field, "obs");
    }
}
