//! A replay buffer's checkpoint encoding: its arrays, frame rings and
//! episode cursors as length-prefixed little-endian arrays. The spec itself
//! is not stored, so decoding checks every array against the configured one.
//! Checkpoints already written depend on these bytes: the format is pinned
//! by `the_encoding_is_unchanged` below.

use super::{EpisodeCursor, Replay, ReplaySpec};

/// Why checkpointed replay bytes could not be loaded into a buffer.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ReplayDecodeError {
    /// The data stops before a value or array it announces.
    #[error("replay data ends early in {field}: needs {needed} more bytes, {left} left")]
    Truncated {
        /// What was being read.
        field: &'static str,
        /// Bytes the value needs.
        needed: usize,
        /// Bytes that remain.
        left: usize,
    },
    /// An array length whose size in bytes does not even fit in memory
    /// (corrupt data rather than a short file).
    #[error("replay {field} claims {len} items, more than the limit of {limit}")]
    LengthTooLarge {
        /// Which array.
        field: &'static str,
        /// Stored item count.
        len: u64,
        /// Largest count whose byte size is addressable.
        limit: u64,
    },
    /// An episode cursor's actor id is not a `u32`.
    #[error("replay cursor actor id {value} does not fit in 32 bits")]
    ActorId {
        /// The stored id.
        value: u64,
    },
    /// A frame ring's bytes do not fit the ring the configured layout needs.
    #[error("replay {ring} ring: {reason}")]
    FrameRing {
        /// Which ring (`frames` or `goal_frames`).
        ring: &'static str,
        /// What the ring said.
        reason: String,
    },
    /// More transitions than the configured capacity.
    #[error("replay holds {len} transitions, more than its capacity of {capacity}")]
    TooMany {
        /// Stored transition count.
        len: usize,
        /// Configured capacity.
        capacity: usize,
    },
    /// An array's length disagrees with the transition count times the
    /// configured size (the buffer was written under another spec).
    #[error("replay {field} holds {stored} values, the configured sizes need {expected}")]
    Mismatch {
        /// Which array.
        field: &'static str,
        /// Stored length.
        stored: usize,
        /// Length the configured spec gives.
        expected: usize,
    },
    /// The ring's write position lies outside the configured capacity.
    #[error("replay write position {next} is outside its capacity of {capacity}")]
    NextOutOfRange {
        /// Stored position.
        next: usize,
        /// Configured capacity.
        capacity: usize,
    },
    /// Bytes remain after the last cursor.
    #[error("replay data has {n} bytes after its end")]
    TrailingBytes {
        /// How many.
        n: usize,
    },
}

impl Replay {
    /// Appends this buffer's contents to `out` (little-endian arrays).
    pub fn encode(&self, out: &mut Vec<u8>) {
        let mut w = Writer(out);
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
        // Sorted so that equal buffers encode to equal bytes.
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
    pub fn decode(spec: ReplaySpec, bytes: &[u8]) -> Result<Self, ReplayDecodeError> {
        let mut r = Self::new(spec);
        let mut c = Reader::new(bytes);
        r.len = c.u64("len")? as usize;
        r.next = c.u64("next")? as usize;
        r.obs = c.f32s("obs")?;
        r.next_obs = c.f32s("next_obs")?;
        r.actions = c.f32s("actions")?;
        r.rewards = c.f32s("rewards")?;
        r.masks = c.f32s("masks")?;
        r.obs_frames = c.u64s("obs_frames")?;
        r.next_frames = c.u64s("next_frames")?;
        r.goals = c.u64s("goals")?;
        for (name, ring) in [
            ("frames", &mut r.frames),
            ("goal_frames", &mut r.goal_frames),
        ] {
            let next_id = c.u64(name)?;
            let data = c.bytes(name)?;
            ring.restore(data, next_id)
                .map_err(|reason| ReplayDecodeError::FrameRing { ring: name, reason })?;
        }
        for _ in 0..c.u64("cursors")? {
            let value = c.u64("cursor actor")?;
            let actor = u32::try_from(value).map_err(|_| ReplayDecodeError::ActorId { value })?;
            let episode = c.u64("cursor episode")?;
            let goal = c.u64("cursor goal")?;
            let recent = c.u64s("cursor frames")?;
            r.cursors.insert(
                actor,
                EpisodeCursor {
                    episode,
                    recent,
                    goal,
                },
            );
        }
        r.check_sizes()?;
        if !c.rest.is_empty() {
            return Err(ReplayDecodeError::TrailingBytes { n: c.rest.len() });
        }
        Ok(r)
    }

    /// Sampling and insertion index these arrays by `len` and the spec
    /// without further checks, so a buffer that disagrees must not load.
    fn check_sizes(&self) -> Result<(), ReplayDecodeError> {
        let s = &self.spec;
        if self.len > s.capacity {
            return Err(ReplayDecodeError::TooMany {
                len: self.len,
                capacity: s.capacity,
            });
        }
        for (field, stored, per_row) in [
            ("obs", self.obs.len(), s.obs_dim),
            ("next_obs", self.next_obs.len(), s.obs_dim),
            ("actions", self.actions.len(), s.action_dim),
            ("rewards", self.rewards.len(), 1),
            ("masks", self.masks.len(), 1),
            ("obs_frames", self.obs_frames.len(), s.frame_stack),
            ("next_frames", self.next_frames.len(), s.frame_stack),
            ("goals", self.goals.len(), 1),
        ] {
            let expected = self.len * per_row;
            if stored != expected {
                return Err(ReplayDecodeError::Mismatch {
                    field,
                    stored,
                    expected,
                });
            }
        }
        if self.next >= s.capacity {
            return Err(ReplayDecodeError::NextOutOfRange {
                next: self.next,
                capacity: s.capacity,
            });
        }
        Ok(())
    }
}

struct Writer<'a>(&'a mut Vec<u8>);

