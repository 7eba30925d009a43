//! RLPD's symmetric sampling: each minibatch half from the online buffer
//! and half from the prior one, with frame stacks rebuilt from frame ids.

use rand::Rng;
use tch::{Device, Kind, Tensor};

use super::Replay;
use crate::nets::encoder::ObsBatch;
use crate::rlpd::Batch;

impl Replay {
    /// Whether every frame row `i` needs is still in the rings.
    fn frames_valid(&self, i: usize) -> bool {
        if self.geometry.is_empty() {
            return true;
        }
        let k = self.spec.frame_stack;
        let step_ok = self.obs_frames[i * k..(i + 1) * k]
            .iter()
            .chain(&self.next_frames[i * k..(i + 1) * k])
            .all(|&id| self.geometry.step.is_empty() || self.frames.get(id).is_some());
        let goal_ok =
            self.geometry.goal.is_empty() || self.goal_frames.get(self.goals[i]).is_some();
        step_ok && goal_ok
    }

    /// `n` rows drawn from the first `visible` (at most every row held).
    fn sample_rows<R: Rng>(&self, n: usize, visible: usize, rng: &mut R) -> Vec<usize> {
        let visible = visible.min(self.len);
        let mut rows = Vec::with_capacity(n);
        if visible == 0 {
            return rows;
        }
        let mut tries = 0;
        while rows.len() < n && tries < 100 * n.max(1) {
            let i = rng.random_range(0..visible);
            tries += 1;
            if self.frames_valid(i) {
                rows.push(i);
            }
        }
        rows
    }

