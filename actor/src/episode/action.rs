//! From the policy's action vector to a robot command: the per-step scale,
//! the two action spaces the tasks use, and the hand's constants.

use protocol::{Command, Gripper, HandPose};

/// Per-step scale of the base and hand actions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActionScale {
    /// Base displacement per unit action, metres.
    pub step_m: f64,
    /// Base turn per unit action, radians.
    pub turn_rad: f64,
}

/// How a task's action vector drives the robot. Tasks sharing a space share
/// its mapping; a task with a new kind of action adds a space here.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActionSpace {
    /// Chair moving and sweeping: base (x, y, yaw) displacement in the body
    /// frame, then the hand's (x, y) around its neutral place, at the
    /// height it gripped at.
    BaseAndHand,
    /// Dustpan stand-up: the hand's (z, yaw) change and the gripper; the
    /// base stays still.
    Wrist,
}

/// What an action asks of the robot, before the safety layer.
pub fn command_of(
    space: ActionSpace,
    action: &[f32],
    hand: HandPose,
    grip_z: f64,
    scale: ActionScale,
) -> Command {
    let a = |i: usize| f64::from(action.get(i).copied().unwrap_or(0.0)).clamp(-1.0, 1.0);
    match space {
        ActionSpace::BaseAndHand => Command {
            base_dx_m: a(0) * scale.step_m,
            base_dy_m: a(1) * scale.step_m,
            base_dyaw_rad: a(2) * scale.turn_rad,
            // The hand stays ahead of the body's nose (0.55 m), so a tool
            // in it never reaches under the robot.
            hand: HandPose {
                x: HAND_NEUTRAL_X + 0.2 * a(3),
                y: 0.3 * a(4),
                z: grip_z,
                yaw: 0.0,
            },
            gripper: Gripper::Keep,
        },
        // Dustpan: (z, yaw, gripper) of the hand; base still.
        ActionSpace::Wrist => Command {
            hand: HandPose {
                z: (hand.z + DUSTPAN_LIFT_M * a(0)).clamp(0.0, 1.4),
                yaw: (hand.yaw + 0.4 * a(1)).clamp(-std::f64::consts::PI, std::f64::consts::PI),
                ..hand
            },
            gripper: if a(2) > DUSTPAN_RELEASE_ABOVE {
                Gripper::Open
            } else {
                Gripper::Keep
            },
            ..Command::default()
        },
    }
}

/// Where a zero hand action puts the hand, metres ahead of the body centre.
pub const HAND_NEUTRAL_X: f64 = 0.95;

/// Hand height change per unit of the dustpan's z action, metres. The
/// paper's Algorithm 2 moves the hand by z = +-0.2 (+ noise) a step and its
/// episodes stood the dustpan 18% of the time; in the playpen's model the
/// handle must be lifted about 1 m (75 degrees of tilt) before the release,
/// which +-0.2 steps at 0.5 m per unit can never reach in 8 steps (0 of 200
/// episodes in `tests/dustpan_prior.rs`). At 1.5 m per unit a prior step
/// moves the hand 0.15 to 0.45 m (a full action is capped by the bridge's
/// hand speed, 0.75 m a step) and the prior stands the dustpan in 13 of 200
/// episodes (larger scales do no better: the last step down then drops the
/// handle too far).
pub const DUSTPAN_LIFT_M: f64 = 1.5;

/// A dustpan action's gripper value above this opens the hand (and ends
/// the episode).
pub const DUSTPAN_RELEASE_ABOVE: f64 = 0.9;

#[cfg(test)]
mod tests {
    use std::f64::consts::PI;

    use super::*;

    const SCALE: ActionScale = ActionScale {
        step_m: 0.1,
        turn_rad: 0.2,
    };

    fn hand(z: f64, yaw: f64) -> HandPose {
        HandPose {
            x: 0.8,
            y: 0.1,
            z,
            yaw,
        }
    }

    fn near(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-6
    }

    #[test]
    fn a_base_action_is_scaled_by_the_per_step_limits() {
        let c = command_of(
            ActionSpace::BaseAndHand,
            &[0.5, -1.0, 0.25, 1.0, -1.0],
            hand(0.3, 0.5),
            0.85,
            SCALE,
        );
        assert!(near(c.base_dx_m, 0.05) && near(c.base_dy_m, -0.1));
        assert!(near(c.base_dyaw_rad, 0.05));
        assert!(near(c.hand.x, HAND_NEUTRAL_X + 0.2) && near(c.hand.y, -0.3));
        // The hand keeps the grip's height and no yaw, whatever it had.
        assert!(near(c.hand.z, 0.85) && near(c.hand.yaw, 0.0));
        assert_eq!(c.gripper, Gripper::Keep);
    }

    #[test]
    fn actions_beyond_one_are_clamped_and_missing_ones_are_zero() {
        let c = command_of(
            ActionSpace::BaseAndHand,
            &[7.0, -3.0],
            HandPose::default(),
            0.1,
            SCALE,
        );
        assert!(near(c.base_dx_m, 0.1) && near(c.base_dy_m, -0.1));
        assert!(near(c.base_dyaw_rad, 0.0));
        assert!(near(c.hand.x, HAND_NEUTRAL_X) && near(c.hand.y, 0.0));
    }

    #[test]
    fn a_wrist_action_moves_the_hand_only() {
        let c = command_of(
            ActionSpace::Wrist,
            &[0.2, -0.5, 0.0],
            hand(0.6, 0.1),
            0.05,
            SCALE,
        );
        assert!(near(c.hand.z, 0.6 + 0.2 * DUSTPAN_LIFT_M));
        assert!(near(c.hand.yaw, 0.1 - 0.2));
        assert!(near(c.hand.x, 0.8) && near(c.hand.y, 0.1));
        assert_eq!((c.base_dx_m, c.base_dy_m, c.base_dyaw_rad), (0.0, 0.0, 0.0));
        assert_eq!(c.gripper, Gripper::Keep);
    }

    #[test]
    fn the_wrist_stays_within_its_height_and_turn_ranges() {
        let up = command_of(ActionSpace::Wrist, &[1.0, 1.0], hand(1.2, 3.0), 0.0, SCALE);
        assert!(near(up.hand.z, 1.4) && near(up.hand.yaw, PI));
        let down = command_of(
            ActionSpace::Wrist,
            &[-5.0, -1.0],
            hand(0.3, -3.0),
            0.0,
            SCALE,
        );
        assert!(near(down.hand.z, 0.0) && near(down.hand.yaw, -PI));
    }

    #[test]
    fn only_a_gripper_value_above_the_threshold_opens_the_hand() {
        let grip = |g: f32| {
            command_of(
                ActionSpace::Wrist,
                &[0.0, 0.0, g],
                hand(0.5, 0.0),
                0.0,
                SCALE,
            )
            .gripper
        };
        assert_eq!(grip(0.95), Gripper::Open);
        assert_eq!(grip(DUSTPAN_RELEASE_ABOVE as f32), Gripper::Keep);
        assert_eq!(grip(-1.0), Gripper::Keep);
        // The base space never opens the hand.
        let base = command_of(
            ActionSpace::BaseAndHand,
            &[0.0, 0.0, 1.0, 1.0, 1.0],
            hand(0.5, 0.0),
            0.0,
            SCALE,
        );
        assert_eq!(base.gripper, Gripper::Keep);
    }
}
