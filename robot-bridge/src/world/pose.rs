//! Pose maths on the floor plane: integrating a constant body twist. The
//! SE(2) [`Pose2`] and angle wrapping are the robots' API and live in the
//! `protocol` crate, with their nalgebra and wire conversions.

pub use protocol::{Pose2, wrap_angle};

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
    use std::f64::consts::{FRAC_PI_2, TAU};

    fn close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-9, "{a} != {b}");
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
