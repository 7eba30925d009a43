//! Replay buffers: a fixed-capacity ring of transitions per data source
//! (online, prior), frames stored once (see [`crate::frames`]). RLPD's
//! symmetric sampling across the two sources is in [`sample_symmetric`]
//! (`sample.rs`); the checkpoint encoding of a buffer is in `codec.rs`.

use std::collections::HashMap;

use shm_schemas::{FrameLayout, TransitionFlags, TransitionHeader};

use crate::frames::{FrameGeometry, FrameRing};
use crate::nets::encoder::ImageSpec;

mod codec;
mod sample;
#[cfg(test)]
mod test_support;

pub use codec::ReplayDecodeError;
pub use sample::{Visible, sample_symmetric, sample_symmetric_within};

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

#[cfg(test)]
mod tests {
    use super::test_support::{pixel_layout, send, state_spec};
    use super::*;
    use shm_schemas::{FrameSource, FrameSourceDesc};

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
