//! Base motion: per-step commands, the bridge's own navigation controller,
//! clipping at the railings (checked along the motion, so a fast step
//! cannot cut through a corner; a footprint keeps `railing_margin_m` from
//! them, and one already closer may still move away), and driving each
//! robot's base and hand towards what it was told.

use nalgebra::Vector2;

use super::chair::{chair_hold_back, distance};
use super::error::invalid_arg;
use super::{
    Command, Gripper, HAND_X_RANGE, HAND_Y_RANGE, HAND_Z_RANGE, HandPose, PEN_X_M, PEN_Y_M, Pose2,
    ROBOT_HALF_M, World, WorldError, integrate_twist, wrap_angle,
};

/// The state of a navigation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum NavStatus {
    /// No navigation was asked for.
    #[default]
    Idle,
    /// Under way.
    Running,
    /// At the final waypoint.
    Arrived,
    /// No progress for `NAV_STALL_S`.
    Blocked,
    /// The timeout passed first.
    TimedOut,
    /// Stopped by `stop` or a command.
    Cancelled,
}

const NAV_STALL_S: f64 = 3.0;

/// Waypoints one navigation may have.
pub const MAX_WAYPOINTS: usize = 256;

#[derive(Debug, Clone)]
pub(super) struct Navigation {
    waypoints: Vec<Pose2>,
    next: usize,
    deadline_s: f64,
    best_dist: f64,
    best_at_s: f64,
}

#[derive(Debug, Clone, Copy)]
pub(super) struct ActiveCommand {
    vel: [f64; 3],
    until_s: f64,
}

/// What a command did.
#[derive(Debug, Clone, PartialEq)]
pub struct CommandOutcome {
    /// Fraction of the commanded base motion the railings allow (1: all).
    pub allowed_fraction: f64,
    /// Events of the step (a grasp slipping, a release).
    pub events: Vec<String>,
}

impl World {
    /// Checks a command; every field is named when out of range.
    pub fn validate_command(&self, c: &Command) -> Result<(), WorldError> {
        let lin = self.cfg.max_speed_mps * self.cfg.control_dt_s * (1.0 + 1e-6);
        let ang = self.cfg.max_yaw_rate_rps * self.cfg.control_dt_s * (1.0 + 1e-6);
        let checks: [(&str, f64, f64, f64); 7] = [
            ("base_dx_m", c.base_dx_m, -lin, lin),
            ("base_dy_m", c.base_dy_m, -lin, lin),
            ("base_dyaw_rad", c.base_dyaw_rad, -ang, ang),
            ("hand_x_m", c.hand.x, HAND_X_RANGE[0], HAND_X_RANGE[1]),
            ("hand_y_m", c.hand.y, HAND_Y_RANGE[0], HAND_Y_RANGE[1]),
            ("hand_z_m", c.hand.z, HAND_Z_RANGE[0], HAND_Z_RANGE[1]),
            (
                "hand_yaw_rad",
                c.hand.yaw,
                -std::f64::consts::PI,
                std::f64::consts::PI,
            ),
        ];
        for (field, value, lo, hi) in checks {
            if !value.is_finite() {
                return Err(invalid_arg(field, value, "must be a finite number"));
            }
            if value < lo || value > hi {
                return Err(invalid_arg(
                    field,
                    value,
                    format!("must be within {lo:.4}..={hi:.4} for one control step"),
                ));
            }
        }
        Ok(())
    }

    /// Starts one control step of robot `index`; it runs for
    /// `control_dt_s` of simulated time as the world steps. Cancels a
    /// navigation under way.
    pub fn command(&mut self, index: usize, c: &Command) -> Result<CommandOutcome, WorldError> {
        self.validate_command(c)?;
        let dt = self.cfg.control_dt_s;
        let vel = [c.base_dx_m / dt, c.base_dy_m / dt, c.base_dyaw_rad / dt];
        let start = self.robot_pose(index);
        let allowed = self.allowed_fraction(start, vel, dt);
        let r = &mut self.robots[index];
        if r.nav.take().is_some() {
            r.nav_status = NavStatus::Cancelled;
        }
        if allowed < 1.0 {
            r.clipped_commands += 1;
        }
        r.held_reported = false;
        r.command = Some(ActiveCommand {
            vel,
            until_s: self.time_s + dt - 1e-9,
        });
        r.hand_target = c.hand;
        let events = match c.gripper {
            Gripper::Keep => None,
            Gripper::Close => self.set_gripper(index, false),
            Gripper::Open => self.set_gripper(index, true),
        }
        .into_iter()
        .collect();
        Ok(CommandOutcome {
            allowed_fraction: allowed,
            events,
        })
    }

