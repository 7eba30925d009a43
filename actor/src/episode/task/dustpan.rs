//! Dustpan stand-up: the robot grasps the lying dustpan at its handle's
//! free end, lifts and turns the wrist, and lets go on the last step; the
//! prior is the paper's Algorithm 2 ([`DustpanPrior`]). A dustpan that
//! already stands is laid down first, and one whose free end lies near a
//! railing is pushed back along its handle before practice
//! ([`push_distance`]).

use protocol::pb::reward::ObjectState;
use protocol::{Command, Gripper, HandPose, Pose2, wrap_angle};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use super::{Approach, Hold, Prior, StepView, Task};
use crate::config::ActorConfig;
use crate::episode::action::ActionSpace;
use crate::episode::links::LoopError;
use crate::episode::observation::{body_of, hand_of};
use crate::episode::rig::Rig;
use taskfile::bridge::{PEN_X_M, PEN_Y_M};

/// How far the estimate's handle ends lie from its centre, metres.
const END_M: f64 = 0.7;
/// How far the held dustpan's free end is kept from the railing it points
/// at, metres: a practised episode drags it up to about 0.75 m towards the
/// robot, and the next approach, 0.9 m beyond the end with the robot's
/// half length (0.55 m) and the margin clear of the railing, needs 1.55 m.
pub const KEEP_CLEAR_M: f64 = 2.3;
/// The longest base step of a push, metres (within one control step's
/// walk).
const PUSH_STEP_M: f64 = 0.25;

/// Dustpan stand-up.
#[derive(Debug, Clone, Copy, Default)]
pub struct Dustpan;

/// The dustpan prior of the paper's Algorithm 2: one wrist direction per
/// episode, the hand up or down at random each step, uniform noise
/// (0.1, 0.1, 1) on (z, yaw, gripper), and a last step down.
#[derive(Debug, Clone)]
pub struct DustpanPrior {
    omega: f32,
}

impl DustpanPrior {
    /// A new episode's prior.
    pub fn new(rng: &mut StdRng) -> Self {
        Self {
            omega: if rng.random_bool(0.5) { 0.5 } else { -0.5 },
        }
    }

    /// The action of `step` of `horizon`.
    pub fn action(&self, step: u32, horizon: u32, rng: &mut StdRng) -> [f32; 3] {
        let z = if step + 1 == horizon {
            -0.2
        } else if rng.random_bool(0.5) {
            0.2
        } else {
            -0.2
        };
        [
            (z + rng.random_range(-0.1..=0.1f32)).clamp(-1.0, 1.0),
            (self.omega + rng.random_range(-0.1..=0.1f32)).clamp(-1.0, 1.0),
            rng.random_range(-1.0..=1.0f32),
        ]
    }
}

impl Prior for DustpanPrior {
    fn act(&mut self, now: &StepView, rng: &mut StdRng) -> Vec<f32> {
        self.action(now.step, now.horizon, rng).to_vec()
    }
}

impl Task for Dustpan {
    fn object(&self) -> &'static str {
        "dustpan"
    }

    fn reward_name(&self) -> &'static str {
        "dustpan"
    }

    fn action_space(&self) -> ActionSpace {
        ActionSpace::Wrist
    }

    /// One goal, standing anywhere: the reward server judges the handle's
    /// height, not a place.
    fn goals(&self, _rig: &mut Rig, _poses: &[[f64; 3]]) -> Result<Vec<ObjectState>, LoopError> {
        Ok(vec![ObjectState {
            x: 0.0,
            y: 0.0,
            yaw: 0.0,
            part_height_m: 1.0,
        }])
    }

    fn tidy(&self, rig: &mut Rig, object: &ObjectState) -> Result<bool, LoopError> {
        if object.part_height_m < rig.handle_threshold_m {
            return Ok(false);
        }
        lay_down(rig, object)?;
        Ok(true)
    }

    fn approach(&self, object: &ObjectState, _goal: &ObjectState, body: Pose2) -> Vec<Approach> {
        // Beyond the handle's free end, looking back along it; the end
        // nearer the robot is tried first.
        let (s, c) = object.yaw.sin_cos();
        let ends = [
            (object.x + END_M * c, object.y + END_M * s, object.yaw),
            (
                object.x - END_M * c,
                object.y - END_M * s,
                object.yaw + std::f64::consts::PI,
            ),
        ];
        let d = |e: &(f64, f64, f64)| (e.0 - body.x).powi(2) + (e.1 - body.y).powi(2);
        let mut ends = ends.to_vec();
        ends.sort_by(|a, b| d(a).total_cmp(&d(b)));
        ends.into_iter()
            .map(|end| {
                let (s, c) = end.2.sin_cos();
                Approach {
                    stand: Pose2::new(
                        end.0 + 0.9 * c,
                        end.1 + 0.9 * s,
                        end.2 + std::f64::consts::PI,
                    ),
                    grip: [end.0, end.1, 0.05],
                    facing: (end.0, end.1),
                }
            })
            .collect()
    }

    /// Near a railing the free end is approached from the side (the
    /// wrist makes up for the turn).
    fn approach_turn_deg(&self) -> f64 {
        90.0
    }

    fn take_hold(&self, rig: &mut Rig, grip: [f64; 3], turned: f64) -> Result<Hold, LoopError> {
        let reply = rig.links.grasp(grip)?;
        if !reply.success {
            return Ok(Hold::Failed(reply.reason));
        }
        // Lift the handle to a working height, the wrist turned back by
        // as much as the robot stands turned from looking along the
        // handle: the hand then holds the handle as from the ideal pose,
        // so the roll the dustpan stands up by is the same.
        let hand = hand_of(&rig.links.observe()?);
        let lifted = HandPose {
            z: 0.6,
            yaw: wrap_angle(hand.yaw - turned),
            ..hand
        };
        rig.links.command(&Command {
            hand: lifted,
            ..Command::default()
        })?;
        push_clear(rig, lifted, turned)?;
        Ok(Hold::Ready)
    }

    fn prior(
        &self,
        _rig: &Rig,
        _goal: &ObjectState,
        _start: Pose2,
        rng: &mut StdRng,
    ) -> Box<dyn Prior> {
        Box::new(DustpanPrior::new(rng))
    }

    /// The last step lets go, whatever the action's gripper says.
    fn finish_command(&self, command: &mut Command, last: bool) {
        if last {
            command.gripper = Gripper::Open;
        }
    }

    fn after_command(&self, rig: &mut Rig, last: bool) -> Result<(), LoopError> {
        if last {
            // Let it stand or fall before looking.
            let hand = hand_of(&rig.links.observe()?);
            rig.links.command(&Command {
                hand,
                ..Command::default()
            })?;
        }
        Ok(())
    }

    fn judges_last_step(&self) -> bool {
        true
    }

    fn stops_early(&self, _cfg: &ActorConfig, last: bool, _success: bool) -> bool {
        last
    }

    fn holds_object(&self) -> bool {
        true
    }
}

