//! The chair and the hand's grip on it: a force- and torque-limited spring
//! at the backrest rather than a rigid joint, so the chair keeps its angle
//! to the hand while nothing resists more than the grip can hold, and
//! turns in the hand when it catches on something. A chair that does not
//! follow holds back the robot holding it: its base and its hand go no
//! further from the chair than the stretch at which the grip pulls its
//! hardest ([`CHAIR_HOLD_M`]), so a chair jammed against the table stops
//! the robot pushing it there (the paper's prior "gets stuck in a
//! collision with the table"), while the robot may still turn, step
//! aside or back off, keeping the hand at that stretch. It slips from the
//! gripper only when something else pulls it further.

use nalgebra::{Point2, Vector2};

use super::{Pose2, World, wrap_angle};

/// Half size of the chair's footprint, metres.
pub const CHAIR_HALF_M: f64 = 0.25;
/// The chair's backrest (its grasp) in the chair's frame, metres.
pub const CHAIR_GRASP_LOCAL: [f64; 2] = [-taskfile::bridge::CHAIR_BACK_OFFSET_M, 0.0];
/// Stiffness of the hand-chair spring, N/m.
pub const CHAIR_SPRING_N_PER_M: f64 = 800.0;
/// Damping of the hand-chair spring, N s/m.
pub const CHAIR_DAMPING_N_S_PER_M: f64 = 80.0;
/// Largest force the grip transmits, N.
pub const CHAIR_MAX_FORCE_N: f64 = 160.0;
/// Stiffness of the grip against twisting the chair, N m/rad.
pub const CHAIR_TWIST_N_M_PER_RAD: f64 = 150.0;
/// Damping of the grip against twisting, N m s/rad.
pub const CHAIR_TWIST_DAMPING: f64 = 15.0;
/// Largest torque the grip transmits, N m: beyond it the chair turns in
/// the hand (as when it catches on the table).
pub const CHAIR_MAX_TORQUE_N_M: f64 = 25.0;
/// Spring stretch at which the chair slips from the gripper, metres.
pub const CHAIR_SLIP_M: f64 = 0.3;
/// Spring stretch beyond which the chair holds back the robot holding it,
/// metres: where the spring's pull reaches the grip's force limit.
pub const CHAIR_HOLD_M: f64 = CHAIR_MAX_FORCE_N / CHAIR_SPRING_N_PER_M;

/// How far (x, y) a hand that would end at `hand` is held back by the
/// chair's grasp point `grasp`, its stretch `start` before the motion: the
/// hand ends no further from the grasp than [`CHAIR_HOLD_M`] (or than it
/// already was), at the nearest such point, so it still moves along the
/// limit and towards the grasp. `None` when nothing holds it back.
pub(super) fn chair_hold_back(hand: [f64; 2], grasp: [f64; 2], start: f64) -> Option<[f64; 2]> {
    let delta = [hand[0] - grasp[0], hand[1] - grasp[1]];
    let stretch = (delta[0] * delta[0] + delta[1] * delta[1]).sqrt();
    let limit = CHAIR_HOLD_M.max(start);
    (stretch > limit).then(|| {
        let excess = 1.0 - limit / stretch;
        [delta[0] * excess, delta[1] * excess]
    })
}

/// Distance between two points of the plane.
pub(super) fn distance(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

impl World {
    /// The chair's grasp point (x, y) when robot `index` holds the chair.
    pub(super) fn chair_grasp_of(&self, index: usize) -> Option<[f64; 2]> {
        let (robot, local, _) = self.chair_grip?;
        let h = self.chair?;
        (robot == index).then(|| self.phys.pose(h).apply(local[0], local[1]))
    }

    pub(super) fn apply_chair_grip(&mut self) {
        let Some(h) = self.chair else { return };
        // User forces and torques persist in rapier until reset, each on its
        // own (a force at a point adds to the torque too): clear last
        // step's grip first, so the grip does not add up step after step
        // and a released chair is not pushed or turned on for ever.
        let body = &mut self.phys.bodies[h];
        body.reset_forces(true);
        body.reset_torques(true);
        let Some((robot, local, twist)) = self.chair_grip else {
            return;
        };
        let hand = self.hand_world(robot);
        let wrist = self.hand_yaw_world(robot);
        let (hand_vel, hand_angvel) = {
            let body = &self.phys.bodies[self.robots[robot].body];
            (
                body.velocity_at_point(&Point2::new(hand[0] as f32, hand[1] as f32)),
                body.angvel() as f64,
            )
        };
        let chair = &mut self.phys.bodies[h];
        let g = Pose2::from_iso(chair.position()).apply(local[0], local[1]);
        let gp = Point2::new(g[0] as f32, g[1] as f32);
        let delta = [hand[0] - g[0], hand[1] - g[1]];
        let stretch = (delta[0] * delta[0] + delta[1] * delta[1]).sqrt();
        if stretch > CHAIR_SLIP_M {
            self.chair_grip = None;
            let r = &mut self.robots[robot];
            r.holding = None;
            r.gripper_open = true;
            let event = format!(
                "{}: the chair slipped from the gripper (pulled {:.2} m from the grasp)",
                r.name, stretch
            );
            self.push_event(event);
            return;
        }
        let rel = hand_vel - chair.velocity_at_point(&gp);
        let mut f = [
            CHAIR_SPRING_N_PER_M * delta[0] + CHAIR_DAMPING_N_S_PER_M * rel.x as f64,
            CHAIR_SPRING_N_PER_M * delta[1] + CHAIR_DAMPING_N_S_PER_M * rel.y as f64,
        ];
        let n = (f[0] * f[0] + f[1] * f[1]).sqrt();
        if n > CHAIR_MAX_FORCE_N {
            f = [f[0] * CHAIR_MAX_FORCE_N / n, f[1] * CHAIR_MAX_FORCE_N / n];
        }
        chair.add_force_at_point(Vector2::new(f[0] as f32, f[1] as f32), gp, true);
        let yaw = chair.rotation().angle() as f64;
        let torque = CHAIR_TWIST_N_M_PER_RAD * wrap_angle(wrist + twist - yaw)
            + CHAIR_TWIST_DAMPING * (hand_angvel - chair.angvel() as f64);
        let torque = torque.clamp(-CHAIR_MAX_TORQUE_N_M, CHAIR_MAX_TORQUE_N_M);
        chair.add_torque(torque as f32, true);
    }
}