    /// Holds robot `index`'s body twist `vel` (forward and leftward m/s,
    /// rad/s, body frame) until simulated time `until_s`, as a Spot holds
    /// a velocity command until its end time; cancels a navigation under
    /// way. A twist beyond the robot's limits is refused naming the field.
    pub fn hold_velocity(
        &mut self,
        index: usize,
        vel: [f64; 3],
        until_s: f64,
    ) -> Result<(), WorldError> {
        let lin = self.cfg.max_speed_mps * (1.0 + 1e-6);
        let ang = self.cfg.max_yaw_rate_rps * (1.0 + 1e-6);
        let checks = [
            ("v_x", vel[0], lin),
            ("v_y", vel[1], lin),
            ("v_rot", vel[2], ang),
        ];
        for (field, value, limit) in checks {
            if !value.is_finite() || value.abs() > limit {
                return Err(invalid_arg(
                    field,
                    value,
                    format!("must be within -{limit:.4}..={limit:.4}"),
                ));
            }
        }
        let r = &mut self.robots[index];
        if r.nav.take().is_some() {
            r.nav_status = NavStatus::Cancelled;
        }
        r.held_reported = false;
        r.command = Some(ActiveCommand { vel, until_s });
        Ok(())
    }

    /// The largest fraction of a constant body twist held for `dt` that
    /// keeps the footprint `railing_margin_m` inside the pen (1: all).
    fn allowed_fraction(&self, start: Pose2, vel: [f64; 3], dt: f64) -> f64 {
        railing_fraction(self.cfg.railing_margin_m, start, vel, dt)
    }

    pub(super) fn footprint_clear(&self, pose: Pose2) -> bool {
        clearance(pose) >= self.cfg.railing_margin_m
    }

    /// Sets robot `index`'s hand target relative to the body; a target
    /// outside the arm's ranges is refused naming the field.
    pub fn set_hand_target(&mut self, index: usize, hand: HandPose) -> Result<(), WorldError> {
        let checks: [(&str, f64, [f64; 2]); 4] = [
            ("hand_x_m", hand.x, HAND_X_RANGE),
            ("hand_y_m", hand.y, HAND_Y_RANGE),
            ("hand_z_m", hand.z, HAND_Z_RANGE),
            (
                "hand_yaw_rad",
                hand.yaw,
                [-std::f64::consts::PI, std::f64::consts::PI],
            ),
        ];
        for (field, value, [lo, hi]) in checks {
            if !(value.is_finite() && (lo..=hi).contains(&value)) {
                return Err(invalid_arg(
                    field,
                    value,
                    format!("must be within {lo:.4}..={hi:.4}"),
                ));
            }
        }
        self.robots[index].hand_target = hand;
        Ok(())
    }

    /// Opens or closes robot `index`'s gripper; opening lets go of what
    /// the hand holds (the event, if it held something).
    pub fn set_gripper(&mut self, index: usize, open: bool) -> Option<String> {
        let event = if open { self.release(index) } else { None };
        self.robots[index].gripper_open = open;
        event
    }

    /// Starts a navigation through `waypoints` (the last one is the goal),
    /// executed by the bridge's own controller; `timeout_s` of simulated
    /// time at most.
    pub fn navigate(
        &mut self,
        index: usize,
        waypoints: &[Pose2],
        timeout_s: f64,
    ) -> Result<(), WorldError> {
        if waypoints.is_empty() {
            return Err(invalid_arg("waypoints", "[]", "at least one waypoint"));
        }
        if waypoints.len() > MAX_WAYPOINTS {
            return Err(invalid_arg(
                "waypoints",
                format!("{} waypoints", waypoints.len()),
                format!("at most {MAX_WAYPOINTS}"),
            ));
        }
        if !(timeout_s.is_finite() && timeout_s > 0.0 && timeout_s <= 3600.0) {
            return Err(invalid_arg(
                "timeout_s",
                timeout_s,
                "must be within (0, 3600]",
            ));
        }
        for (i, w) in waypoints.iter().enumerate() {
            if !w.is_finite() {
                return Err(invalid_arg(
                    &format!("waypoints[{i}]"),
                    format!("({}, {}, {})", w.x, w.y, w.yaw),
                    "must be finite",
                ));
            }
            if !self.footprint_clear(*w) {
                return Err(invalid_arg(
                    &format!("waypoints[{i}]"),
                    format!("({:.3}, {:.3}, {:.3})", w.x, w.y, w.yaw),
                    "puts the robot's footprint into the railings",
                ));
            }
        }
        let now = self.time_s;
        let r = &mut self.robots[index];
        r.command = None;
        r.held_reported = false;
        r.nav = Some(Navigation {
            waypoints: waypoints.to_vec(),
            next: 0,
            deadline_s: now + timeout_s,
            best_dist: f64::INFINITY,
            best_at_s: now,
        });
        r.nav_status = NavStatus::Running;
        Ok(())
    }