/// Held by its free end and lifted, the dustpan's pan slides towards the
/// robot, and where it falls its free end lies farther that way: with
/// every practised episode it creeps along its handle, until the free end
/// lies against a railing where no pose reaches it (the skipped episodes
/// and interventions of a run). Before practice the robot walks the held
/// dustpan back along its handle by [`push_distance`], keeping its pose
/// and the wrist's, so the free end lies [`KEEP_CLEAR_M`] from the
/// railing behind it. Nothing moves where it lies that far already (the
/// scene's start: about 2.1 to 2.8 m).
fn push_clear(rig: &mut Rig, hand: HandPose, turned: f64) -> Result<(), LoopError> {
    let body = body_of(&rig.links.observe()?);
    let grip = body.apply(hand.x, hand.y);
    // The robot faces back along the handle, turned by `turned`.
    let along = body.yaw - turned;
    let push = push_distance(grip, along, rig.cfg.safety_margin_m);
    if push <= 0.0 {
        return Ok(());
    }
    tracing::info!(
        push_m = push,
        "the dustpan's free end lies near a railing: pushing it back along its handle"
    );
    let steps = (push / PUSH_STEP_M).ceil();
    let d = push / steps;
    let (s, c) = (-turned).sin_cos();
    for _ in 0..steps as u32 {
        rig.links.command(&Command {
            base_dx_m: d * c,
            base_dy_m: d * s,
            hand,
            ..Command::default()
        })?;
    }
    Ok(())
}

/// How far to push a dustpan held at its free end `grip` along `along`
/// (the world direction from the free end towards the pan), metres: until
/// the free end is [`KEEP_CLEAR_M`] from the railing behind it, as far as
/// the pan end (the estimate's span from the free end) stays `margin` inside
/// the railing ahead; 0 when it lies clear already.
pub fn push_distance(grip: [f64; 2], along: f64, margin: f64) -> f64 {
    let behind = to_railing(grip, along + std::f64::consts::PI);
    if behind >= KEEP_CLEAR_M {
        return 0.0;
    }
    let (s, c) = along.sin_cos();
    let pan = [grip[0] + 2.0 * END_M * c, grip[1] + 2.0 * END_M * s];
    let room = to_railing(pan, along) - margin;
    (KEEP_CLEAR_M - behind).min(room).max(0.0)
}

/// Distance from `p` along the world direction `yaw` to the pen's railings
/// (0 from outside).
fn to_railing(p: [f64; 2], yaw: f64) -> f64 {
    let (s, c) = yaw.sin_cos();
    let axis = |v: f64, d: f64, len: f64| {
        if d > 1e-9 {
            (len - v) / d
        } else if d < -1e-9 {
            -v / d
        } else {
            f64::INFINITY
        }
    };
    axis(p[0], c, PEN_X_M).min(axis(p[1], s, PEN_Y_M)).max(0.0)
}

