//! Grasping and releasing: which part a hint picks, whether the arm
//! reaches it, what each object does when grasped or let go, and held
//! objects that have no body of their own in the hand (the broom head, the
//! dustpan) following the hand every step.

use nalgebra::Vector2;
use rand::Rng;

use super::dustpan::DustpanState;
use super::error::invalid_arg;
use super::{
    BAG_HALF_M, BROOM_HEAD_HALF_M, CHAIR_GRASP_LOCAL, HAND_X_RANGE, HAND_Y_RANGE, HAND_Z_RANGE,
    HandPose, ObjectId, PEN_X_M, PEN_Y_M, Pose2, World, WorldError, wrap_angle,
};

/// How far from the hint a graspable part may be, metres.
pub const GRASP_HINT_RADIUS_M: f64 = 0.35;

/// Where to grasp.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GraspHint {
    /// A playpen point (x, y, z), metres.
    Point([f64; 3]),
    /// A pixel of one of the robot's or the fixed cameras, resolved by the
    /// server through the renderer into the point it sees.
    Resolved {
        /// The point the pixel sees.
        point: [f64; 3],
        /// The object the pixel sees (none: floor, sky).
        object: Option<ObjectId>,
    },
}

/// What a grasp did.
#[derive(Debug, Clone, PartialEq)]
pub enum GraspOutcome {
    /// The hand holds the object.
    Grasped(ObjectId),
    /// Nothing was grasped, and why.
    Failed(String),
}

impl World {
    /// The graspable point of an object (x, y, z).
    fn grasp_point(&self, id: ObjectId) -> Option<[f64; 3]> {
        match id {
            ObjectId::Chair => self.chair.map(|h| {
                let p = self
                    .phys
                    .pose(h)
                    .apply(CHAIR_GRASP_LOCAL[0], CHAIR_GRASP_LOCAL[1]);
                [p[0], p[1], 0.85]
            }),
            ObjectId::Bag => self.bag.map(|h| {
                let p = self.phys.pose(h);
                [p.x, p.y, 0.25]
            }),
            ObjectId::Dustpan => self.dustpan.map(|d| d.grip()),
            ObjectId::Broom => self.broom.map(|(h, _)| {
                let p = self.phys.pose(h);
                [p.x, p.y, 0.3]
            }),
        }
    }

    /// Grasps near `hint` with robot `index`'s hand: the nearest graspable
    /// part within `GRASP_HINT_RADIUS_M` of the hint, if the arm reaches it.
    pub fn grasp(&mut self, index: usize, hint: GraspHint) -> Result<GraspOutcome, WorldError> {
        let (point, seen) = match hint {
            GraspHint::Point(p) => (p, None),
            GraspHint::Resolved { point, object } => (point, object),
        };
        for (axis, v) in ["x", "y", "z"].iter().zip(point) {
            if !v.is_finite() {
                return Err(invalid_arg(&format!("point.{axis}"), v, "must be finite"));
            }
        }
        if let Some(held) = self.robots[index].holding {
            return Ok(GraspOutcome::Failed(format!(
                "the hand already holds the {}; release it first",
                held.name()
            )));
        }
        let mut best: Option<(ObjectId, [f64; 3], f64)> = None;
        let held_by_other = |id: ObjectId| {
            self.robots
                .iter()
                .enumerate()
                .any(|(i, r)| i != index && r.holding == Some(id))
        };
        // The nearest part nobody else holds; a part another robot holds
        // is reported only when nothing else is there.
        let mut held_near = None;
        for id in self.objects() {
            if seen.is_some() && seen != Some(id) {
                continue;
            }
            let Some(g) = self.grasp_point(id) else {
                continue;
            };
            let d = ((g[0] - point[0]).powi(2) + (g[1] - point[1]).powi(2)).sqrt();
            let near = d <= GRASP_HINT_RADIUS_M || seen == Some(id);
            if held_by_other(id) {
                if near {
                    held_near = held_near.or(Some(id));
                }
                continue;
            }
            if near && best.is_none_or(|(_, _, bd)| d < bd) {
                best = Some((id, g, d));
            }
        }
        if best.is_none()
            && let Some(id) = held_near
            && let Some(other) = self.robots.iter().find(|r| r.holding == Some(id))
        {
            return Ok(GraspOutcome::Failed(format!(
                "the {} is held by {}",
                id.name(),
                other.name
            )));
        }
        let Some((id, g, _)) = best else {
            return Ok(GraspOutcome::Failed(format!(
                "no graspable part within {GRASP_HINT_RADIUS_M} m of ({:.2}, {:.2}, {:.2})",
                point[0], point[1], point[2]
            )));
        };
        let body = self.robot_pose(index);
        let local = body.inverse_apply(g[0], g[1]);
        let in_reach = (HAND_X_RANGE[0]..=HAND_X_RANGE[1]).contains(&local[0])
            && (HAND_Y_RANGE[0]..=HAND_Y_RANGE[1]).contains(&local[1])
            && (HAND_Z_RANGE[0]..=HAND_Z_RANGE[1]).contains(&g[2]);
        if !in_reach {
            return Ok(GraspOutcome::Failed(format!(
                "the {}'s graspable part is out of reach: ({:.2}, {:.2}) m in the body frame, the \
                 hand reaches x {:?}, y {:?}",
                id.name(),
                local[0],
                local[1],
                HAND_X_RANGE,
                HAND_Y_RANGE
            )));
        }
        let p = self.cfg.noise.grasp_failure_prob;
        if p > 0.0 && self.rng.random_bool(p) {
            return Ok(GraspOutcome::Failed(format!(
                "the gripper closed but slipped off the {}",
                id.name()
            )));
        }
        let hand = HandPose {
            x: local[0],
            y: local[1],
            z: g[2],
            yaw: self.robots[index].hand.yaw,
        };
        let r = &mut self.robots[index];
        r.hand = hand;
        r.hand_target = hand;
        r.gripper_open = false;
        r.holding = Some(id);
        match id {
            ObjectId::Chair => {
                if let Some(h) = self.chair {
                    let chair = self.phys.pose(h);
                    let twist = wrap_angle(chair.yaw - self.hand_yaw_world(index));
                    self.chair_grip = Some((index, chair.inverse_apply(g[0], g[1]), twist));
                }
            }
            ObjectId::Bag => {
                if let Some(h) = self.bag {
                    self.phys.bodies[h].set_enabled(false);
                }
            }
            ObjectId::Dustpan => {
                if let Some(d) = &mut self.dustpan {
                    d.state = DustpanState::Held;
                }
            }
            ObjectId::Broom => self.place_broom(),
        }
        Ok(GraspOutcome::Grasped(id))
    }

