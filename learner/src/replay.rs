//! Replay buffers: a fixed-capacity ring of transitions per data source
//! (online, prior), frames stored once (see [`crate::frames`]), and RLPD's
//! symmetric sampling across the two sources.

use std::collections::HashMap;

use rand::Rng;
use shm_schemas::{FrameLayout, TransitionFlags, TransitionHeader};
use tch::{Device, Kind, Tensor};

use crate::frames::{FrameGeometry, FrameRing};
use crate::nets::encoder::{ImageSpec, ObsBatch};
use crate::rlpd::Batch;

const NO_FRAME: u64 = u64::MAX;

/// What a buffer stores.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplaySpec {
    /// Transitions held.
    pub capacity: usize,
    /// Vector observation length.
    pub obs_dim: usize,
    /// Action length.
    pub action_dim: usize,
    /// Frames of each transition (empty for state-only).
    pub layout: FrameLayout,
    /// Frames stacked per per-step source.
    pub frame_stack: usize,
    /// Shortest expected episode, to size the frame rings (the horizon).
    pub min_episode_len: usize,
}

/// Why a transition was not stored.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ReplayInsertError {
    /// A vector has the wrong length.
    #[error("{field} has {got} values, the buffer stores {expected}")]
    Shape {
        /// Which field.
        field: &'static str,
        /// Configured length.
        expected: usize,
        /// Given length.
        got: usize,
    },
    /// Frames arrived for an episode whose first transition was never seen
    /// (the learner started mid-episode), so stacks cannot be rebuilt.
    #[error(
        "actor {actor} episode {episode} step {step}: no initial frames were received for this episode"
    )]
    MissingEpisodeStart {
        /// Actor id.
        actor: u32,
        /// Episode.
        episode: u64,
        /// Step.
        step: u32,
    },
    /// The payload is shorter than the layout needs.
    #[error("payload of {got} bytes, the layout needs {expected}")]
    Payload {
        /// Needed.
        expected: usize,
        /// Given.
        got: usize,
    },
}

/// Per actor: the episode being received and its recent frame ids.
#[derive(Debug, Clone)]
struct EpisodeCursor {
    episode: u64,
    recent: Vec<u64>,
    goal: u64,
}

/// One data source's transitions.
#[derive(Debug, Clone)]
pub struct Replay {
    spec: ReplaySpec,
    geometry: FrameGeometry,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    masks: Vec<f32>,
    obs_frames: Vec<u64>,
    next_frames: Vec<u64>,
    goals: Vec<u64>,
    frames: FrameRing,
    goal_frames: FrameRing,
    cursors: HashMap<u32, EpisodeCursor>,
    len: usize,
    next: usize,
}

impl Replay {
    /// An empty buffer.
    pub fn new(spec: ReplaySpec) -> Self {
        let geometry = FrameGeometry::new(&spec.layout);
        let capacity = spec.capacity.max(1);
        let episodes = capacity / spec.min_episode_len.max(1) + 16;
        let frames = FrameRing::new(
            geometry.step_bytes,
            capacity + episodes + spec.frame_stack + 1,
        );
        let goal_frames = FrameRing::new(geometry.goal_bytes, episodes);
        Self {
            spec: ReplaySpec { capacity, ..spec },
            geometry,
            obs: Vec::new(),
            next_obs: Vec::new(),
            actions: Vec::new(),
            rewards: Vec::new(),
            masks: Vec::new(),
            obs_frames: Vec::new(),
            next_frames: Vec::new(),
            goals: Vec::new(),
            frames,
            goal_frames,
            cursors: HashMap::new(),
            len: 0,
            next: 0,
        }
    }

