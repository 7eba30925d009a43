//! Pose maths on the floor plane: the SE(2) [`Pose2`], angle wrapping and
//! integrating a constant body twist. Depends on nothing else of the world
//! (only nalgebra and std), so it can be shared with the robots' clients.

use nalgebra::{Isometry2, Vector2};

/// An SE(2) pose in the playpen frame (x east, y north, yaw from x).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pose2 {
    /// Metres.
    pub x: f64,
    /// Metres.
    pub y: f64,
    /// Radians.
    pub yaw: f64,
}

impl Pose2 {
    /// A pose.
    pub fn new(x: f64, y: f64, yaw: f64) -> Self {
        Self { x, y, yaw }
    }

    pub(super) fn iso(self) -> Isometry2<f32> {
        Isometry2::new(Vector2::new(self.x as f32, self.y as f32), self.yaw as f32)
    }

    pub(super) fn from_iso(iso: &Isometry2<f32>) -> Self {
        Self::new(
            iso.translation.x as f64,
            iso.translation.y as f64,
            iso.rotation.angle() as f64,
        )
    }

    /// The playpen point of body-frame point `(bx, by)`.
    pub fn apply(self, bx: f64, by: f64) -> [f64; 2] {
        let (s, c) = self.yaw.sin_cos();
        [self.x + c * bx - s * by, self.y + s * bx + c * by]
    }

    /// The body-frame coordinates of playpen point `(px, py)`.
    pub fn inverse_apply(self, px: f64, py: f64) -> [f64; 2] {
        let (s, c) = self.yaw.sin_cos();
        let (dx, dy) = (px - self.x, py - self.y);
        [c * dx + s * dy, -s * dx + c * dy]
    }

    pub(super) fn is_finite(self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.yaw.is_finite()
    }
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let mut a = a % std::f64::consts::TAU;
    if a > std::f64::consts::PI {
        a -= std::f64::consts::TAU;
    } else if a <= -std::f64::consts::PI {
        a += std::f64::consts::TAU;
    }
    a
}

/// The pose after holding body twist `vel` (vx, vy, omega) for `t` seconds.
pub fn integrate_twist(start: Pose2, vel: [f64; 3], t: f64) -> Pose2 {
    const N: usize = 8;
    let h = t / N as f64;
    let mut p = start;
    for _ in 0..N {
        let mid_yaw = p.yaw + 0.5 * vel[2] * h;
        let (s, c) = mid_yaw.sin_cos();
        p.x += (c * vel[0] - s * vel[1]) * h;
        p.y += (s * vel[0] + c * vel[1]) * h;
        p.yaw += vel[2] * h;
    }
    p.yaw = wrap_angle(p.yaw);
    p
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI, TAU};

    fn close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-9, "{a} != {b}");
    }

    #[test]
    fn wrap_angle_keeps_angles_already_in_range() {
        for a in [0.0, 0.5, -0.5, 3.0, -3.0, PI] {
            assert_eq!(wrap_angle(a), a);
        }
    }

    #[test]
    fn wrap_angle_lands_in_the_half_open_range() {
        for k in -200..=200 {
            let a = k as f64 * 0.37;
            let w = wrap_angle(a);
            assert!(w > -PI && w <= PI, "wrap_angle({a}) = {w}");
            // The same direction: a whole number of turns away.
            let turns = (a - w) / TAU;
            close(turns, turns.round());
        }
        close(wrap_angle(-PI), PI);
        close(wrap_angle(TAU + 1.0), 1.0);
        close(wrap_angle(1.5 * PI), -0.5 * PI);
        close(wrap_angle(-1.5 * PI), 0.5 * PI);
    }

    #[test]
    fn apply_and_inverse_apply_are_inverses() {
        let pose = Pose2::new(1.5, -2.0, 2.4);
        for (bx, by) in [(0.0, 0.0), (1.0, 0.0), (-0.3, 0.7), (2.5, -1.25)] {
            let [px, py] = pose.apply(bx, by);
            let [rx, ry] = pose.inverse_apply(px, py);
            close(rx, bx);
            close(ry, by);
        }
        // A quarter turn maps the body's forward axis onto playpen +y.
        let [px, py] = Pose2::new(1.0, 2.0, FRAC_PI_2).apply(1.0, 0.0);
        close(px, 1.0);
        close(py, 3.0);
    }

    #[test]
    fn iso_round_trip_keeps_the_pose() {
        let pose = Pose2::new(2.25, 1.5, -1.0);
        let back = Pose2::from_iso(&pose.iso());
        // The isometry is f32.
        assert!((back.x - pose.x).abs() < 1e-6);
        assert!((back.y - pose.y).abs() < 1e-6);
        assert!((back.yaw - pose.yaw).abs() < 1e-6);
        assert!(!Pose2::new(f64::NAN, 0.0, 0.0).is_finite());
        assert!(!Pose2::new(0.0, 0.0, f64::INFINITY).is_finite());
        assert!(pose.is_finite());
    }

    #[test]
    fn integrate_twist_drives_straight_along_the_heading() {
        let start = Pose2::new(1.0, 2.0, FRAC_PI_2);
        let end = integrate_twist(start, [0.5, 0.0, 0.0], 2.0);
        close(end.x, 1.0);
        close(end.y, 3.0);
        close(end.yaw, FRAC_PI_2);
        // Sideways motion is to the body's left.
        let end = integrate_twist(Pose2::new(0.0, 0.0, 0.0), [0.0, 0.25, 0.0], 4.0);
        close(end.x, 0.0);
        close(end.y, 1.0);
    }

    #[test]
    fn integrate_twist_turns_in_place_and_wraps() {
        let start = Pose2::new(3.0, 1.0, 3.0);
        let end = integrate_twist(start, [0.0, 0.0, 0.5], 1.0);
        close(end.x, 3.0);
        close(end.y, 1.0);
        close(end.yaw, 3.5 - TAU);
    }

    #[test]
    fn integrate_twist_follows_the_arc_of_a_turning_base() {
        // v = 1 m/s, w = 1 rad/s for pi/2 s: a quarter circle of radius 1.
        let end = integrate_twist(Pose2::default(), [1.0, 0.0, 1.0], FRAC_PI_2);
        // Eight midpoint steps cut the arc's chords slightly short.
        assert!((end.x - 1.0).abs() < 5e-3, "{end:?}");
        assert!((end.y - 1.0).abs() < 5e-3, "{end:?}");
        close(end.yaw, FRAC_PI_2);
    }

    #[test]
    fn integrate_twist_for_no_time_is_the_start() {
        let start = Pose2::new(0.4, 0.6, -2.0);
        assert_eq!(integrate_twist(start, [0.7, -0.2, 1.1], 0.0), start);
    }
}
