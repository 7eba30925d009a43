//! Frame storage for replay: every uint8 frame set (all per-step image
//! sources of one time step) is stored once in a ring; a transition holds
//! only the ids of the frames its stacks need, and stacks are rebuilt by
//! index at sampling time. Goal frames are stored once per episode.
//!
//! Frame ids grow monotonically; id `f` lives in slot `f % slots`, and is
//! still valid while `f + slots > next id`. The ring holds more slots than
//! the transition buffer holds transitions (one extra per episode for its
//! initial frames, plus the stack depth), so a transition's frames live as
//! long as the transition does.

use shm_schemas::{FrameLayout, FrameSource};
use tch::Tensor;

use crate::nets::encoder::ImageSpec;

/// One ring of fixed-size uint8 records.
#[derive(Debug, Clone)]
pub struct FrameRing {
    record_bytes: usize,
    slots: usize,
    data: Vec<u8>,
    next_id: u64,
}

impl FrameRing {
    /// A ring of `slots` records of `record_bytes` each (allocated as used).
    pub fn new(record_bytes: usize, slots: usize) -> Self {
        Self {
            record_bytes,
            slots: slots.max(1),
            data: Vec::new(),
            next_id: 0,
        }
    }

    /// Stores a record; returns its id.
    pub fn push(&mut self, record: &[u8]) -> u64 {
        debug_assert_eq!(record.len(), self.record_bytes);
        let id = self.next_id;
        let slot = (id % self.slots as u64) as usize;
        let start = slot * self.record_bytes;
        if self.data.len() < start + self.record_bytes {
            self.data.resize(start + self.record_bytes, 0);
        }
        self.data[start..start + self.record_bytes].copy_from_slice(record);
        self.next_id += 1;
        id
    }

    /// The record `id`, if it has not been overwritten.
    pub fn get(&self, id: u64) -> Option<&[u8]> {
        if id >= self.next_id || id + (self.slots as u64) < self.next_id {
            return None;
        }
        let start = (id % self.slots as u64) as usize * self.record_bytes;
        self.data.get(start..start + self.record_bytes)
    }

    /// The stored bytes and the next id, for checkpoints.
    pub fn raw(&self) -> (&[u8], u64) {
        (&self.data, self.next_id)
    }

    /// Restores what [`FrameRing::raw`] returned.
    pub fn restore(&mut self, data: Vec<u8>, next_id: u64) -> Result<(), String> {
        if data.len() > self.capacity_bytes()
            || (self.record_bytes > 0 && !data.len().is_multiple_of(self.record_bytes))
        {
            return Err(format!(
                "frame ring of {} bytes does not fit {} slots of {} bytes",
                data.len(),
                self.slots,
                self.record_bytes
            ));
        }
        self.data = data;
        self.next_id = next_id;
        Ok(())
    }

    /// Bytes this ring holds when full.
    pub fn capacity_bytes(&self) -> usize {
        self.slots * self.record_bytes
    }

    /// Bytes allocated so far.
    pub fn allocated_bytes(&self) -> usize {
        self.data.len()
    }
}

/// Where each source's frame sits inside one frame set.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SourceSlice {
    /// The source.
    pub source: FrameSource,
    /// Byte offset in the set.
    pub offset: usize,
    /// Width, height, channels (HWC on the wire).
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Channels per pixel.
    pub channels: usize,
}

/// The per-step and goal sources of a layout, with their offsets.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameGeometry {
    /// Per-step sources in payload order.
    pub step: Vec<SourceSlice>,
    /// Goal sources in payload order.
    pub goal: Vec<SourceSlice>,
    /// Bytes of one per-step frame set.
    pub step_bytes: usize,
    /// Bytes of the goal frames.
    pub goal_bytes: usize,
}

impl FrameGeometry {
    /// The geometry of `layout`.
    pub fn new(layout: &FrameLayout) -> Self {
        let mut step = Vec::new();
        let mut goal = Vec::new();
        let (mut step_off, mut goal_off) = (0, 0);
        for d in layout.sources() {
            let Ok(source) = FrameSource::try_from(d.source) else {
                continue;
            };
            let (list, off) = if source.is_goal() {
                (&mut goal, &mut goal_off)
            } else {
                (&mut step, &mut step_off)
            };
            list.push(SourceSlice {
                source,
                offset: *off,
                width: d.width_px as usize,
                height: d.height_px as usize,
                channels: d.channels as usize,
            });
            *off += d.frame_bytes();
        }
        Self {
            step,
            goal,
            step_bytes: step_off,
            goal_bytes: goal_off,
        }
    }

