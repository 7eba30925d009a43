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
        for (name, value) in [("x", p.x), ("y", p.y), ("yaw", p.yaw)] {
            if !value.is_finite() {
                return Err(PoseDecodeError::NotFinite {
                    field: format!("{field}.{name}"),
                    value,
                });
            }
        }
        Ok(Self::new(p.x, p.y, p.yaw))
    }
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
    use std::f64::consts::PI;

    #[test]
    fn wrap_angle_lands_in_the_half_open_range() {
        for a in [-7.0 * PI, -PI, -0.3, 0.0, 0.3, PI, 3.5 * PI, 100.0] {
            let w = wrap_angle(a);
            assert!(w > -PI - 1e-12 && w <= PI + 1e-12, "{a} -> {w}");
            // The same direction.
            assert!((w.cos() - a.cos()).abs() < 1e-9 && (w.sin() - a.sin()).abs() < 1e-9);
        }
        assert_eq!(wrap_angle(-PI), PI);
        assert_eq!(wrap_angle(0.25), 0.25);
    }

    #[test]
    fn apply_and_inverse_apply_are_inverse() {
        let pose = Pose2::new(1.5, -0.4, 2.1);
        let p = pose.apply(0.3, -0.7);
        let b = pose.inverse_apply(p[0], p[1]);
        assert!((b[0] - 0.3).abs() < 1e-12 && (b[1] + 0.7).abs() < 1e-12);
        // A quarter turn maps the body's x axis to the playpen's y axis.
        let q = Pose2::new(0.0, 0.0, PI / 2.0).apply(1.0, 0.0);
        assert!(q[0].abs() < 1e-12 && (q[1] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn isometry_round_trip() {
        let pose = Pose2::new(2.0, 3.0, -1.2);
        let back = Pose2::from_iso(&pose.iso());
        assert!((back.x - 2.0).abs() < 1e-6 && (back.y - 3.0).abs() < 1e-6);
        assert!((back.yaw + 1.2).abs() < 1e-6);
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
