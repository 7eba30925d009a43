//! A transition's payload written in place into the shared-memory sample
//! it goes out in ([`crate::TransitionPublisher::loan`] and
//! [`crate::TransitionPublisher::send_loaned`]).

use std::mem::MaybeUninit;

use iceoryx2::prelude::*;
use iceoryx2::sample_mut::SampleMut;
use iceoryx2::sample_mut_uninit::SampleMutUninit;

use crate::transition::TransitionHeader;

type Uninit = SampleMutUninit<ipc::Service, [MaybeUninit<u8>], TransitionHeader>;

/// A transition's payload in a loaned shared-memory sample, written in
/// place, frame after frame, in the order the [`crate::transition`] docs
/// give ([`crate::TransitionPublisher::loan`]).
pub struct LoanedPayload {
    sample: Uninit,
    written: usize,
}

/// A frame that does not fit in what is left of a [`LoanedPayload`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("a {frame}-byte frame does not fit: {written} of the payload's {len} bytes are written")]
pub struct PayloadOverflow {
    /// The frame's bytes.
    pub frame: usize,
    /// Bytes already written.
    pub written: usize,
    /// The payload's size.
    pub len: usize,
}

impl std::fmt::Debug for LoanedPayload {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LoanedPayload")
            .field("len", &self.len())
            .field("written", &self.written)
            .finish()
    }
}

impl LoanedPayload {
    pub(crate) fn new(sample: Uninit) -> Self {
        Self { sample, written: 0 }
    }

    /// The payload's size (the transition's frames, all of them).
    pub fn len(&self) -> usize {
        self.sample.payload().len()
    }

    /// Whether the transition carries no frames (the state profile).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Bytes written so far.
    pub fn written(&self) -> usize {
        self.written
    }

    /// The next `frame` bytes, not yet counted as written.
    fn room(&mut self, frame: usize) -> Result<&mut [MaybeUninit<u8>], PayloadOverflow> {
        let (written, len) = (self.written, self.len());
        if frame > len - written {
            return Err(PayloadOverflow {
                frame,
                written,
                len,
            });
        }
        Ok(&mut self.sample.payload_mut()[written..written + frame])
    }

    /// Writes the next frame (a frame as received) into shared memory.
    pub fn push(&mut self, frame: &[u8]) -> Result<(), PayloadOverflow> {
        self.room(frame.len())?.write_copy_of_slice(frame);
        self.written += frame.len();
        Ok(())
    }

    /// Writes the next `len` bytes in place, byte `i` of the frame being
    /// `pixel(i)` (a frame produced straight into shared memory).
    pub fn push_with(
        &mut self,
        len: usize,
        mut pixel: impl FnMut(usize) -> u8,
    ) -> Result<(), PayloadOverflow> {
        for (i, b) in self.room(len)?.iter_mut().enumerate() {
            b.write(pixel(i));
        }
        // Counted once all are written (a panicking `pixel` counts none).
        self.written += len;
        Ok(())
    }

    fn complete(&self) -> bool {
        self.written == self.len()
    }

    /// The whole payload, once every byte is written.
    pub fn bytes(&self) -> Option<&[u8]> {
        if !self.complete() {
            return None;
        }
        let payload = self.sample.payload();
        // SAFETY: `written` grows only by what `push` or `push_with` wrote,
        // from the start, in order: the first `written` bytes, here the
        // whole payload, are initialised.
        Some(unsafe { &*(std::ptr::from_ref(payload) as *const [u8]) })
    }

    /// The sample, ready to send, once every byte is written.
    pub(crate) fn into_sample(self) -> Option<SampleMut<ipc::Service, [u8], TransitionHeader>> {
        if !self.complete() {
            return None;
        }
        // SAFETY: as in `bytes`: the whole payload is initialised.
        Some(unsafe { self.sample.assume_init() })
    }
}