/// Lays a standing dustpan down for the next episode: walk up to it, grasp
/// the handle high, lower it, let go.
fn lay_down(rig: &mut Rig, object: &ObjectState) -> Result<(), LoopError> {
    tracing::info!("the dustpan stands: laying it down for the next episode");
    let obs = rig.links.observe()?;
    let body = body_of(&obs);
    let yaw = (object.y - body.y).atan2(object.x - body.x);
    let stand = Pose2::new(object.x - 0.9 * yaw.cos(), object.y - 0.9 * yaw.sin(), yaw);
    let map = rig.prior_map();
    let mut rng = StdRng::seed_from_u64(rig.cfg.seed ^ 0xd057);
    if rig.go_to(&map, stand, &mut rng)? && rig.links.grasp([object.x, object.y, 1.0])?.success {
        rig.hand_to(0.1)?;
    }
    rig.links.release()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(seed: u64, horizon: u32) -> Vec<[f32; 3]> {
        let mut rng = StdRng::seed_from_u64(seed);
        let prior = DustpanPrior::new(&mut rng);
        (0..horizon)
            .map(|step| prior.action(step, horizon, &mut rng))
            .collect()
    }

    #[test]
    fn the_prior_stays_within_its_noise_bands() {
        for seed in 0..50 {
            let actions = episode(seed, 8);
            let omega = actions[0][1].signum() * 0.5;
            for (step, a) in actions.iter().enumerate() {
                assert!(a.iter().all(|v| (-1.0..=1.0).contains(v)), "{a:?}");
                // The hand up or down by 0.2, noise 0.1.
                assert!((0.1..=0.3).contains(&a[0].abs()), "step {step}: {a:?}");
                // One wrist direction for the whole episode.
                assert!((a[1] - omega).abs() <= 0.1 + 1e-6, "step {step}: {a:?}");
            }
            // The last step goes down.
            assert!(actions[7][0] < 0.0, "{actions:?}");
        }
    }

    #[test]
    fn a_seed_gives_the_same_episode() {
        assert_eq!(episode(11, 8), episode(11, 8));
        assert_ne!(episode(11, 8), episode(12, 8));
    }

    #[test]
    fn both_wrist_directions_and_both_hand_moves_occur() {
        let all: Vec<[f32; 3]> = (0..40).flat_map(|s| episode(s, 8)).collect();
        assert!(all.iter().any(|a| a[1] > 0.0) && all.iter().any(|a| a[1] < 0.0));
        assert!(all.iter().any(|a| a[0] > 0.0) && all.iter().any(|a| a[0] < 0.0));
        // The gripper is drawn over its whole range, so some steps release.
        assert!(all.iter().any(|a| a[2] > 0.9));
    }

    #[test]
    fn a_free_end_near_a_railing_is_pushed_back_to_keep_clear() {
        use std::f64::consts::PI;
        let close = |a: f64, b: f64| assert!((a - b).abs() < 1e-9, "{a} != {b}");
        // The handle points west, its free end 0.6 m from the west
        // railing; the robot faces east, back along the handle.
        close(push_distance([0.6, 2.5], 0.0, 0.1), KEEP_CLEAR_M - 0.6);
        // Clear already (the scene's start lies about 2.35 m out).
        close(push_distance([2.35, 2.5], 0.0, 0.1), 0.0);
        // Pointing south-west at 45 degrees: along the handle, the south
        // railing is nearer (0.5 / sin 45).
        let d = 0.5 / (PI / 4.0).sin();
        close(push_distance([3.0, 0.5], PI / 4.0, 0.1), KEEP_CLEAR_M - d);
        // As far as the pan end stays inside the railing ahead: the free
        // end 0.4 m from the north railing, the pen 5 m deep, the span 1.4 m.
        close(
            push_distance([3.0, 4.6], -PI / 2.0, 0.1),
            KEEP_CLEAR_M - 0.4,
        );
        let short = push_distance([3.0, 0.2], PI / 2.0, 2.5);
        close(short, 5.0 - 0.2 - 1.4 - 2.5);
        // Outside the pen (a handle through a railing): pushed the whole way.
        close(push_distance([-0.3, 2.5], 0.0, 0.1), KEEP_CLEAR_M);
    }

    #[test]
    fn the_nearer_end_of_the_handle_is_approached_first() {
        let dustpan = ObjectState {
            x: 3.0,
            y: 2.5,
            yaw: 0.0,
            part_height_m: 0.0,
        };
        let from_left = Dustpan.approach(&dustpan, &dustpan, Pose2::new(0.5, 2.5, 0.0));
        assert_eq!(from_left.len(), 2);
        assert!((from_left[0].grip[0] - 2.3).abs() < 1e-9, "{from_left:?}");
        // Standing beyond that end, facing back along the handle.
        assert!((from_left[0].stand.x - 1.4).abs() < 1e-9);
        assert!((from_left[0].stand.yaw.cos() - 1.0).abs() < 1e-9);
        let from_right = Dustpan.approach(&dustpan, &dustpan, Pose2::new(5.5, 2.5, 0.0));
        assert!((from_right[0].grip[0] - 3.7).abs() < 1e-9, "{from_right:?}");
    }
}
