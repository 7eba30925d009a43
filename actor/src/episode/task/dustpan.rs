//! Dustpan stand-up: the robot grasps the lying dustpan at its handle's
//! free end, lifts and turns the wrist, and lets go on the last step; the
//! prior is the paper's Algorithm 2 ([`DustpanPrior`]). A dustpan that
//! already stands is laid down first.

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
            (object.x + 0.7 * c, object.y + 0.7 * s, object.yaw),
            (
                object.x - 0.7 * c,
                object.y - 0.7 * s,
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
        rig.links.command(&Command {
            hand: HandPose {
                z: 0.6,
                yaw: wrap_angle(hand.yaw - turned),
                ..hand
            },
            ..Command::default()
        })?;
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