    /// Stops robot `index`: no motion, no navigation.
    pub fn stop(&mut self, index: usize) {
        let r = &mut self.robots[index];
        r.command = None;
        if r.nav.take().is_some() {
            r.nav_status = NavStatus::Cancelled;
        }
        r.hand_target = r.hand;
    }

    pub(super) fn drive_robot(&mut self, i: usize, dt: f64) {
        let pose = self.robot_pose(i);
        let now = self.time_s;
        let (vmax, wmax) = (self.cfg.max_speed_mps, self.cfg.max_yaw_rate_rps);
        let mut vel = [0.0; 3];
        let r = &mut self.robots[i];
        if let Some(nav) = &mut r.nav {
            match nav_velocity(pose, nav, now, vmax, wmax) {
                Ok(v) => vel = v,
                Err(status) => {
                    r.nav = None;
                    r.nav_status = status;
                }
            }
        } else if let Some(c) = r.command {
            if now < c.until_s {
                vel = c.vel;
            } else {
                r.command = None;
            }
        }
        vel[0] = vel[0].clamp(-vmax, vmax);
        vel[1] = vel[1].clamp(-vmax, vmax);
        vel[2] = vel[2].clamp(-wmax, wmax);
        let allowed = if vel == [0.0; 3] {
            1.0
        } else {
            self.allowed_fraction(pose, vel, dt)
        };
        if allowed < 1.0 {
            self.robots[i].clipped_steps += 1;
        }
        let vel = vel.map(|x| x * allowed);
        let (s, c) = pose.yaw.sin_cos();
        let mut world_v = [c * vel[0] - s * vel[1], s * vel[0] + c * vel[1]];
        let mut yaw_rate = vel[2];
        let after = |v: [f64; 2], w: f64| {
            Pose2::new(pose.x + v[0] * dt, pose.y + v[1] * dt, pose.yaw + w * dt)
        };
        // A chair in hand that does not follow holds the base back: the
        // body keeps its turn and moves no further from the chair than
        // the hand may go (rapier moves it straight at `world_v`).
        let grasp = self.chair_grasp_of(i);
        let hand = self.robots[i].hand;
        let mut held_back = false;
        if let Some(g) = grasp
            && vel != [0.0; 3]
        {
            let start = distance(pose.apply(hand.x, hand.y), g);
            let to = after(world_v, yaw_rate).apply(hand.x, hand.y);
            if let Some(pull) = chair_hold_back(to, g, start) {
                let held = [world_v[0] - pull[0] / dt, world_v[1] - pull[1] / dt];
                // Held back towards the chair, the footprint still keeps
                // off the railings; where it would not, the base stays.
                let end = after(held, yaw_rate);
                if clearance(end) >= self.cfg.railing_margin_m.min(clearance(pose)) {
                    world_v = held;
                } else {
                    (world_v, yaw_rate) = ([0.0; 2], 0.0);
                }
                held_back = true;
            }
        }
        let body_after = after(world_v, yaw_rate);
        let body = &mut self.phys.bodies[self.robots[i].body];
        body.set_linvel(Vector2::new(world_v[0] as f32, world_v[1] as f32), true);
        body.set_angvel(yaw_rate as f32, true);
        // The hand moves towards its target at the hand's speed limit, and
        // no further from a chair in hand than the chair lets it.
        let r = &mut self.robots[i];
        let step = self.cfg.max_hand_speed_mps * dt;
        let d = [
            r.hand_target.x - r.hand.x,
            r.hand_target.y - r.hand.y,
            r.hand_target.z - r.hand.z,
        ];
        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let k = if n > step { step / n } else { 1.0 };
        let mut moved = [d[0] * k, d[1] * k, d[2] * k];
        if let Some(g) = grasp
            && (d[0], d[1]) != (0.0, 0.0)
        {
            let start = distance(body_after.apply(hand.x, hand.y), g);
            let to = body_after.apply(hand.x + moved[0], hand.y + moved[1]);
            if let Some(pull) = chair_hold_back(to, g, start) {
                // The pull in the body's frame.
                let (s, c) = body_after.yaw.sin_cos();
                let x = (hand.x + moved[0] - (c * pull[0] + s * pull[1]))
                    .clamp(HAND_X_RANGE[0], HAND_X_RANGE[1]);
                let y = (hand.y + moved[1] - (-s * pull[0] + c * pull[1]))
                    .clamp(HAND_Y_RANGE[0], HAND_Y_RANGE[1]);
                moved[0] = x - hand.x;
                moved[1] = y - hand.y;
                held_back = true;
            }
        }
        if held_back {
            self.held_back(i);
        }
        let r = &mut self.robots[i];
        r.hand.x += moved[0];
        r.hand.y += moved[1];
        r.hand.z += moved[2];
        let dyaw = wrap_angle(r.hand_target.yaw - r.hand.yaw);
        r.hand.yaw = wrap_angle(r.hand.yaw + dyaw.clamp(-3.0 * dt, 3.0 * dt));
    }
}

