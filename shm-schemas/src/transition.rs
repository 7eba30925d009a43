//! The transition message: a fixed-size `#[repr(C)]` header and the new
//! observation's uint8 frames as a `[u8]` payload.
//!
//! Payload order, by [`FrameLayout`] source order within each block:
//! 1. if [`TransitionFlags::INITIAL_FRAMES`]: every per-step source of the
//!    episode's initial observation (first transition of an episode only);
//! 2. if [`TransitionFlags::GOAL_FRAMES`]: every goal source (once per
//!    episode, with the first transition);
//! 3. always: every per-step source of the new observation.
//!
//! Each frame travels once; the learner rebuilds frame stacks by index
//! within the episode.

use iceoryx2::prelude::ZeroCopySend;

use crate::{MAX_ACTION_DIM, MAX_FRAME_SOURCES, MAX_OBS_DIM, SCHEMA_VERSION};

/// Which controller produced a transition's action.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Controller {
    /// The behaviour prior alone.
    Prior = 0,
    /// The learned policy alone.
    Policy = 1,
    /// Prior action plus policy action, clipped.
    Residual = 2,
}

impl TryFrom<u8> for Controller {
    type Error = TransitionInvalid;

    fn try_from(code: u8) -> Result<Self, Self::Error> {
        match code {
            0 => Ok(Self::Prior),
            1 => Ok(Self::Policy),
            2 => Ok(Self::Residual),
            other => Err(TransitionInvalid::UnknownController(other)),
        }
    }
}

/// Bit flags of a transition.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[repr(C)]
pub struct TransitionFlags(pub u8);

impl TransitionFlags {
    /// First transition of an episode.
    pub const FIRST: Self = Self(1);
    /// The episode ended in a terminal state (no bootstrapping).
    pub const TERMINAL: Self = Self(1 << 1);
    /// The episode was cut short (time limit or a failure); bootstrap.
    pub const TRUNCATED: Self = Self(1 << 2);
    /// The payload starts with the initial observation's per-step frames.
    pub const INITIAL_FRAMES: Self = Self(1 << 3);
    /// The payload carries the episode's goal frames.
    pub const GOAL_FRAMES: Self = Self(1 << 4);
    /// The episode succeeded (set on its last transition, from the reward
    /// server's verdict).
    pub const SUCCESS: Self = Self(1 << 5);
    /// Belongs in the learner's prior-data buffer (episodes of the prior
    /// collected for RLPD's symmetric sampling), not the online buffer.
    pub const PRIOR_DATA: Self = Self(1 << 6);
    const KNOWN: u8 = 0b111_1111;

    /// No flag set.
    pub const fn empty() -> Self {
        Self(0)
    }

    /// Whether every flag of `other` is set.
    pub const fn contains(self, other: Self) -> bool {
        self.0 & other.0 == other.0
    }

    /// Both sets of flags.
    pub const fn union(self, other: Self) -> Self {
        Self(self.0 | other.0)
    }
}

impl core::ops::BitOr for TransitionFlags {
    type Output = Self;

    fn bitor(self, rhs: Self) -> Self {
        self.union(rhs)
    }
}

/// An image source of the paper's observation set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum FrameSource {
    /// Spot's front-left body camera.
    EgoFrontLeft = 1,
    /// Spot's front-right body camera.
    EgoFrontRight = 2,
    /// The fixed third-person camera, current frame.
    ThirdPerson = 3,
    /// The fixed third-person camera's goal image (once per episode).
    ThirdPersonGoal = 4,
}

impl FrameSource {
    /// Whether this source is sent once per episode rather than every step.
    pub const fn is_goal(self) -> bool {
        matches!(self, Self::ThirdPersonGoal)
    }

