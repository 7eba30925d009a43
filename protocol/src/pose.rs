//! `Pose2`, the SE(2) pose of the robots' API, and its one set of
//! conversions: to and from nalgebra's `Isometry2` and the wire's
//! `Pose2`, with the wire side checked and the bad field named.

use nalgebra::{Isometry2, Vector2};

use crate::pb::common as pb;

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

    /// The pose as an isometry (f32: the planners' and the physics' type).
    pub fn iso(self) -> Isometry2<f32> {
        Isometry2::new(Vector2::new(self.x as f32, self.y as f32), self.yaw as f32)
    }

    /// The pose of an isometry.
    pub fn from_iso(iso: &Isometry2<f32>) -> Self {
        Self::new(
            f64::from(iso.translation.x),
            f64::from(iso.translation.y),
            f64::from(iso.rotation.angle()),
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

    /// Every component is finite.
    pub fn is_finite(self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.yaw.is_finite()
    }

    /// The wire form.
    pub fn to_wire(self) -> pb::Pose2 {
        pb::Pose2 {
            x: self.x,
            y: self.y,
            yaw: self.yaw,
        }
    }

    /// A wire pose, checked: `field` names it in the error (`pose`,
    /// `waypoints[2]`, ...).
    pub fn from_wire(p: Option<&pb::Pose2>, field: &str) -> Result<Self, PoseDecodeError> {
        let p = p.ok_or_else(|| PoseDecodeError::Missing {
            field: field.to_owned(),
        })?;
        for (name, value, limit) in [
            ("x", p.x, MAX_POSITION_M),
            ("y", p.y, MAX_POSITION_M),
            ("yaw", p.yaw, MAX_YAW_RAD),
        ] {
            check_component(&format!("{field}.{name}"), value, limit)?;
        }
        Ok(Self::new(p.x, p.y, p.yaw))
    }
}

/// The largest distance from the playpen's origin a wire position may
/// have, metres: well beyond any pen, well short of what breaks the
/// physics (a body at 1e38 m overflows its bounding volumes).
pub const MAX_POSITION_M: f64 = 100.0;

/// The largest yaw a wire pose may have, radians (about 160 turns).
pub const MAX_YAW_RAD: f64 = 1e3;

/// One checked component of a wire pose or state: finite, and within
/// `limit` of zero. `field` names it (`pose.yaw`).
pub fn check_component(field: &str, value: f64, limit: f64) -> Result<f64, PoseDecodeError> {
    if !value.is_finite() {
        return Err(PoseDecodeError::NotFinite {
            field: field.to_owned(),
            value,
        });
    }
    if value.abs() > limit {
        return Err(PoseDecodeError::OutOfRange {
            field: field.to_owned(),
            value,
            limit,
        });
    }
    Ok(value)
}

/// Why a wire pose cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseDecodeError {
    /// The message has no pose where one is required.
    #[error("{field} is missing")]
    Missing {
        /// The field.
        field: String,
    },
    /// A component is NaN or infinite.
    #[error("{field} = {value}: must be finite")]
    NotFinite {
        /// The field, down to the component (`pose.yaw`).
        field: String,
        /// Its value.
        value: f64,
    },
    /// A component lies beyond the playpen's scale.
    #[error("{field} = {value}: must lie within [-{limit}, {limit}]")]
    OutOfRange {
        /// The field, down to the component.
        field: String,
        /// Its value.
        value: f64,
        /// The bound on its magnitude.
        limit: f64,
    },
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

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI, TAU};

    fn close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-9, "{a} != {b}");
    }

    #[test]
    fn wire_poses_beyond_the_playpen_scale_are_refused_naming_the_component() {
        let wire = |x, y, yaw| Some(pb::Pose2 { x, y, yaw });
        let e = Pose2::from_wire(wire(3.0, 2.5, 1e39).as_ref(), "pose").unwrap_err();
        assert_eq!(
            e.to_string(),
            "pose.yaw = 1000000000000000000000000000000000000000: must lie within [-1000, 1000]"
        );
        let e = Pose2::from_wire(wire(-100.5, 0.0, 0.0).as_ref(), "waypoints[2]").unwrap_err();
        assert!(e.to_string().starts_with("waypoints[2].x = -100.5"), "{e}");
        let e = Pose2::from_wire(wire(0.0, f64::NAN, 0.0).as_ref(), "goal").unwrap_err();
        assert!(
            e.to_string().starts_with("goal.y = NaN: must be finite"),
            "{e}"
        );
        let p = Pose2::from_wire(wire(100.0, -100.0, -1e3).as_ref(), "pose").unwrap();
        assert_eq!(p, Pose2::new(100.0, -100.0, -1e3));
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
    fn wire_poses_are_checked_and_the_field_named() {
        let pose = Pose2::new(1.0, 2.0, 0.5);
        assert_eq!(Pose2::from_wire(Some(&pose.to_wire()), "pose"), Ok(pose));
        let err = Pose2::from_wire(None, "waypoints[1]").expect_err("missing");
        assert_eq!(err.to_string(), "waypoints[1] is missing");
        let mut bad = pose.to_wire();
        bad.yaw = f64::NAN;
        let err = Pose2::from_wire(Some(&bad), "pose").expect_err("nan");
        assert!(err.to_string().starts_with("pose.yaw = NaN"), "{err}");
    }
}