    /// Whether the layout has no frames at all.
    pub fn is_empty(&self) -> bool {
        self.step.is_empty() && self.goal.is_empty()
    }

    /// The encoder inputs of this layout with `frame_stack` frames per
    /// per-step source: per-step sources in payload order (channels x
    /// stack), then goal sources (one frame each). Replay batches and
    /// [`FrameStacker`] produce images in this order.
    pub fn image_specs(&self, frame_stack: usize) -> Vec<ImageSpec> {
        let stack = frame_stack as i64;
        self.step
            .iter()
            .map(|s| ImageSpec {
                channels: s.channels as i64 * stack,
                size: s.height as i64,
            })
            .chain(self.goal.iter().map(|s| ImageSpec {
                channels: s.channels as i64,
                size: s.height as i64,
            }))
            .collect()
    }
}

/// `[k, h, w, c]` uint8 HWC frames (oldest first) as one `[1, k*c, h, w]`
/// tensor, the layout replay batches use.
pub fn stacked_frames(bytes: &[u8], k: usize, source: &SourceSlice) -> Tensor {
    let (h, w, c) = (
        source.height as i64,
        source.width as i64,
        source.channels as i64,
    );
    let rows = (bytes.len() / (k * source.width * source.height * source.channels).max(1)) as i64;
    Tensor::from_slice(bytes)
        .view([rows, k as i64, h, w, c])
        .permute([0, 1, 4, 2, 3])
        .reshape([rows, k as i64 * c, h, w])
}

/// The acting side of frame stacks: the last `frame_stack` frame sets of
/// the episode (the first repeated while fewer have been seen, as replay
/// pads them) and the episode's goal frames, as the policy's image inputs.
#[derive(Debug, Clone)]
pub struct FrameStacker {
    geometry: FrameGeometry,
    frame_stack: usize,
    recent: std::collections::VecDeque<Vec<u8>>,
    goal: Vec<u8>,
}

/// A frame set of the wrong size.
#[derive(Debug, thiserror::Error)]
#[error("{what}: {got} bytes, the layout needs {expected}")]
pub struct FrameSizeError {
    /// Which frames.
    pub what: &'static str,
    /// Bytes given.
    pub got: usize,
    /// Bytes the layout needs.
    pub expected: usize,
}

impl FrameStacker {
    /// A stacker for `layout` with `frame_stack` frames per source.
    pub fn new(layout: &FrameLayout, frame_stack: usize) -> Self {
        Self {
            geometry: FrameGeometry::new(layout),
            frame_stack: frame_stack.max(1),
            recent: std::collections::VecDeque::new(),
            goal: Vec::new(),
        }
    }

    /// Starts an episode with its first frame set and its goal frames.
    pub fn start(&mut self, initial: &[u8], goal: &[u8]) -> Result<(), FrameSizeError> {
        self.start_parts(&[initial.to_vec()], &[goal.to_vec()])
    }

    /// Adds the newest frame set.
    pub fn push(&mut self, set: &[u8]) -> Result<(), FrameSizeError> {
        self.push_owned(set.to_vec())
    }

    /// Adds the newest frame set, given as one buffer per source in
    /// payload order (as the frames arrived); the stack keeps one copy.
    pub fn push_parts(&mut self, parts: &[Vec<u8>]) -> Result<(), FrameSizeError> {
        self.push_owned(parts.concat())
    }

    /// Starts an episode from parts (see [`FrameStacker::push_parts`]).
    pub fn start_parts(
        &mut self,
        initial: &[Vec<u8>],
        goal: &[Vec<u8>],
    ) -> Result<(), FrameSizeError> {
        let goal = goal.concat();
        check("goal frames", goal.len(), self.geometry.goal_bytes)?;
        self.recent.clear();
        self.push_parts(initial)?;
        self.goal = goal;
        Ok(())
    }

    fn push_owned(&mut self, set: Vec<u8>) -> Result<(), FrameSizeError> {
        check("frame set", set.len(), self.geometry.step_bytes)?;
        self.recent.push_back(set);
        while self.recent.len() > self.frame_stack {
            self.recent.pop_front();
        }
        Ok(())
    }

