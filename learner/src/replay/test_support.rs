//! Buffers and transitions shared by the replay tests: a state-only spec,
//! a two-source pixel layout and a transport-shaped insert.

use shm_schemas::{FrameLayout, FrameSource, FrameSourceDesc, TransitionFlags, TransitionHeader};

use super::{Replay, ReplayInsertError, ReplaySpec};

pub(super) fn state_spec(capacity: usize) -> ReplaySpec {
    ReplaySpec {
        capacity,
        obs_dim: 2,
        action_dim: 1,
        layout: FrameLayout::empty(),
        frame_stack: 3,
        min_episode_len: 16,
    }
}

pub(super) fn filled(reward: f32, n: usize) -> Replay {
    let mut r = Replay::new(state_spec(100));
    for i in 0..n {
        r.push(&[i as f32, 0.0], &[0.5], reward, &[0.0, i as f32], false)
            .expect("fits");
    }
    r
}

pub(super) fn pixel_layout() -> FrameLayout {
    FrameLayout::new(&[
        FrameSourceDesc::new(FrameSource::ThirdPerson, 2, 2, 1),
        FrameSourceDesc::new(FrameSource::ThirdPersonGoal, 2, 2, 1),
    ])
    .expect("layout")
}

/// A transition whose frames are filled with `value` (episode e, step t).
pub(super) fn send(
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
        h.flags =
            TransitionFlags::FIRST | TransitionFlags::INITIAL_FRAMES | TransitionFlags::GOAL_FRAMES;
        payload.extend_from_slice(&[value.wrapping_sub(1); 4]); // initial frame
        payload.extend_from_slice(&[200 + episode as u8; 4]); // goal
    }
    payload.extend_from_slice(&[value; 4]);
    r.insert(&h, &payload)
}