impl World {
    /// Counts a physics step whose motion a chair in hand held back, and
    /// says so once a command.
    fn held_back(&mut self, index: usize) {
        let r = &mut self.robots[index];
        r.held_steps += 1;
        if !r.held_reported {
            r.held_reported = true;
            let event = format!(
                "{}: the chair in hand holds the robot back (it does not follow)",
                r.name
            );
            self.push_event(event);
        }
    }
}

/// Smallest distance from the footprint's corners at `pose` to the
/// railings.
pub fn clearance(pose: Pose2) -> f64 {
    footprint_corners(pose)
        .iter()
        .map(|[x, y]| x.min(PEN_X_M - x).min(*y).min(PEN_Y_M - y))
        .fold(f64::INFINITY, f64::min)
}

/// The largest fraction of the body twist `vel` (body frame) held for
/// `dt` from `start` that keeps the footprint `margin_m` inside the pen
/// (1: all), checked along the motion; a footprint already closer may
/// still move away. The playpen and the Spot bridge clip alike.
pub fn railing_fraction(margin_m: f64, start: Pose2, vel: [f64; 3], dt: f64) -> f64 {
    let at = |s: f64| integrate_twist(start, vel, dt * s);
    largest_fraction(|s| clearance(at(s)) >= margin_m || clearance(at(s)) >= clearance(start))
}

