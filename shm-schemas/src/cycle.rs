//! Goal-cycle coordination between the learning robot and the resetting
//! robot (the sweeping task's bag reset), as small fixed-size messages.

use iceoryx2::prelude::ZeroCopySend;

use crate::SCHEMA_VERSION;

/// What a cycle message announces.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum CycleKind {
    /// The learner robot finished its episodes for this goal; the object
    /// needs a reset. Carries the last detected object position.
    NeedsReset = 1,
    /// The resetting robot has put the object back.
    ResetDone = 2,
    /// The resetting robot gave up on this reset (it says why in its log).
    ResetFailed = 3,
    /// A robot switched to a new goal of the goal cycle.
    GoalSwitched = 4,
}

impl CycleKind {
    /// The kind for a wire code, or `None` for an unknown code.
    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            1 => Some(Self::NeedsReset),
            2 => Some(Self::ResetDone),
            3 => Some(Self::ResetFailed),
            4 => Some(Self::GoalSwitched),
            _ => None,
        }
    }
}

/// One cycle message.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("autopractice::CycleMessage")]
#[repr(C)]
pub struct CycleMessage {
    /// Must equal [`SCHEMA_VERSION`].
    pub schema_version: u32,
    /// A [`CycleKind`] code.
    pub kind: u32,
    /// Actor id of the sender.
    pub sender_id: u32,
    /// Index of the goal in the goal cycle this message is about.
    pub goal_index: u32,
    /// Goal-cycle counter of the sender; a reply repeats the request's.
    pub cycle: u64,
    /// Host monotonic time at send.
    pub sent_ns: u64,
    /// Last known object position in the playpen frame (NaN if unknown).
    pub object_x_m: f32,
    /// See `object_x_m`.
    pub object_y_m: f32,
}

impl Default for CycleMessage {
    fn default() -> Self {
        Self::new(CycleKind::GoalSwitched, 0, 0, 0)
    }
}

impl CycleMessage {
    /// A message of `kind` from `sender_id` about goal-cycle `cycle`.
    pub fn new(kind: CycleKind, sender_id: u32, cycle: u64, goal_index: u32) -> Self {
        Self {
            schema_version: SCHEMA_VERSION,
            kind: kind as u32,
            sender_id,
            goal_index,
            cycle,
            sent_ns: 0,
            object_x_m: f32::NAN,
            object_y_m: f32::NAN,
        }
    }

    /// The message's kind, or `None` for an unknown code.
    pub fn kind(&self) -> Option<CycleKind> {
        CycleKind::from_code(self.kind)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_is_stable() {
        assert_eq!(size_of::<CycleMessage>(), 40);
    }

    #[test]
    fn kinds_round_trip() {
        for kind in [
            CycleKind::NeedsReset,
            CycleKind::ResetDone,
            CycleKind::ResetFailed,
            CycleKind::GoalSwitched,
        ] {
            assert_eq!(CycleKind::from_code(kind as u32), Some(kind));
            assert_eq!(CycleMessage::new(kind, 1, 2, 3).kind(), Some(kind));
        }
        assert_eq!(CycleKind::from_code(0), None);
    }
}
