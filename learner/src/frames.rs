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
}
