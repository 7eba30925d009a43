//! What the policy sees of the world in the state profile: the observation
//! vector, and the body and hand poses of a bridge observation (the
//! pose <-> isometry conversion is `protocol::Pose2`'s).

use protocol::pb::reward as rpb;
use protocol::pb::robot as bpb;
use protocol::{HandPose, Pose2};

/// Length of the state observation vector (see [`observation`]).
pub const STATE_DIM: usize = 18;

/// The body pose of an observation.
pub fn body_of(obs: &bpb::Observation) -> Pose2 {
    let b = obs.body.unwrap_or_default();
    Pose2::new(b.x, b.y, b.yaw)
}

/// The hand of an observation.
pub fn hand_of(obs: &bpb::Observation) -> HandPose {
    HandPose::from_wire(&obs.hand.unwrap_or_default())
}

/// The state observation (18 numbers, about unit scale): the object in the
/// body frame (x, y, cos, sin of its relative yaw), the goal relative to
/// the object in the body frame (dx, dy, cos, sin of the yaw error), the
/// body in the pen (x / 6, y / 5, cos, sin), the hand (x, y, z, yaw), the
/// object's part height, and the episode's progress.
///
/// Without `sees_object` (the `proprio` profile) nothing comes from the
/// object's estimate: its four numbers and its part height are zeros, and
/// the goal is placed relative to the body instead (dx, dy, cos, sin of
/// the goal's yaw less the body's), so the vector keeps its layout.
pub fn observation(
    body: Pose2,
    hand: HandPose,
    object: &rpb::ObjectState,
    goal: &rpb::ObjectState,
    (step, horizon): (u32, u32),
    sees_object: bool,
) -> Vec<f32> {
    let (sb, cb) = body.yaw.sin_cos();
    // The goal's offset from `from` (x, y, yaw), turned into the body frame.
    let goal_from = |x: f64, y: f64, yaw: f64| {
        let (gx, gy) = (goal.x - x, goal.y - y);
        let err = goal.yaw - yaw;
        [cb * gx + sb * gy, -sb * gx + cb * gy, err.cos(), err.sin()]
    };
    let (seen, g, part_height) = if sees_object {
        let rel = body.inverse_apply(object.x, object.y);
        let rel_yaw = object.yaw - body.yaw;
        (
            [rel[0], rel[1], rel_yaw.cos(), rel_yaw.sin()],
            goal_from(object.x, object.y, object.yaw),
            object.part_height_m,
        )
    } else {
        ([0.0; 4], goal_from(body.x, body.y, body.yaw), 0.0)
    };
    [
        seen[0],
        seen[1],
        seen[2],
        seen[3],
        g[0],
        g[1],
        g[2],
        g[3],
        body.x / 6.0,
        body.y / 5.0,
        cb,
        sb,
        hand.x,
        hand.y,
        hand.z,
        hand.yaw,
        part_height,
        step as f32 as f64 / horizon.max(1) as f64,
    ]
    .map(|v| v as f32)
    .to_vec()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(x: f64, y: f64, yaw: f64, part_height_m: f64) -> rpb::ObjectState {
        rpb::ObjectState {
            x,
            y,
            yaw,
            part_height_m,
        }
    }

    fn close(a: f32, b: f64) -> bool {
        (f64::from(a) - b).abs() < 1e-5
    }

    fn a_hand() -> HandPose {
        HandPose {
            x: 0.9,
            y: -0.1,
            z: 0.4,
            yaw: 0.2,
        }
    }

    #[test]
    fn the_vector_has_the_documented_layout() {
        let body = Pose2::new(3.0, 2.5, 0.0);
        let hand = a_hand();
        let object = state(4.0, 3.0, 0.5, 0.7);
        let goal = state(5.0, 3.0, 0.5, 0.0);
        let o = observation(body, hand, &object, &goal, (0, 10), true);
        assert_eq!(o.len(), STATE_DIM);
        // Object in the body frame, its yaw relative to the body.
        assert!(close(o[0], 1.0) && close(o[1], 0.5), "{o:?}");
        assert!(close(o[2], 0.5f64.cos()) && close(o[3], 0.5f64.sin()));
        // Goal already at the object's yaw: no yaw error.
        assert!(close(o[6], 1.0) && close(o[7], 0.0));
        // Body in the pen, scaled by its 6 x 5 m size.
        assert!(close(o[8], 0.5) && close(o[9], 0.5));
        assert!(close(o[10], 1.0) && close(o[11], 0.0));
        assert_eq!(&o[12..16], &[0.9, -0.1, 0.4, 0.2]);
        assert!(close(o[16], 0.7));
    }

    #[test]
    fn the_goal_is_placed_relative_to_the_object_in_the_body_frame() {
        // The body faces +y: a goal 1 m along +x of the object lies to the
        // body's right, whatever the object's place.
        let body = Pose2::new(1.0, 1.0, std::f64::consts::FRAC_PI_2);
        let object = state(2.0, 4.0, 0.0, 0.0);
        let goal = state(3.0, 4.0, 0.3, 0.0);
        let o = observation(body, HandPose::default(), &object, &goal, (0, 10), true);
        assert!(close(o[4], 0.0) && close(o[5], -1.0), "{:?}", &o[4..6]);
        assert!(close(o[6], 0.3f64.cos()) && close(o[7], 0.3f64.sin()));
        // The object: 3 m ahead, 1 m to the right.
        assert!(close(o[0], 3.0) && close(o[1], -1.0), "{:?}", &o[0..2]);
        assert!(close(o[10], 0.0) && close(o[11], 1.0));
    }

    #[test]
    fn without_the_object_nothing_of_its_estimate_is_given() {
        let body = Pose2::new(1.0, 1.0, std::f64::consts::FRAC_PI_2);
        let hand = a_hand();
        let goal = state(3.0, 4.0, 0.3, 0.0);
        let seen =
            |object: &rpb::ObjectState| observation(body, hand, object, &goal, (2, 8), false);
        let o = seen(&state(2.0, 4.0, 0.0, 0.7));
        // Another object estimate gives the same vector.
        assert_eq!(o, seen(&state(-5.0, 0.5, 2.0, 0.1)));
        assert_eq!(o.len(), STATE_DIM);
        assert_eq!(&o[0..4], &[0.0; 4]);
        assert_eq!(o[16], 0.0);
        // The goal from the body, in the body frame (facing +y): 2 m to
        // its right and 3 m ahead, its yaw 0.3 less the body's.
        assert!(close(o[4], 3.0) && close(o[5], -2.0), "{:?}", &o[4..6]);
        let err = 0.3 - std::f64::consts::FRAC_PI_2;
        assert!(close(o[6], err.cos()) && close(o[7], err.sin()));
        // The body, the hand and the progress are as with the object.
        let with = observation(body, hand, &state(2.0, 4.0, 0.0, 0.7), &goal, (2, 8), true);
        assert_eq!(&o[8..16], &with[8..16]);
        assert_eq!(o[17], with[17]);
    }

    #[test]
    fn the_time_feature_is_the_episode_progress() {
        let at = |step, horizon| {
            let s = state(1.0, 1.0, 0.0, 0.0);
            observation(
                Pose2::default(),
                HandPose::default(),
                &s,
                &s,
                (step, horizon),
                true,
            )[17]
        };
        assert_eq!(at(0, 8), 0.0);
        assert_eq!(at(4, 8), 0.5);
        assert_eq!(at(8, 8), 1.0);
        // A zero horizon counts as one step, not a division by zero.
        assert_eq!(at(3, 0), 3.0);
    }
}