    /// The source's name as configs spell it.
    pub const fn name(self) -> &'static str {
        match self {
            Self::EgoFrontLeft => "ego_front_left",
            Self::EgoFrontRight => "ego_front_right",
            Self::ThirdPerson => "third_person",
            Self::ThirdPersonGoal => "third_person_goal",
        }
    }

    /// Parses a config name, see [`FrameSource::name`].
    pub fn from_name(name: &str) -> Option<Self> {
        [
            Self::EgoFrontLeft,
            Self::EgoFrontRight,
            Self::ThirdPerson,
            Self::ThirdPersonGoal,
        ]
        .into_iter()
        .find(|s| s.name() == name)
    }
}

impl TryFrom<u8> for FrameSource {
    type Error = TransitionInvalid;

    fn try_from(code: u8) -> Result<Self, Self::Error> {
        match code {
            1 => Ok(Self::EgoFrontLeft),
            2 => Ok(Self::EgoFrontRight),
            3 => Ok(Self::ThirdPerson),
            4 => Ok(Self::ThirdPersonGoal),
            other => Err(TransitionInvalid::UnknownFrameSource(other)),
        }
    }
}

/// One image source of a [`FrameLayout`]: which camera and its pixel format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[repr(C)]
pub struct FrameSourceDesc {
    /// A [`FrameSource`] code.
    pub source: u8,
    /// Channels per pixel (3 for RGB, 1 for grey or depth).
    pub channels: u8,
    /// Image width.
    pub width_px: u16,
    /// Image height.
    pub height_px: u16,
    _reserved: u16,
}

impl FrameSourceDesc {
    /// Describes one source.
    pub const fn new(source: FrameSource, width_px: u16, height_px: u16, channels: u8) -> Self {
        Self {
            source: source as u8,
            channels,
            width_px,
            height_px,
            _reserved: 0,
        }
    }

    /// Bytes of one frame of this source.
    pub const fn frame_bytes(&self) -> usize {
        self.width_px as usize * self.height_px as usize * self.channels as usize
    }
}

/// The frames a transition's payload carries, so the receiver can check it
/// against the layout it was configured for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct FrameLayout {
    /// How many entries of `sources` are used.
    pub source_count: u32,
    /// The sources, in payload order; entries past `source_count` are zero.
    pub sources: [FrameSourceDesc; MAX_FRAME_SOURCES],
}

impl Default for FrameLayout {
    fn default() -> Self {
        Self::empty()
    }
}

impl FrameLayout {
    /// A layout without images (state-only observations).
    pub const fn empty() -> Self {
        Self {
            source_count: 0,
            sources: [FrameSourceDesc {
                source: 0,
                channels: 0,
                width_px: 0,
                height_px: 0,
                _reserved: 0,
            }; MAX_FRAME_SOURCES],
        }
    }

    /// A layout of the given sources, in payload order.
    pub fn new(sources: &[FrameSourceDesc]) -> Result<Self, TransitionInvalid> {
        if sources.len() > MAX_FRAME_SOURCES {
            return Err(TransitionInvalid::TooManySources(sources.len()));
        }
        let mut layout = Self::empty();
        for (slot, desc) in layout.sources.iter_mut().zip(sources) {
            FrameSource::try_from(desc.source)?;
            if desc.frame_bytes() == 0 {
                return Err(TransitionInvalid::EmptyFrameSource(desc.source));
            }
            *slot = *desc;
        }
        layout.source_count = sources.len() as u32;
        Ok(layout)
    }

    /// The used source entries.
    pub fn sources(&self) -> &[FrameSourceDesc] {
        let n = (self.source_count as usize).min(MAX_FRAME_SOURCES);
        &self.sources[..n]
    }

    fn bytes_where(&self, goal: bool) -> usize {
        self.sources()
            .iter()
            .filter(|d| FrameSource::try_from(d.source).is_ok_and(|s| s.is_goal() == goal))
            .map(FrameSourceDesc::frame_bytes)
            .sum()
    }

    /// Bytes of one observation's per-step frames.
    pub fn step_bytes(&self) -> usize {
        self.bytes_where(false)
    }