    /// What this buffer stores.
    pub fn spec(&self) -> &ReplaySpec {
        &self.spec
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether nothing is held.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The image sources of a sampled batch, in [`ObsBatch::images`] order:
    /// per-step sources stacked, then goal sources.
    pub fn image_specs(&self) -> Vec<ImageSpec> {
        self.geometry.image_specs(self.spec.frame_stack)
    }

    /// Bytes the buffer holds per transition when full (vectors, frame ids
    /// and frame rings).
    pub fn bytes_per_transition(&self) -> f64 {
        let s = &self.spec;
        let row = (2 * s.obs_dim + s.action_dim + 2) * size_of::<f32>()
            + (2 * s.frame_stack + 1) * size_of::<u64>();
        let frames = self.frames.capacity_bytes() + self.goal_frames.capacity_bytes();
        row as f64 + frames as f64 / s.capacity as f64
    }

    /// Distinct frame bytes per transition: one new frame set per step, and
    /// the initial set and goal frames once per episode of `min_episode_len`.
    pub fn unique_frame_bytes_per_transition(&self) -> f64 {
        let per_episode = (self.geometry.step_bytes + self.geometry.goal_bytes) as f64;
        self.geometry.step_bytes as f64 + per_episode / self.spec.min_episode_len.max(1) as f64
    }

    fn check_vectors(
        &self,
        obs: &[f32],
        action: &[f32],
        next_obs: &[f32],
    ) -> Result<(), ReplayInsertError> {
        for (field, got, expected) in [
            ("obs", obs.len(), self.spec.obs_dim),
            ("next_obs", next_obs.len(), self.spec.obs_dim),
            ("action", action.len(), self.spec.action_dim),
        ] {
            if got != expected {
                return Err(ReplayInsertError::Shape {
                    field,
                    expected,
                    got,
                });
            }
        }
        Ok(())
    }

    /// Appends a transition without frames (state-only layouts and prior
    /// data generated in-process).
    pub fn push(
        &mut self,
        obs: &[f32],
        action: &[f32],
        reward: f32,
        next_obs: &[f32],
        terminal: bool,
    ) -> Result<(), ReplayInsertError> {
        self.check_vectors(obs, action, next_obs)?;
        let none = vec![NO_FRAME; self.spec.frame_stack];
        self.store(
            obs, action, reward, next_obs, terminal, &none, &none, NO_FRAME,
        );
        Ok(())
    }

    /// Appends a transition as it arrived over the transport (header
    /// validated by the subscriber); frames are stored once and stacked by
    /// id within the actor's episode.
    pub fn insert(
        &mut self,
        header: &TransitionHeader,
        payload: &[u8],
    ) -> Result<(), ReplayInsertError> {
        self.check_vectors(header.obs(), header.action(), header.next_obs())?;
        let terminal = header.flags.contains(TransitionFlags::TERMINAL);
        if self.geometry.is_empty() {
            let none = vec![NO_FRAME; self.spec.frame_stack];
            self.store(
                header.obs(),
                header.action(),
                header.reward,
                header.next_obs(),
                terminal,
                &none,
                &none,
                NO_FRAME,
            );
            return Ok(());
        }
        let needed = self.spec.layout.payload_bytes(header.flags);
        if payload.len() < needed {
            return Err(ReplayInsertError::Payload {
                expected: needed,
                got: payload.len(),
            });
        }
        let step_bytes = self.geometry.step_bytes;
        let mut offset = 0;
        if header.flags.contains(TransitionFlags::INITIAL_FRAMES) {
            let id = self.frames.push(&payload[..step_bytes]);
            offset += step_bytes;
            self.cursors.insert(
                header.actor_id,
                EpisodeCursor {
                    episode: header.episode,
                    recent: vec![id],
                    goal: NO_FRAME,
                },
            );
        }
        let Some(cursor) = self
            .cursors
            .get(&header.actor_id)
            .filter(|c| c.episode == header.episode)
            .cloned()
        else {
            return Err(ReplayInsertError::MissingEpisodeStart {
                actor: header.actor_id,
                episode: header.episode,
                step: header.step,
            });
        };
        let mut cursor = cursor;
        if header.flags.contains(TransitionFlags::GOAL_FRAMES) {
            let goal_bytes = self.geometry.goal_bytes;
            cursor.goal = self.goal_frames.push(&payload[offset..offset + goal_bytes]);
            offset += goal_bytes;
        }
        let next_id = self.frames.push(&payload[offset..offset + step_bytes]);
        let obs_stack = stack_of(&cursor.recent, self.spec.frame_stack);
        cursor.recent.push(next_id);
        let keep = self.spec.frame_stack;
        if cursor.recent.len() > keep {
            cursor.recent.drain(..cursor.recent.len() - keep);
        }
        let next_stack = stack_of(&cursor.recent, self.spec.frame_stack);
        let goal = cursor.goal;
        self.cursors.insert(header.actor_id, cursor);
        self.store(
            header.obs(),
            header.action(),
            header.reward,
            header.next_obs(),
            terminal,
            &obs_stack,
            &next_stack,
            goal,
        );
        Ok(())
    }

    #[allow(clippy::too_many_arguments)]
    fn store(
        &mut self,
        obs: &[f32],
        action: &[f32],
        reward: f32,
        next_obs: &[f32],
        terminal: bool,
        obs_stack: &[u64],
        next_stack: &[u64],
        goal: u64,
    ) {
        let mask = if terminal { 0.0 } else { 1.0 };
        let (od, ad, k) = (
            self.spec.obs_dim,
            self.spec.action_dim,
            self.spec.frame_stack,
        );
        if self.len < self.spec.capacity {
            self.obs.extend_from_slice(obs);
            self.next_obs.extend_from_slice(next_obs);
            self.actions.extend_from_slice(action);
            self.rewards.push(reward);
            self.masks.push(mask);
            self.obs_frames.extend_from_slice(obs_stack);
            self.next_frames.extend_from_slice(next_stack);
            self.goals.push(goal);
            self.len += 1;
        } else {
            let i = self.next;
            self.obs[i * od..(i + 1) * od].copy_from_slice(obs);
            self.next_obs[i * od..(i + 1) * od].copy_from_slice(next_obs);
            self.actions[i * ad..(i + 1) * ad].copy_from_slice(action);
            self.rewards[i] = reward;
            self.masks[i] = mask;
            self.obs_frames[i * k..(i + 1) * k].copy_from_slice(obs_stack);
            self.next_frames[i * k..(i + 1) * k].copy_from_slice(next_stack);
            self.goals[i] = goal;
        }
        self.next = (self.next + 1) % self.spec.capacity;
    }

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

    fn sample_rows<R: Rng>(&self, n: usize, rng: &mut R) -> Vec<usize> {
        let mut rows = Vec::with_capacity(n);
        let mut tries = 0;
        while rows.len() < n && tries < 100 * n.max(1) {
            let i = rng.random_range(0..self.len);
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

impl Replay {
    /// Appends this buffer's contents to `out` (little-endian arrays).
    pub fn encode(&self, out: &mut Vec<u8>) {
        let mut w = codec::Writer(out);
        w.u64(self.len as u64);
        w.u64(self.next as u64);
        w.f32s(&self.obs);
        w.f32s(&self.next_obs);
        w.f32s(&self.actions);
        w.f32s(&self.rewards);
        w.f32s(&self.masks);
        w.u64s(&self.obs_frames);
        w.u64s(&self.next_frames);
        w.u64s(&self.goals);
        for ring in [&self.frames, &self.goal_frames] {
            let (data, next_id) = ring.raw();
            w.u64(next_id);
            w.bytes(data);
        }
        let mut cursors: Vec<_> = self.cursors.iter().collect();
        cursors.sort_by_key(|(actor, _)| **actor);
        w.u64(cursors.len() as u64);
        for (actor, c) in cursors {
            w.u64(u64::from(*actor));
            w.u64(c.episode);
            w.u64(c.goal);
            w.u64s(&c.recent);
        }
    }

    /// A buffer of `spec` holding what [`Replay::encode`] wrote.
    pub fn decode(spec: ReplaySpec, bytes: &[u8]) -> Result<Self, String> {
        let mut r = Self::new(spec);
        let mut c = codec::Reader::new(bytes);
        r.len = c.u64()? as usize;
        r.next = c.u64()? as usize;
        r.obs = c.f32s()?;
        r.next_obs = c.f32s()?;
        r.actions = c.f32s()?;
        r.rewards = c.f32s()?;
        r.masks = c.f32s()?;
        r.obs_frames = c.u64s()?;
        r.next_frames = c.u64s()?;
        r.goals = c.u64s()?;
        for ring in [&mut r.frames, &mut r.goal_frames] {
            let next_id = c.u64()?;
            let data = c.bytes()?;
            ring.restore(data, next_id)?;
        }
        for _ in 0..c.u64()? {
            let actor = u32::try_from(c.u64()?).map_err(|e| e.to_string())?;
            let episode = c.u64()?;
            let goal = c.u64()?;
            let recent = c.u64s()?;
            r.cursors.insert(
                actor,
                EpisodeCursor {
                    episode,
                    recent,
                    goal,
                },
            );
        }
        let s = &r.spec;
        let consistent = r.len <= s.capacity
            && r.rewards.len() == r.len
            && r.masks.len() == r.len
            && r.goals.len() == r.len
            && r.obs.len() == r.len * s.obs_dim
            && r.next_obs.len() == r.len * s.obs_dim
            && r.actions.len() == r.len * s.action_dim
            && r.obs_frames.len() == r.len * s.frame_stack
            && r.next_frames.len() == r.len * s.frame_stack
            && r.next < s.capacity
            && c.is_empty();
        if !consistent {
            return Err("replay contents do not match the configured sizes".to_owned());
        }
        Ok(r)
    }
}

/// Little-endian arrays with length prefixes, for replay checkpoints.
mod codec {
    pub struct Writer<'a>(pub &'a mut Vec<u8>);

    impl Writer<'_> {
        pub fn u64(&mut self, v: u64) {
            self.0.extend_from_slice(&v.to_le_bytes());
        }
        pub fn bytes(&mut self, v: &[u8]) {
            self.u64(v.len() as u64);
            self.0.extend_from_slice(v);
        }
        pub fn f32s(&mut self, v: &[f32]) {
            self.u64(v.len() as u64);
            for x in v {
                self.0.extend_from_slice(&x.to_le_bytes());
            }
        }
        pub fn u64s(&mut self, v: &[u64]) {
            self.u64(v.len() as u64);
            for x in v {
                self.0.extend_from_slice(&x.to_le_bytes());
            }
        }
    }

    pub struct Reader<'a> {
        rest: &'a [u8],
    }

    impl<'a> Reader<'a> {
        pub fn new(bytes: &'a [u8]) -> Self {
            Self { rest: bytes }
        }
        pub fn is_empty(&self) -> bool {
            self.rest.is_empty()
        }
        fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
            if n > self.rest.len() {
                return Err(format!(
                    "replay data ends early ({} bytes left, {n} needed)",
                    self.rest.len()
                ));
            }
            let (head, tail) = self.rest.split_at(n);
            self.rest = tail;
            Ok(head)
        }
        pub fn u64(&mut self) -> Result<u64, String> {
            let b = self.take(8)?;
            let mut a = [0u8; 8];
            a.copy_from_slice(b);
            Ok(u64::from_le_bytes(a))
        }
        fn len(&mut self, width: usize) -> Result<usize, String> {
            let n = self.u64()? as usize;
            if n.saturating_mul(width) > self.rest.len() {
                return Err(format!("replay array of {n} items exceeds the data"));
            }
            Ok(n)
        }
        pub fn bytes(&mut self) -> Result<Vec<u8>, String> {
            let n = self.len(1)?;
            Ok(self.take(n)?.to_vec())
        }
        pub fn f32s(&mut self) -> Result<Vec<f32>, String> {
            let n = self.len(4)?;
            Ok(self
                .take(4 * n)?
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect())
        }
        pub fn u64s(&mut self) -> Result<Vec<u64>, String> {
            let n = self.len(8)?;
            Ok(self
                .take(8 * n)?
                .chunks_exact(8)
                .map(|c| {
                    let mut a = [0u8; 8];
                    a.copy_from_slice(c);
                    u64::from_le_bytes(a)
                })
                .collect())
        }
    }
}