    /// The image inputs `[1, C, H, W]` (uint8) in [`FrameGeometry::image_specs`] order.
    pub fn images(&self) -> Vec<Tensor> {
        let k = self.frame_stack;
        let missing = k.saturating_sub(self.recent.len());
        let mut out = Vec::with_capacity(self.geometry.step.len() + self.geometry.goal.len());
        for source in &self.geometry.step {
            let bytes = source.width * source.height * source.channels;
            let mut stack = Vec::with_capacity(k * bytes);
            let first = self.recent.front();
            for set in std::iter::repeat_n(first, missing).chain(self.recent.iter().map(Some)) {
                match set {
                    Some(set) => {
                        stack.extend_from_slice(&set[source.offset..source.offset + bytes])
                    }
                    None => stack.resize(stack.len() + bytes, 0),
                }
            }
            out.push(stacked_frames(&stack, k, source));
        }
        for source in &self.geometry.goal {
            let bytes = source.width * source.height * source.channels;
            let frame = self
                .goal
                .get(source.offset..source.offset + bytes)
                .map_or_else(|| vec![0; bytes], <[u8]>::to_vec);
            out.push(stacked_frames(&frame, 1, source));
        }
        out
    }
}

fn check(what: &'static str, got: usize, expected: usize) -> Result<(), FrameSizeError> {
    if got == expected {
        Ok(())
    } else {
        Err(FrameSizeError {
            what,
            got,
            expected,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ring_ids_expire_after_a_lap() {
        let mut ring = FrameRing::new(2, 3);
        let ids: Vec<u64> = (0..5u8).map(|i| ring.push(&[i, i])).collect();
        assert_eq!(ids, vec![0, 1, 2, 3, 4]);
        assert_eq!(ring.get(0), None);
        assert_eq!(ring.get(1), None);
        assert_eq!(ring.get(2), Some(&[2u8, 2][..]));
        assert_eq!(ring.get(4), Some(&[4u8, 4][..]));
        assert_eq!(ring.get(5), None);
        assert_eq!(ring.capacity_bytes(), 6);
    }

    #[test]
    fn the_acting_stack_pads_with_the_first_frame_and_keeps_the_newest() {
        use shm_schemas::FrameSourceDesc;
        let layout = FrameLayout::new(&[
            FrameSourceDesc::new(FrameSource::EgoFrontLeft, 2, 2, 3),
            FrameSourceDesc::new(FrameSource::ThirdPerson, 2, 2, 3),
            FrameSourceDesc::new(FrameSource::ThirdPersonGoal, 2, 2, 3),
        ])
        .expect("layout");
        let mut stacker = FrameStacker::new(&layout, 3);
        // A frame set: 12 bytes of ego, then 12 of third person.
        let set = |v: u8| {
            let mut s = vec![v; 12];
            s.extend(vec![v + 100; 12]);
            s
        };
        stacker.start(&set(1), &[7; 12]).expect("start");
        let images = stacker.images();
        assert_eq!(images.len(), 3);
        assert_eq!(images[0].size(), vec![1, 9, 2, 2]);
        assert_eq!(images[2].size(), vec![1, 3, 2, 2]);
        let values = |t: &Tensor| Vec::<u8>::try_from(t.flatten(0, -1)).expect("bytes");
        assert!(
            values(&images[0]).iter().all(|&b| b == 1),
            "padded with the first frame"
        );
        assert!(values(&images[2]).iter().all(|&b| b == 7));
        for v in 2..=4 {
            stacker.push(&set(v)).expect("push");
        }
        // Oldest first: frames 2, 3, 4; channel block f*3..f*3+3 is frame f.
        let third = values(&stacker.images()[1]);
        for (f, expected) in [102u8, 103, 104].into_iter().enumerate() {
            assert!(
                third[f * 12..(f + 1) * 12].iter().all(|&b| b == expected),
                "frame {f}: {:?}",
                &third[f * 12..(f + 1) * 12]
            );
        }
        assert_eq!(
            FrameGeometry::new(&layout).image_specs(3),
            vec![
                ImageSpec {
                    channels: 9,
                    size: 2
                },
                ImageSpec {
                    channels: 9,
                    size: 2
                },
                ImageSpec {
                    channels: 3,
                    size: 2
                }
            ]
        );
        let err = stacker.push(&[0; 5]).expect_err("wrong size");
        assert!(err.to_string().contains("5 bytes"), "{err}");
    }
}