/// The largest fraction `s` of a motion (0..=1) up to which `ok(s)` holds
/// all along: sampled in twentieths, then bisected where it first fails.
pub(super) fn largest_fraction(ok: impl Fn(f64) -> bool) -> f64 {
    const SAMPLES: usize = 20;
    for k in 1..=SAMPLES {
        let s = k as f64 / SAMPLES as f64;
        if !ok(s) {
            let (mut lo, mut hi) = ((k - 1) as f64 / SAMPLES as f64, s);
            for _ in 0..12 {
                let mid = 0.5 * (lo + hi);
                if ok(mid) {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            return lo;
        }
    }
    1.0
}

/// The footprint's corners at `pose`.
pub fn footprint_corners(pose: Pose2) -> [[f64; 2]; 4] {
    let [hx, hy] = ROBOT_HALF_M;
    [
        pose.apply(hx, hy),
        pose.apply(hx, -hy),
        pose.apply(-hx, hy),
        pose.apply(-hx, -hy),
    ]
}

/// The navigation controller: body-frame velocity towards the current
/// waypoint, or the navigation's end state.
fn nav_velocity(
    pose: Pose2,
    nav: &mut Navigation,
    now: f64,
    vmax: f64,
    wmax: f64,
) -> Result<[f64; 3], NavStatus> {
    if now > nav.deadline_s {
        return Err(NavStatus::TimedOut);
    }
    loop {
        let w = nav.waypoints[nav.next];
        let last = nav.next + 1 == nav.waypoints.len();
        let local = pose.inverse_apply(w.x, w.y);
        let dist = (local[0] * local[0] + local[1] * local[1]).sqrt();
        let dyaw = wrap_angle(w.yaw - pose.yaw);
        let (pos_tol, yaw_tol) = if last { (0.03, 0.05) } else { (0.12, 0.3) };
        if dist < pos_tol && dyaw.abs() < yaw_tol {
            if last {
                return Err(NavStatus::Arrived);
            }
            nav.next += 1;
            nav.best_dist = f64::INFINITY;
            nav.best_at_s = now;
            continue;
        }
        let progress = dist + 0.3 * dyaw.abs();
        if progress < nav.best_dist - 0.01 {
            nav.best_dist = progress;
            nav.best_at_s = now;
        } else if now - nav.best_at_s > NAV_STALL_S {
            return Err(NavStatus::Blocked);
        }
        let gain = 1.5;
        let mut vx = gain * local[0];
        let mut vy = gain * local[1];
        let n = (vx * vx + vy * vy).sqrt();
        if n > vmax {
            vx *= vmax / n;
            vy *= vmax / n;
        }
        let w = (2.0 * dyaw).clamp(-wmax, wmax);
        return Ok([vx, vy, w]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    fn close2(a: [f64; 2], b: [f64; 2]) {
        assert!(
            (a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9,
            "{a:?} != {b:?}"
        );
    }

    fn nav(waypoints: &[Pose2], deadline_s: f64) -> Navigation {
        Navigation {
            waypoints: waypoints.to_vec(),
            next: 0,
            deadline_s,
            best_dist: f64::INFINITY,
            best_at_s: 0.0,
        }
    }

    #[test]
    fn footprint_corners_at_a_known_pose() {
        let c = footprint_corners(Pose2::new(2.0, 1.0, 0.0));
        close2(c[0], [2.55, 1.25]);
        close2(c[1], [2.55, 0.75]);
        close2(c[2], [1.45, 1.25]);
        close2(c[3], [1.45, 0.75]);
        // Turned a quarter left, the long side runs along y.
        let c = footprint_corners(Pose2::new(3.0, 2.0, FRAC_PI_2));
        close2(c[0], [2.75, 2.55]);
        close2(c[1], [3.25, 2.55]);
        close2(c[2], [2.75, 1.45]);
        close2(c[3], [3.25, 1.45]);
    }

    #[test]
    fn nav_velocity_heads_for_the_goal_within_the_limits() {
        let pose = Pose2::new(1.0, 1.0, 0.0);
        let mut n = nav(&[Pose2::new(3.0, 1.0, 0.0)], 10.0);
        let v = nav_velocity(pose, &mut n, 0.0, 0.5, 0.8).unwrap();
        assert!((v[0] - 0.5).abs() < 1e-12 && v[1].abs() < 1e-12 && v[2] == 0.0);
        // Near the goal the gain, not the limit, sets the speed; the goal
        // is to the body's left.
        let mut n = nav(&[Pose2::new(1.0, 1.1, 1.0)], 10.0);
        let v = nav_velocity(pose, &mut n, 0.0, 0.5, 0.8).unwrap();
        assert!(v[0].abs() < 1e-12 && (v[1] - 0.15).abs() < 1e-12);
        assert_eq!(v[2], 0.8);
    }

    #[test]
    fn nav_velocity_ends_at_the_last_waypoint_and_at_the_deadline() {
        let pose = Pose2::new(2.0, 2.0, 0.5);
        let goal = Pose2::new(2.01, 2.0, 0.52);
        let mut n = nav(&[goal], 10.0);
        assert_eq!(
            nav_velocity(pose, &mut n, 1.0, 0.5, 0.8),
            Err(NavStatus::Arrived)
        );
        let mut n = nav(&[Pose2::new(4.0, 2.0, 0.0)], 10.0);
        assert_eq!(
            nav_velocity(pose, &mut n, 10.5, 0.5, 0.8),
            Err(NavStatus::TimedOut)
        );
    }

    #[test]
    fn nav_velocity_passes_intermediate_waypoints_loosely() {
        // 0.1 m off: past an intermediate waypoint, short of a goal.
        let pose = Pose2::new(2.0, 2.0, 0.0);
        let via = Pose2::new(2.1, 2.0, 0.2);
        let mut n = nav(&[via, Pose2::new(2.0, 4.0, 0.0)], 10.0);
        let v = nav_velocity(pose, &mut n, 0.0, 0.5, 0.8).unwrap();
        assert_eq!(n.next, 1);
        assert!(v[0].abs() < 1e-12 && (v[1] - 0.5).abs() < 1e-12, "{v:?}");
        let mut n = nav(&[via], 10.0);
        assert!(nav_velocity(pose, &mut n, 0.0, 0.5, 0.8).is_ok());
    }

    #[test]
    fn nav_velocity_reports_a_stall() {
        let pose = Pose2::new(1.0, 1.0, 0.0);
        let mut n = nav(&[Pose2::new(3.0, 1.0, 0.0)], 100.0);
        assert!(nav_velocity(pose, &mut n, 0.0, 0.5, 0.8).is_ok());
        assert!(nav_velocity(pose, &mut n, NAV_STALL_S - 0.1, 0.5, 0.8).is_ok());
        assert_eq!(
            nav_velocity(pose, &mut n, NAV_STALL_S + 0.1, 0.5, 0.8),
            Err(NavStatus::Blocked)
        );
    }
}