/// The last `k` ids of `recent`, oldest first, repeating the oldest at an
/// episode's start (as DrQ pads frame stacks).
fn stack_of(recent: &[u64], k: usize) -> Vec<u64> {
    let first = recent.first().copied().unwrap_or(NO_FRAME);
    let missing = k.saturating_sub(recent.len());
    std::iter::repeat_n(first, missing)
        .chain(recent.iter().copied().skip(recent.len().saturating_sub(k)))
        .collect()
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
                online.gather_into(&online.sample_rows(per_minibatch - half, rng), &mut out);
                p.gather_into(&p.sample_rows(half, rng), &mut out);
            }
            Some(p) => p.gather_into(&p.sample_rows(per_minibatch, rng), &mut out),
            None => online.gather_into(&online.sample_rows(per_minibatch, rng), &mut out),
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
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::StdRng;
    use shm_schemas::{FrameSource, FrameSourceDesc};

    fn state_spec(capacity: usize) -> ReplaySpec {
        ReplaySpec {
            capacity,
            obs_dim: 2,
            action_dim: 1,
            layout: FrameLayout::empty(),
            frame_stack: 3,
            min_episode_len: 16,
        }
    }

    fn filled(reward: f32, n: usize) -> Replay {
        let mut r = Replay::new(state_spec(100));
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
    fn the_ring_overwrites_the_oldest_and_checks_shapes() {
        let mut r = Replay::new(state_spec(3));
        for i in 0..5 {
            r.push(&[i as f32, 0.0], &[0.0], i as f32, &[0.0, 0.0], i == 4)
                .expect("fits");
        }
        assert_eq!(r.len(), 3);
        let mut rewards = r.rewards.clone();
        rewards.sort_by(f32::total_cmp);
        assert_eq!(rewards, vec![2.0, 3.0, 4.0]);
        assert_eq!(r.masks.iter().filter(|m| **m == 0.0).count(), 1);
        let err = r
            .push(&[0.0], &[0.0], 0.0, &[0.0, 0.0], false)
            .expect_err("shape");
        assert!(matches!(err, ReplayInsertError::Shape { field: "obs", .. }));
    }

    fn pixel_layout() -> FrameLayout {
        FrameLayout::new(&[
            FrameSourceDesc::new(FrameSource::ThirdPerson, 2, 2, 1),
            FrameSourceDesc::new(FrameSource::ThirdPersonGoal, 2, 2, 1),
        ])
        .expect("layout")
    }

    /// A transition whose frames are filled with `value` (episode e, step t).
    fn send(
        r: &mut Replay,
        actor: u32,
        episode: u64,
        step: u32,
        value: u8,
    ) -> Result<(), ReplayInsertError> {
        let mut h = TransitionHeader {
            actor_id: actor,
            episode,
            step,
            layout: pixel_layout(),
            ..TransitionHeader::default()
        };
        h.set_vectors(
            &[step as f32, 0.0],
            &[step as f32 + 1.0, 0.0],
            &[0.0],
            &[0.0],
        )
        .expect("fits");
        let mut payload = Vec::new();
        if step == 0 {
            h.flags = TransitionFlags::FIRST
                | TransitionFlags::INITIAL_FRAMES
                | TransitionFlags::GOAL_FRAMES;
            payload.extend_from_slice(&[value.wrapping_sub(1); 4]); // initial frame
            payload.extend_from_slice(&[200 + episode as u8; 4]); // goal
        }
        payload.extend_from_slice(&[value; 4]);
        r.insert(&h, &payload)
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

    #[test]
    fn frames_of_an_unseen_episode_start_are_refused() {
        let spec = ReplaySpec {
            capacity: 8,
            layout: pixel_layout(),
            ..state_spec(8)
        };
        let mut r = Replay::new(spec);
        let err = send(&mut r, 3, 7, 2, 5).expect_err("mid-episode");
        assert!(matches!(
            err,
            ReplayInsertError::MissingEpisodeStart {
                actor: 3,
                episode: 7,
                step: 2
            }
        ));
        assert!(r.is_empty());
    }

    #[test]
    fn replay_bytes_stay_within_five_percent_of_the_unique_frame_bytes() {
        let layout = FrameLayout::new(&[
            FrameSourceDesc::new(FrameSource::EgoFrontLeft, 128, 128, 3),
            FrameSourceDesc::new(FrameSource::EgoFrontRight, 128, 128, 3),
            FrameSourceDesc::new(FrameSource::ThirdPerson, 128, 128, 3),
            FrameSourceDesc::new(FrameSource::ThirdPersonGoal, 128, 128, 3),
        ])
        .expect("layout");
        let r = Replay::new(ReplaySpec {
            capacity: 100_000,
            obs_dim: 18,
            action_dim: 5,
            layout,
            frame_stack: 3,
            min_episode_len: 16,
        });
        let ratio = r.bytes_per_transition() / r.unique_frame_bytes_per_transition();
        assert!(
            ratio <= 1.05,
            "replay stores {ratio:.3}x the unique frame bytes"
        );
        // Stacking naively (3 frames for obs and next obs) would be about 6x.
        assert!(r.unique_frame_bytes_per_transition() > 3.0 * 128.0 * 128.0 * 3.0);
    }
}