    /// Opens robot `index`'s hand; says what happened to what it held.
    pub fn release(&mut self, index: usize) -> Option<String> {
        let id = self.robots[index].holding.take()?;
        self.robots[index].gripper_open = true;
        let hand = self.hand_world(index);
        let event = match id {
            ObjectId::Chair => {
                self.chair_grip = None;
                "released the chair".to_owned()
            }
            ObjectId::Bag => {
                if let Some(h) = self.bag {
                    let x = hand[0].clamp(BAG_HALF_M[0] + 0.02, PEN_X_M - BAG_HALF_M[0] - 0.02);
                    let y = hand[1].clamp(BAG_HALF_M[0] + 0.02, PEN_Y_M - BAG_HALF_M[0] - 0.02);
                    let yaw = self.hand_yaw_world(index);
                    let body = &mut self.phys.bodies[h];
                    body.set_enabled(true);
                    body.set_position(Pose2::new(x, y, yaw).iso(), true);
                    body.set_linvel(Vector2::zeros(), true);
                    body.set_angvel(0.0, true);
                }
                format!("dropped the bag at ({:.2}, {:.2})", hand[0], hand[1])
            }
            ObjectId::Dustpan => {
                let Some(d) = &mut self.dustpan else {
                    return None;
                };
                d.release()
            }
            ObjectId::Broom => "dropped the broom".to_owned(),
        };
        Some(event)
    }

    /// The broom head sits on the floor under the sweeper's hand, across
    /// the hand's heading.
    pub(super) fn place_broom(&mut self) {
        let Some((h, _)) = self.broom else { return };
        let Some(holder) = self
            .robots
            .iter()
            .position(|r| r.holding == Some(ObjectId::Broom))
        else {
            return;
        };
        let hand = self.hand_world(holder);
        // The broom's head slides along a railing rather than through it.
        let inset = BROOM_HEAD_HALF_M[1] + 0.05;
        let pose = Pose2::new(
            hand[0].clamp(inset, PEN_X_M - inset),
            hand[1].clamp(inset, PEN_Y_M - inset),
            self.hand_yaw_world(holder),
        );
        let body = &mut self.phys.bodies[h];
        if self.steps == 0 {
            body.set_position(pose.iso(), true);
        }
        body.set_next_kinematic_position(pose.iso());
    }

    pub(super) fn follow_hand_objects(&mut self) {
        for i in 0..self.robots.len() {
            if self.robots[i].holding != Some(ObjectId::Dustpan) {
                continue;
            }
            let hand = self.hand_world(i);
            let wrist = self.hand_yaw_world(i);
            let Some(d) = &mut self.dustpan else { continue };
            d.follow_hand(hand, wrist);
        }
    }
}