impl Writer<'_> {
    fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn bytes(&mut self, v: &[u8]) {
        self.u64(v.len() as u64);
        self.0.extend_from_slice(v);
    }
    fn f32s(&mut self, v: &[f32]) {
        self.u64(v.len() as u64);
        for x in v {
            self.0.extend_from_slice(&x.to_le_bytes());
        }
    }
    fn u64s(&mut self, v: &[u64]) {
        self.u64(v.len() as u64);
        for x in v {
            self.0.extend_from_slice(&x.to_le_bytes());
        }
    }
}

struct Reader<'a> {
    rest: &'a [u8],
}

impl<'a> Reader<'a> {
    fn new(bytes: &'a [u8]) -> Self {
        Self { rest: bytes }
    }
    fn take(&mut self, field: &'static str, n: usize) -> Result<&'a [u8], ReplayDecodeError> {
        if n > self.rest.len() {
            return Err(ReplayDecodeError::Truncated {
                field,
                needed: n,
                left: self.rest.len(),
            });
        }
        let (head, tail) = self.rest.split_at(n);
        self.rest = tail;
        Ok(head)
    }
    fn u64(&mut self, field: &'static str) -> Result<u64, ReplayDecodeError> {
        let b = self.take(field, 8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }
    /// An array's item count, checked against the data before anything is
    /// allocated for it, so a corrupt length cannot ask for terabytes.
    fn len(&mut self, field: &'static str, width: usize) -> Result<usize, ReplayDecodeError> {
        let len = self.u64(field)?;
        let limit = usize::MAX / width;
        let n = usize::try_from(len).ok().filter(|n| *n <= limit).ok_or(
            ReplayDecodeError::LengthTooLarge {
                field,
                len,
                limit: limit as u64,
            },
        )?;
        if n * width > self.rest.len() {
            return Err(ReplayDecodeError::Truncated {
                field,
                needed: n * width,
                left: self.rest.len(),
            });
        }
        Ok(n)
    }
    fn bytes(&mut self, field: &'static str) -> Result<Vec<u8>, ReplayDecodeError> {
        let n = self.len(field, 1)?;
        Ok(self.take(field, n)?.to_vec())
    }
    fn f32s(&mut self, field: &'static str) -> Result<Vec<f32>, ReplayDecodeError> {
        let n = self.len(field, 4)?;
        Ok(self
            .take(field, 4 * n)?
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }
    fn u64s(&mut self, field: &'static str) -> Result<Vec<u64>, ReplayDecodeError> {
        let n = self.len(field, 8)?;
        Ok(self
            .take(field, 8 * n)?
            .chunks_exact(8)
            .map(|c| {
                let mut a = [0u8; 8];
                a.copy_from_slice(c);
                u64::from_le_bytes(a)
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand::rngs::StdRng;
    use tch::{Device, Tensor};

    use super::super::test_support::{pixel_layout, send, state_spec};
    use super::*;
    use crate::replay::sample_symmetric;

    /// Two interleaved actors in a 4-slot ring that has wrapped, so the
    /// encoding covers overwritten rows, frame rings and two cursors.
    fn pixel_buffer() -> Replay {
        let spec = ReplaySpec {
            capacity: 4,
            layout: pixel_layout(),
            ..state_spec(4)
        };
        let mut r = Replay::new(spec);
        for step in 0..3u32 {
            for actor in [5u32, 2] {
                send(&mut r, actor, 1, step, (10 * step + actor) as u8).expect("insert");
            }
        }
        r
    }

    fn encoded(r: &Replay) -> Vec<u8> {
        let mut out = Vec::new();
        r.encode(&mut out);
        out
    }

    fn state_buffer(capacity: usize, n: usize) -> Replay {
        let mut r = Replay::new(state_spec(capacity));
        for i in 0..n {
            r.push(&[i as f32, 1.0], &[0.5], i as f32, &[1.0, i as f32], i == 1)
                .expect("fits");
        }
        r
    }

    #[test]
    fn a_round_trip_keeps_every_field_and_samples_alike() {
        let r = pixel_buffer();
        assert_eq!((r.len(), r.next), (4, 2), "the ring wrapped");
        let bytes = encoded(&r);
        let back = Replay::decode(r.spec().clone(), &bytes).expect("decodes");
        assert_eq!(encoded(&back), bytes);
        assert_eq!((back.len, back.next), (r.len, r.next));
        assert_eq!(back.obs, r.obs);
        assert_eq!(back.next_obs, r.next_obs);
        assert_eq!(back.actions, r.actions);
        assert_eq!(back.rewards, r.rewards);
        assert_eq!(back.masks, r.masks);
        assert_eq!(back.obs_frames, r.obs_frames);
        assert_eq!(back.next_frames, r.next_frames);
        assert_eq!(back.goals, r.goals);
        assert_eq!(back.frames.raw(), r.frames.raw());
        assert_eq!(back.goal_frames.raw(), r.goal_frames.raw());
        assert_eq!(back.cursors.len(), 2);
        for (actor, c) in &r.cursors {
            let b = &back.cursors[actor];
            assert_eq!(
                (b.episode, b.goal, &b.recent),
                (c.episode, c.goal, &c.recent)
            );
        }
        let sample = |buffer: &Replay| {
            let mut rng = StdRng::seed_from_u64(7);
            sample_symmetric(buffer, None, 64, 2, &mut rng, Device::Cpu).expect("data")
        };
        let (a, b) = (sample(&r), sample(&back));
        let same = |x: &Tensor, y: &Tensor| x.equal(y);
        assert!(same(&a.obs.vectors, &b.obs.vectors));
        assert!(same(&a.next_obs.vectors, &b.next_obs.vectors));
        assert!(same(&a.rewards, &b.rewards));
        assert_eq!(a.obs.images.len(), 2);
        for (x, y) in a.obs.images.iter().zip(&b.obs.images) {
            assert!(same(x, y));
        }
        for (x, y) in a.next_obs.images.iter().zip(&b.next_obs.images) {
            assert!(same(x, y));
        }
        // A buffer that can also take new transitions where it stopped.
        let mut back = back;
        send(&mut back, 5, 1, 3, 99).expect("the cursor was restored");
    }

    #[test]
    fn the_encoding_is_unchanged() {
        // The layout, spelled out, for one terminal transition.
        let u = |v: u64| v.to_le_bytes().to_vec();
        let f = |v: &[f32]| {
            let mut out = u(v.len() as u64);
            v.iter()
                .for_each(|x| out.extend_from_slice(&x.to_le_bytes()));
            out
        };
        let none = [u(3), u(u64::MAX), u(u64::MAX), u(u64::MAX)].concat();
        let expected = [
            u(1),                         // len
            u(1),                         // next
            f(&[1.0, 2.0]),               // obs
            f(&[4.0, 5.0]),               // next_obs
            f(&[0.5]),                    // actions
            f(&[3.0]),                    // rewards
            f(&[0.0]),                    // masks: terminal
            none.clone(),                 // obs_frames
            none,                         // next_frames
            [u(1), u(u64::MAX)].concat(), // goals
            [u(0), u(0)].concat(),        // frame ring: next id, no bytes
            [u(0), u(0)].concat(),        // goal ring
            u(0),                         // no cursors
        ]
        .concat();
        let mut r = Replay::new(state_spec(3));
        r.push(&[1.0, 2.0], &[0.5], 3.0, &[4.0, 5.0], true)
            .expect("fits");
        assert_eq!(encoded(&r), expected);
        // Recorded from the encoder before it moved into this module.
        let bytes = encoded(&pixel_buffer());
        assert_eq!((bytes.len(), crc32fast::hash(&bytes)), (608, 0x7f7f_6df0));
    }

    #[test]
    fn every_cut_of_the_data_is_refused_as_truncated() {
        let r = pixel_buffer();
        let bytes = encoded(&r);
        for cut in 0..bytes.len() {
            match Replay::decode(r.spec().clone(), &bytes[..cut]) {
                Err(ReplayDecodeError::Truncated { needed, left, .. }) => {
                    assert!(needed > left, "cut at {cut}: needs {needed}, {left} left");
                }
                other => panic!("cut at {cut} of {}: {other:?}", bytes.len()),
            }
        }
        let err = Replay::decode(r.spec().clone(), &bytes[..3]).expect_err("cut");
        assert_eq!(
            err.to_string(),
            "replay data ends early in len: needs 8 more bytes, 3 left"
        );
    }

    #[test]
    fn trailing_bytes_are_refused() {
        let r = state_buffer(8, 3);
        let mut bytes = encoded(&r);
        bytes.extend_from_slice(&[0, 1, 2]);
        let err = Replay::decode(r.spec().clone(), &bytes).expect_err("trailing");
        assert_eq!(err, ReplayDecodeError::TrailingBytes { n: 3 });
        assert!(err.to_string().contains('3'));
    }

    #[test]
    fn a_spec_mismatch_names_the_field() {
        let r = state_buffer(8, 3);
        let bytes = encoded(&r);
        let decode = |spec: ReplaySpec| Replay::decode(spec, &bytes).expect_err("mismatch");
        let err = decode(ReplaySpec {
            obs_dim: 3,
            ..state_spec(8)
        });
        assert_eq!(
            err,
            ReplayDecodeError::Mismatch {
                field: "obs",
                stored: 6,
                expected: 9
            }
        );
        assert_eq!(
            err.to_string(),
            "replay obs holds 6 values, the configured sizes need 9"
        );
        let err = decode(ReplaySpec {
            action_dim: 2,
            ..state_spec(8)
        });
        assert!(matches!(
            err,
            ReplayDecodeError::Mismatch {
                field: "actions",
                stored: 3,
                expected: 6
            }
        ));
        let err = decode(ReplaySpec {
            frame_stack: 2,
            ..state_spec(8)
        });
        assert!(matches!(
            err,
            ReplayDecodeError::Mismatch {
                field: "obs_frames",
                stored: 9,
                expected: 6
            }
        ));
        let err = decode(state_spec(2));
        assert_eq!(
            err,
            ReplayDecodeError::TooMany {
                len: 3,
                capacity: 2
            }
        );
        // Frames from a pixel layout do not fit a state-only one.
        let pixels = pixel_buffer();
        let err = Replay::decode(state_spec(4), &encoded(&pixels)).expect_err("layout");
        assert!(
            matches!(err, ReplayDecodeError::FrameRing { ring: "frames", .. }),
            "{err:?}"
        );
    }

    #[test]
    fn corrupt_values_are_refused_with_the_value() {
        let r = state_buffer(3, 1);
        let bytes = encoded(&r);
        let spec = r.spec().clone();
        let mut next = bytes.clone();
        next[8..16].copy_from_slice(&3u64.to_le_bytes());
        assert_eq!(
            Replay::decode(spec.clone(), &next).expect_err("next"),
            ReplayDecodeError::NextOutOfRange {
                next: 3,
                capacity: 3
            }
        );
        let mut huge = bytes.clone();
        huge[16..24].copy_from_slice(&u64::MAX.to_le_bytes());
        assert_eq!(
            Replay::decode(spec.clone(), &huge).expect_err("length"),
            ReplayDecodeError::LengthTooLarge {
                field: "obs",
                len: u64::MAX,
                limit: (usize::MAX / 4) as u64
            }
        );
        // The cursor count is the last word; give it one cursor of actor 2^32.
        let mut cursor = bytes;
        let n = cursor.len();
        cursor[n - 8..].copy_from_slice(&1u64.to_le_bytes());
        for word in [1u64 << 32, 0, 0, 0] {
            cursor.extend_from_slice(&word.to_le_bytes());
        }
        assert_eq!(
            Replay::decode(spec, &cursor).expect_err("actor"),
            ReplayDecodeError::ActorId { value: 1 << 32 }
        );
    }
}