    fn gather_into(&self, rows: &[usize], out: &mut Gathered) {
        let (od, ad, k) = (
            self.spec.obs_dim,
            self.spec.action_dim,
            self.spec.frame_stack,
        );
        if out.step_images.is_empty() {
            out.step_images = vec![(Vec::new(), Vec::new()); self.geometry.step.len()];
            out.goal_images = vec![Vec::new(); self.geometry.goal.len()];
        }
        for &i in rows {
            out.obs.extend_from_slice(&self.obs[i * od..(i + 1) * od]);
            out.next_obs
                .extend_from_slice(&self.next_obs[i * od..(i + 1) * od]);
            out.actions
                .extend_from_slice(&self.actions[i * ad..(i + 1) * ad]);
            out.rewards.push(self.rewards[i]);
            out.masks.push(self.masks[i]);
            for (s, source) in self.geometry.step.iter().enumerate() {
                let bytes = source.width * source.height * source.channels;
                let (obs_dst, next_dst) = &mut out.step_images[s];
                for (ids, dst) in [
                    (&self.obs_frames[i * k..(i + 1) * k], obs_dst),
                    (&self.next_frames[i * k..(i + 1) * k], next_dst),
                ] {
                    for &id in ids {
                        let set = self.frames.get(id).unwrap_or(&[]);
                        dst.extend_from_slice(
                            set.get(source.offset..source.offset + bytes)
                                .unwrap_or(&vec![0; bytes]),
                        );
                    }
                }
            }
            for (g, source) in self.geometry.goal.iter().enumerate() {
                let bytes = source.width * source.height * source.channels;
                let set = self.goal_frames.get(self.goals[i]).unwrap_or(&[]);
                out.goal_images[g].extend_from_slice(
                    set.get(source.offset..source.offset + bytes)
                        .unwrap_or(&vec![0; bytes]),
                );
            }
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
    /// Per per-step source: (obs stacks, next-obs stacks), `[N, k, H, W, C]` bytes.
    step_images: Vec<(Vec<u8>, Vec<u8>)>,
    /// Per goal source: `[N, H, W, C]` bytes.
    goal_images: Vec<Vec<u8>>,
}

/// How many rows of each buffer a draw may see: the first ones stored (a
/// buffer that has wrapped shows every row it holds).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Visible {
    /// Rows of the online buffer.
    pub online: usize,
    /// Rows of the prior-data buffer.
    pub prior: usize,
}

impl Visible {
    /// Every row both buffers hold.
    pub fn all(online: &Replay, prior: Option<&Replay>) -> Self {
        Self {
            online: online.len(),
            prior: prior.map_or(0, Replay::len),
        }
    }
}

/// `n` transitions in `minibatches` blocks: each block half from `online`
/// and half from `prior` when the prior buffer holds data (RLPD's symmetric
/// sampling), else all from whichever holds data. `None` while both are
/// empty.
pub fn sample_symmetric<R: Rng>(
    online: &Replay,
    prior: Option<&Replay>,
    n: usize,
    minibatches: usize,
    rng: &mut R,
    device: Device,
) -> Option<Batch> {
    let visible = Visible::all(online, prior);
    sample_symmetric_within(online, prior, visible, n, minibatches, rng, device)
}

/// [`sample_symmetric`] from the `visible` rows only: the learner draws
/// each update from the data that earned it, not from what happened to
/// arrive before it ran, so a run repeats whatever the timing.
pub fn sample_symmetric_within<R: Rng>(
    online: &Replay,
    prior: Option<&Replay>,
    visible: Visible,
    n: usize,
    minibatches: usize,
    rng: &mut R,
    device: Device,
) -> Option<Batch> {
    let online_rows = visible.online.min(online.len());
    let prior = prior.filter(|p| visible.prior.min(p.len()) > 0);
    if online_rows == 0 && prior.is_none() {
        return None;
    }
    let mut out = Gathered::default();
    let per_minibatch = n / minibatches.max(1);
    for _ in 0..minibatches.max(1) {
        match prior {
            Some(p) if online_rows > 0 => {
                let half = per_minibatch / 2;
                online.gather_into(
                    &online.sample_rows(per_minibatch - half, visible.online, rng),
                    &mut out,
                );
                p.gather_into(&p.sample_rows(half, visible.prior, rng), &mut out);
            }
            Some(p) => p.gather_into(&p.sample_rows(per_minibatch, visible.prior, rng), &mut out),
            None => online.gather_into(
                &online.sample_rows(per_minibatch, visible.online, rng),
                &mut out,
            ),
        }
    }
    let rows = out.rewards.len() as i64;
    let spec = &online.spec;
    let geometry = &online.geometry;
    let floats = |v: &[f32], cols: usize| {
        Tensor::from_slice(v)
            .view([rows, cols as i64])
            .to_device(device)
    };
    let k = spec.frame_stack;
    let stacked = |bytes: &[u8], s: &crate::frames::SourceSlice| {
        crate::frames::stacked_frames(bytes, k, s).to_device(device)
    };
    let single = |bytes: &[u8], s: &crate::frames::SourceSlice| {
        let (h, w, c) = (s.height as i64, s.width as i64, s.channels as i64);
        Tensor::from_slice(bytes)
            .view([rows, h, w, c])
            .permute([0, 3, 1, 2])
            .contiguous()
            .to_device(device)
    };
    let mut obs_images = Vec::new();
    let mut next_images = Vec::new();
    for (source, (obs, next)) in geometry.step.iter().zip(&out.step_images) {
        obs_images.push(stacked(obs, source));
        next_images.push(stacked(next, source));
    }
    for (source, goal) in geometry.goal.iter().zip(&out.goal_images) {
        let g = single(goal, source);
        obs_images.push(g.shallow_clone());
        next_images.push(g);
    }
    Some(Batch {
        obs: ObsBatch {
            vectors: floats(&out.obs, spec.obs_dim),
            images: obs_images,
        },
        actions: floats(&out.actions, spec.action_dim),
        rewards: Tensor::from_slice(&out.rewards)
            .to_kind(Kind::Float)
            .to_device(device),
        masks: Tensor::from_slice(&out.masks).to_device(device),
        next_obs: ObsBatch {
            vectors: floats(&out.next_obs, spec.obs_dim),
            images: next_images,
        },
    })
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    use super::super::test_support::{filled, pixel_layout, send, state_spec};
    use super::*;
    use crate::nets::encoder::ImageSpec;
    use crate::replay::ReplaySpec;

    #[test]
    fn symmetric_sampling_takes_half_from_each_source() {
        let online = filled(0.0, 50);
        let prior = filled(1.0, 30);
        let mut rng = StdRng::seed_from_u64(0);
        let batch =
            sample_symmetric(&online, Some(&prior), 1024, 4, &mut rng, Device::Cpu).expect("data");
        assert_eq!(batch.len(), 1024);
        for m in 0..4 {
            let r = batch.rewards.narrow(0, m * 256, 256).sum(Kind::Float);
            assert_eq!(r.double_value(&[]), 128.0, "minibatch {m} is half prior");
        }
        let batch = sample_symmetric(&online, None, 512, 2, &mut rng, Device::Cpu).expect("data");
        assert_eq!(batch.rewards.sum(Kind::Float).double_value(&[]), 0.0);
        let empty = Replay::new(state_spec(10));
        assert!(sample_symmetric(&empty, None, 8, 1, &mut rng, Device::Cpu).is_none());
    }

    #[test]
    fn a_draw_sees_only_the_rows_it_is_given() {
        // Rows 0..50 hold reward 0, rows 50..80 reward 1.
        let mut online = filled(0.0, 50);
        for i in 0..30 {
            online
                .push(&[i as f32, 0.0], &[0.5], 1.0, &[0.0, i as f32], false)
                .expect("fits");
        }
        let mut rng = StdRng::seed_from_u64(2);
        let visible = Visible {
            online: 50,
            prior: 0,
        };
        let batch = sample_symmetric_within(&online, None, visible, 512, 2, &mut rng, Device::Cpu)
            .expect("data");
        assert_eq!(batch.rewards.sum(Kind::Float).double_value(&[]), 0.0);
        // Prior rows not yet visible: the whole batch is online.
        let prior = filled(1.0, 30);
        let visible = Visible {
            online: 50,
            prior: 0,
        };
        let batch = sample_symmetric_within(
            &online,
            Some(&prior),
            visible,
            256,
            1,
            &mut rng,
            Device::Cpu,
        )
        .expect("data");
        assert_eq!(batch.rewards.sum(Kind::Float).double_value(&[]), 0.0);
        let none = Visible {
            online: 0,
            prior: 0,
        };
        assert!(
            sample_symmetric_within(&online, Some(&prior), none, 8, 1, &mut rng, Device::Cpu)
                .is_none()
        );
    }

    #[test]
    fn frame_stacks_are_rebuilt_by_index_within_each_episode() {
        let spec = ReplaySpec {
            capacity: 64,
            layout: pixel_layout(),
            ..state_spec(64)
        };
        let mut r = Replay::new(spec);
        // Two actors interleave; frames of step t carry value 10 * (t + 1) + actor.
        for step in 0..4u32 {
            for actor in 0..2u32 {
                send(&mut r, actor, 0, step, (10 * (step + 1) + actor) as u8).expect("insert");
            }
        }
        // A new episode of actor 0 starts clean: no frame from episode 0.
        send(&mut r, 0, 1, 0, 100).expect("insert");
        assert_eq!(
            r.image_specs(),
            vec![
                ImageSpec {
                    channels: 3,
                    size: 2
                },
                ImageSpec {
                    channels: 1,
                    size: 2
                },
            ]
        );
        // Check every row's stacks against what was sent.
        let mut rng = StdRng::seed_from_u64(1);
        let batch = sample_symmetric(&r, None, 256, 1, &mut rng, Device::Cpu).expect("data");
        for row in 0..batch.len() {
            let step = batch.obs.vectors.double_value(&[row, 0]) as i64;
            let stack: Vec<i64> = (0..3)
                .map(|c| batch.obs.images[0].int64_value(&[row, c, 0, 0]))
                .collect();
            let next: Vec<i64> = (0..3)
                .map(|c| batch.next_obs.images[0].int64_value(&[row, c, 1, 1]))
                .collect();
            let goal = batch.obs.images[1].int64_value(&[row, 0, 0, 0]);
            let newest = next[2];
            let actor = newest % 10;
            if newest == 100 {
                // Episode 1 of actor 0, step 0: initial frame 99 repeated, then 100.
                assert_eq!(stack, vec![99, 99, 99]);
                assert_eq!(next, vec![99, 99, 100]);
                assert_eq!(goal, 201);
                continue;
            }
            let frame = |t: i64| {
                if t < 0 {
                    10 + actor - 1
                } else {
                    10 * (t + 1) + actor
                }
            };
            let expected_obs: Vec<i64> = (0..3).map(|j| frame((step - 3 + j).max(-1))).collect();
            let expected_next: Vec<i64> = (0..3).map(|j| frame((step - 2 + j).max(-1))).collect();
            assert_eq!(stack, expected_obs, "row {row} step {step} actor {actor}");
            assert_eq!(next, expected_next, "row {row} step {step} actor {actor}");
            assert_eq!(goal, 200);
        }
    }
}