    /// Bytes of the goal frames.
    pub fn goal_bytes(&self) -> usize {
        self.bytes_where(true)
    }

    /// The payload length a transition with `flags` must have.
    pub fn payload_bytes(&self, flags: TransitionFlags) -> usize {
        let mut bytes = self.step_bytes();
        if flags.contains(TransitionFlags::INITIAL_FRAMES) {
            bytes += self.step_bytes();
        }
        if flags.contains(TransitionFlags::GOAL_FRAMES) {
            bytes += self.goal_bytes();
        }
        bytes
    }

    /// The largest payload any transition of this layout carries.
    pub fn max_payload_bytes(&self) -> usize {
        self.payload_bytes(TransitionFlags::INITIAL_FRAMES | TransitionFlags::GOAL_FRAMES)
    }

    /// Checks that a received layout is the one this side expects.
    pub fn check_matches(&self, expected: &FrameLayout) -> Result<(), LayoutMismatch> {
        if self.sources() == expected.sources() {
            Ok(())
        } else {
            Err(LayoutMismatch {
                expected: describe(expected),
                received: describe(self),
            })
        }
    }
}

fn describe(layout: &FrameLayout) -> String {
    if layout.sources().is_empty() {
        return "no frames".to_owned();
    }
    layout
        .sources()
        .iter()
        .map(|d| {
            let name = FrameSource::try_from(d.source).map_or("unknown", FrameSource::name);
            format!("{name} {}x{}x{}", d.width_px, d.height_px, d.channels)
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// A received frame layout differs from the configured one.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("frame layout mismatch: expected [{expected}], received [{received}]")]
pub struct LayoutMismatch {
    /// The layout this side was configured for.
    pub expected: String,
    /// The layout the message described.
    pub received: String,
}

/// The user header of every transition sample.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("autopractice::TransitionHeader")]
#[repr(C)]
pub struct TransitionHeader {
    /// Must equal [`SCHEMA_VERSION`].
    pub schema_version: u32,
    /// Which actor (robot) produced this transition.
    pub actor_id: u32,
    /// Per-publisher sequence number, set by the publisher; gaps are losses.
    pub publisher_seq: u64,
    /// Episode counter of the actor.
    pub episode: u64,
    /// Version of the policy weights that chose the action.
    pub policy_version: u64,
    /// Host monotonic time at send, set by the publisher.
    pub sent_ns: u64,
    /// Step within the episode, from 0.
    pub step: u32,
    /// A [`Controller`] code.
    pub controller: u8,
    /// [`TransitionFlags`].
    pub flags: TransitionFlags,
    /// Used entries of `obs` and `next_obs`.
    pub obs_dim: u8,
    /// Used entries of `action` and `prior_action`.
    pub action_dim: u8,
    /// Reward of this step, from the reward server.
    pub reward: f32,
    /// Zero; keeps the arrays 8-byte aligned.
    pub reserved: u32,
    /// Vector observation before the action.
    pub obs: [f32; MAX_OBS_DIM],
    /// Vector observation after the action.
    pub next_obs: [f32; MAX_OBS_DIM],
    /// The action applied.
    pub action: [f32; MAX_ACTION_DIM],
    /// The prior's action at this step (zero where no prior ran).
    pub prior_action: [f32; MAX_ACTION_DIM],
    /// The frames in the payload.
    pub layout: FrameLayout,
}

impl Default for TransitionHeader {
    fn default() -> Self {
        Self {
            schema_version: SCHEMA_VERSION,
            actor_id: 0,
            publisher_seq: 0,
            episode: 0,
            policy_version: 0,
            sent_ns: 0,
            step: 0,
            controller: Controller::Prior as u8,
            flags: TransitionFlags::empty(),
            obs_dim: 0,
            action_dim: 0,
            reward: 0.0,
            reserved: 0,
            obs: [0.0; MAX_OBS_DIM],
            next_obs: [0.0; MAX_OBS_DIM],
            action: [0.0; MAX_ACTION_DIM],
            prior_action: [0.0; MAX_ACTION_DIM],
            layout: FrameLayout::empty(),
        }
    }
}

/// Why a transition is refused at ingest.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TransitionInvalid {
    /// The header was written by another schema.
    #[error("transition schema version {received} does not match this build's {expected}")]
    SchemaVersion {
        /// This build's [`SCHEMA_VERSION`].
        expected: u32,
        /// The header's version.
        received: u32,
    },
    /// `obs_dim` past [`MAX_OBS_DIM`].
    #[error("obs_dim {0} exceeds the maximum {MAX_OBS_DIM}")]
    ObsDim(u8),
    /// `action_dim` past [`MAX_ACTION_DIM`].
    #[error("action_dim {0} exceeds the maximum {MAX_ACTION_DIM}")]
    ActionDim(u8),
    /// A controller code no [`Controller`] has.
    #[error("unknown controller code {0}")]
    UnknownController(u8),
    /// A frame source code no [`FrameSource`] has.
    #[error("unknown frame source code {0}")]
    UnknownFrameSource(u8),
    /// A frame source of zero bytes.
    #[error("frame source code {0} has zero width, height or channels")]
    EmptyFrameSource(u8),
    /// More sources than [`MAX_FRAME_SOURCES`].
    #[error("{0} frame sources exceed the maximum {MAX_FRAME_SOURCES}")]
    TooManySources(usize),
    /// Flag bits no [`TransitionFlags`] constant has.
    #[error("unknown flag bits {0:#010b}")]
    UnknownFlags(u8),
    /// A value that must be finite is NaN or infinite.
    #[error("{field}[{index}] is not finite ({value})")]
    NotFinite {
        /// Which header field.
        field: &'static str,
        /// Index within the field (0 for scalars).
        index: usize,
        /// The offending value.
        value: f32,
    },
    /// The payload length disagrees with the layout and flags.
    #[error("payload is {received} bytes but the layout and flags need {expected}")]
    PayloadLength {
        /// What the layout and flags need.
        expected: usize,
        /// What arrived.
        received: usize,
    },
    /// The layout differs from the one this side expects.
    #[error(transparent)]
    Layout(#[from] LayoutMismatch),
}

impl TransitionHeader {
    /// The controller that produced the action.
    pub fn controller(&self) -> Result<Controller, TransitionInvalid> {
        Controller::try_from(self.controller)
    }

    /// The used part of `obs`.
    pub fn obs(&self) -> &[f32] {
        &self.obs[..(self.obs_dim as usize).min(MAX_OBS_DIM)]
    }

    /// The used part of `next_obs`.
    pub fn next_obs(&self) -> &[f32] {
        &self.next_obs[..(self.obs_dim as usize).min(MAX_OBS_DIM)]
    }

    /// The used part of `action`.
    pub fn action(&self) -> &[f32] {
        &self.action[..(self.action_dim as usize).min(MAX_ACTION_DIM)]
    }

    /// The used part of `prior_action`.
    pub fn prior_action(&self) -> &[f32] {
        &self.prior_action[..(self.action_dim as usize).min(MAX_ACTION_DIM)]
    }

    /// Copies a vector observation pair and action into the header.
    pub fn set_vectors(
        &mut self,
        obs: &[f32],
        next_obs: &[f32],
        action: &[f32],
        prior_action: &[f32],
    ) -> Result<(), TransitionInvalid> {
        if obs.len() > MAX_OBS_DIM || next_obs.len() != obs.len() {
            return Err(TransitionInvalid::ObsDim(
                obs.len().max(next_obs.len()).min(255) as u8,
            ));
        }
        if action.len() > MAX_ACTION_DIM || prior_action.len() != action.len() {
            return Err(TransitionInvalid::ActionDim(
                action.len().max(prior_action.len()).min(255) as u8,
            ));
        }
        self.obs = [0.0; MAX_OBS_DIM];
        self.next_obs = [0.0; MAX_OBS_DIM];
        self.action = [0.0; MAX_ACTION_DIM];
        self.prior_action = [0.0; MAX_ACTION_DIM];
        self.obs[..obs.len()].copy_from_slice(obs);
        self.next_obs[..next_obs.len()].copy_from_slice(next_obs);
        self.action[..action.len()].copy_from_slice(action);
        self.prior_action[..prior_action.len()].copy_from_slice(prior_action);
        self.obs_dim = obs.len() as u8;
        self.action_dim = action.len() as u8;
        Ok(())
    }

    /// Checks everything a learner must check before training on this
    /// transition: schema, dimensions, codes, finiteness, and that the
    /// payload matches the layout and flags (and the expected layout).
    pub fn validate(
        &self,
        payload_len: usize,
        expected_layout: Option<&FrameLayout>,
    ) -> Result<(), TransitionInvalid> {
        if self.schema_version != SCHEMA_VERSION {
            return Err(TransitionInvalid::SchemaVersion {
                expected: SCHEMA_VERSION,
                received: self.schema_version,
            });
        }
        if self.obs_dim as usize > MAX_OBS_DIM {
            return Err(TransitionInvalid::ObsDim(self.obs_dim));
        }
        if self.action_dim as usize > MAX_ACTION_DIM {
            return Err(TransitionInvalid::ActionDim(self.action_dim));
        }
        self.controller()?;
        if self.flags.0 & !TransitionFlags::KNOWN != 0 {
            return Err(TransitionInvalid::UnknownFlags(self.flags.0));
        }
        if self.layout.source_count as usize > MAX_FRAME_SOURCES {
            return Err(TransitionInvalid::TooManySources(
                self.layout.source_count as usize,
            ));
        }
        for desc in self.layout.sources() {
            FrameSource::try_from(desc.source)?;
        }
        check_finite("reward", std::slice::from_ref(&self.reward))?;
        check_finite("obs", self.obs())?;
        check_finite("next_obs", self.next_obs())?;
        check_finite("action", self.action())?;
        check_finite("prior_action", self.prior_action())?;
        let expected = self.layout.payload_bytes(self.flags);
        if payload_len != expected {
            return Err(TransitionInvalid::PayloadLength {
                expected,
                received: payload_len,
            });
        }
        if let Some(layout) = expected_layout {
            self.layout.check_matches(layout)?;
        }
        Ok(())
    }
}

fn check_finite(field: &'static str, values: &[f32]) -> Result<(), TransitionInvalid> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(TransitionInvalid::NotFinite {
            field,
            index,
            value: values[index],
        }),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera_layout() -> FrameLayout {
        FrameLayout::new(&[
            FrameSourceDesc::new(FrameSource::EgoFrontLeft, 128, 128, 3),
            FrameSourceDesc::new(FrameSource::EgoFrontRight, 128, 128, 3),
            FrameSourceDesc::new(FrameSource::ThirdPerson, 128, 128, 3),
            FrameSourceDesc::new(FrameSource::ThirdPersonGoal, 128, 128, 3),
        ])
        .expect("valid layout")
    }

    #[test]
    fn header_size_and_alignment_are_stable() {
        // Size changes are schema changes: bump SCHEMA_VERSION with this number.
        assert_eq!(size_of::<FrameSourceDesc>(), 8);
        assert_eq!(size_of::<FrameLayout>(), 4 + 8 * MAX_FRAME_SOURCES);
        assert_eq!(size_of::<TransitionHeader>(), 560);
        assert_eq!(align_of::<TransitionHeader>(), 8);
    }

    #[test]
    fn payload_bytes_follow_flags() {
        let layout = camera_layout();
        let step = 3 * 128 * 128 * 3;
        assert_eq!(layout.step_bytes(), step);
        assert_eq!(layout.goal_bytes(), 128 * 128 * 3);
        assert_eq!(layout.payload_bytes(TransitionFlags::empty()), step);
        assert_eq!(
            layout.payload_bytes(TransitionFlags::INITIAL_FRAMES | TransitionFlags::GOAL_FRAMES),
            2 * step + 128 * 128 * 3
        );
    }

    #[test]
    fn validate_accepts_a_good_transition() {
        let mut h = TransitionHeader {
            layout: camera_layout(),
            ..TransitionHeader::default()
        };
        h.set_vectors(&[1.0; 30], &[2.0; 30], &[0.5; 5], &[0.1; 5])
            .expect("fits");
        assert_eq!(
            h.validate(3 * 128 * 128 * 3, Some(&camera_layout())),
            Ok(())
        );
        assert_eq!(h.obs().len(), 30);
        assert_eq!(h.action(), &[0.5; 5]);
    }

    #[test]
    fn validate_names_the_non_finite_value() {
        let mut h = TransitionHeader::default();
        h.set_vectors(&[0.0; 4], &[0.0; 4], &[0.0; 2], &[0.0; 2])
            .expect("fits");
        h.next_obs[2] = f32::NAN;
        let err = h.validate(0, None).expect_err("NaN refused");
        assert!(matches!(
            err,
            TransitionInvalid::NotFinite {
                field: "next_obs",
                index: 2,
                ..
            }
        ));
        h.next_obs[2] = 0.0;
        h.reward = f32::INFINITY;
        let msg = h.validate(0, None).expect_err("inf refused").to_string();
        assert!(msg.contains("reward[0]"), "{msg}");
    }

    #[test]
    fn validate_refuses_wrong_schema_naming_both_versions() {
        let h = TransitionHeader {
            schema_version: SCHEMA_VERSION + 7,
            ..TransitionHeader::default()
        };
        let msg = h.validate(0, None).expect_err("refused").to_string();
        assert!(msg.contains(&(SCHEMA_VERSION + 7).to_string()), "{msg}");
        assert!(msg.contains(&SCHEMA_VERSION.to_string()), "{msg}");
    }

    #[test]
    fn validate_refuses_bad_codes_and_lengths() {
        let mut h = TransitionHeader {
            controller: 9,
            ..TransitionHeader::default()
        };
        assert_eq!(
            h.validate(0, None),
            Err(TransitionInvalid::UnknownController(9))
        );
        h.controller = Controller::Residual as u8;
        h.flags = TransitionFlags(0x80);
        assert_eq!(
            h.validate(0, None),
            Err(TransitionInvalid::UnknownFlags(0x80))
        );
        h.flags = TransitionFlags::empty();
        h.layout = camera_layout();
        assert!(matches!(
            h.validate(10, None),
            Err(TransitionInvalid::PayloadLength { received: 10, .. })
        ));
        h.obs_dim = 200;
        assert_eq!(h.validate(0, None), Err(TransitionInvalid::ObsDim(200)));
    }

    #[test]
    fn layout_mismatch_describes_both_layouts() {
        let small = FrameLayout::new(&[FrameSourceDesc::new(FrameSource::ThirdPerson, 64, 64, 3)])
            .expect("valid");
        let err = small.check_matches(&camera_layout()).expect_err("mismatch");
        let msg = err.to_string();
        assert!(msg.contains("third_person 64x64x3"), "{msg}");
        assert!(msg.contains("ego_front_left 128x128x3"), "{msg}");
    }

    #[test]
    fn frame_source_names_round_trip() {
        for code in 1..=4u8 {
            let source = FrameSource::try_from(code).expect("known");
            assert_eq!(FrameSource::from_name(source.name()), Some(source));
        }
        assert_eq!(FrameSource::from_name("rear"), None);
        assert!(
            FrameLayout::new(&[FrameSourceDesc::new(FrameSource::ThirdPerson, 0, 64, 3)]).is_err()
        );
    }
}
