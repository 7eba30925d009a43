//! From a mask and a depth image to an object's state: back-projection
//! through the pinhole intrinsics, the camera's pose in the playpen, and
//! robust (trimmed) statistics of the resulting point cloud.

use nalgebra::{Isometry3, Matrix2, Point2, Point3, SymmetricEigen};

pub use protocol::camera::Intrinsics;

/// Why intrinsics or images cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GeometryError {
    /// An intrinsic is NaN, infinite, or a focal length is not positive.
    #[error(transparent)]
    Intrinsics(#[from] protocol::camera::IntrinsicsError),
    /// Depth and mask sizes differ.
    #[error("depth has {depth} pixels but the mask has {mask}")]
    SizeMismatch {
        /// Depth pixels.
        depth: usize,
        /// Mask pixels.
        mask: usize,
    },
}

/// The playpen-frame points of the masked pixels with a valid depth.
pub fn masked_points(
    mask: &[bool],
    depth_m: &[f32],
    width: usize,
    intrinsics: &Intrinsics,
    camera_in_world: &Isometry3<f64>,
) -> Result<Vec<Point3<f64>>, GeometryError> {
    intrinsics.validate()?;
    if mask.len() != depth_m.len() {
        return Err(GeometryError::SizeMismatch {
            depth: depth_m.len(),
            mask: mask.len(),
        });
    }
    Ok(mask
        .iter()
        .zip(depth_m)
        .enumerate()
        .filter(|(_, (m, d))| **m && d.is_finite() && **d > 0.0)
        .map(|(i, (_, d))| {
            let (u, v) = ((i % width) as f64 + 0.5, (i / width) as f64 + 0.5);
            camera_in_world * intrinsics.back_project(u, v, f64::from(*d))
        })
        .collect())
}

/// An object's state estimated from its points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObjectState {
    /// Centroid on the floor plane (playpen x, y).
    pub centroid: Point2<f64>,
    /// Yaw of the principal axis, in `[0, pi)` (an axis has no direction).
    pub yaw_rad: f64,
    /// Height of the highest points (the `top_quantile` height), metres.
    pub height_m: f64,
    /// Points kept after trimming.
    pub points: usize,
    /// Whether `yaw_rad` is a direction (the chair's forward, found from
    /// its backrest and seat) rather than an axis known only up to pi.
    pub directed: bool,
}

/// The state of the object whose points are `points`. Points farther from
/// the median (in the floor plane) than the `keep` quantile of distances
/// are dropped first, so mask bleed and depth outliers do not drag the
/// estimate; `None` with fewer than 3 points.
pub fn object_state(points: &[Point3<f64>], keep: f64, top_quantile: f64) -> Option<ObjectState> {
    if points.len() < 3 {
        return None;
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let mx = median(points.iter().map(|p| p.x).collect());
    let my = median(points.iter().map(|p| p.y).collect());
    let mut by_distance: Vec<(f64, &Point3<f64>)> = points
        .iter()
        .map(|p| (((p.x - mx).powi(2) + (p.y - my).powi(2)).sqrt(), p))
        .collect();
    by_distance.sort_by(|a, b| a.0.total_cmp(&b.0));
    let n = ((points.len() as f64 * keep.clamp(0.1, 1.0)).ceil() as usize).max(3);
    let kept: Vec<&Point3<f64>> = by_distance.iter().take(n).map(|(_, p)| *p).collect();
    let count = kept.len() as f64;
    let cx = kept.iter().map(|p| p.x).sum::<f64>() / count;
    let cy = kept.iter().map(|p| p.y).sum::<f64>() / count;
    let mut cov = Matrix2::zeros();
    for p in &kept {
        let d = nalgebra::Vector2::new(p.x - cx, p.y - cy);
        cov += d * d.transpose();
    }
    let eigen = SymmetricEigen::new(cov / count);
    let major = if eigen.eigenvalues[0] >= eigen.eigenvalues[1] {
        0
    } else {
        1
    };
    let axis = eigen.eigenvectors.column(major);
    let yaw = axis[1].atan2(axis[0]).rem_euclid(std::f64::consts::PI);
    let mut heights: Vec<f64> = kept.iter().map(|p| p.z).collect();
    heights.sort_by(f64::total_cmp);
    let top = ((heights.len() - 1) as f64 * top_quantile.clamp(0.0, 1.0)).round() as usize;
    Some(ObjectState {
        centroid: Point2::new(cx, cy),
        yaw_rad: yaw,
        height_m: heights[top],
        points: kept.len(),
        directed: false,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    fn k() -> Intrinsics {
        Intrinsics {
            fx: 100.0,
            fy: 100.0,
            cx: 64.0,
            cy: 48.0,
        }
    }

    #[test]
    fn bad_intrinsics_and_sizes_are_named() {
        let mut bad = k();
        bad.fy = f64::NAN;
        assert!(
            bad.validate()
                .expect_err("nan")
                .to_string()
                .contains("intrinsics.fy")
        );
        bad.fy = 0.0;
        assert!(bad.validate().is_err());
        let err = masked_points(&[true; 4], &[1.0; 3], 2, &k(), &Isometry3::identity())
            .expect_err("sizes");
        assert_eq!(err, GeometryError::SizeMismatch { depth: 3, mask: 4 });
    }

    #[test]
    fn a_floor_patch_seen_from_above_lands_where_it_is() {
        // A camera 3 m up looking straight down (camera z = world -z).
        let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let camera_in_world = Isometry3::from_parts(Translation3::new(1.0, 2.0, 3.0), down);
        let (w, h) = (128usize, 96usize);
        // Every pixel sees the floor (depth 3 m); the mask is a 20x10 box
        // centred at pixel (84, 48), i.e. 0.6 m right of the optical axis.
        let depth = vec![3.0f32; w * h];
        let mask: Vec<bool> = (0..w * h)
            .map(|i| {
                let (u, v) = (i % w, i / w);
                (74..94).contains(&u) && (43..53).contains(&v)
            })
            .collect();
        let points = masked_points(&mask, &depth, w, &k(), &camera_in_world).expect("points");
        assert_eq!(points.len(), 200);
        let state = object_state(&points, 1.0, 1.0).expect("state");
        // Pixel offset +20 at 3 m and f = 100 px: +0.6 m along camera x = world x.
        assert!((state.centroid.x - 1.6).abs() < 0.01, "{state:?}");
        assert!((state.centroid.y - 2.0).abs() < 0.01, "{state:?}");
        assert!(state.height_m.abs() < 1e-9);
        // The box is longer along x: yaw 0 (or pi, the same axis).
        assert!(state.yaw_rad < 0.05 || state.yaw_rad > std::f64::consts::PI - 0.05);
    }

    #[test]
    fn trimming_ignores_bleed_and_the_axis_follows_the_object() {
        // A 1.0 x 0.2 m bar turned 30 degrees, centred at (2, 1), 0.5 m tall.
        let yaw = 30f64.to_radians();
        let mut points = Vec::new();
        for i in 0..50 {
            for j in 0..10 {
                let (a, b) = (i as f64 / 49.0 - 0.5, 0.2 * (j as f64 / 9.0 - 0.5));
                let z = if i % 7 == 0 { 0.5 } else { 0.1 };
                points.push(Point3::new(
                    2.0 + a * yaw.cos() - b * yaw.sin(),
                    1.0 + a * yaw.sin() + b * yaw.cos(),
                    z,
                ));
            }
        }
        // Mask bleed: a few points of the wall far behind.
        for k in 0..20 {
            points.push(Point3::new(5.0 + k as f64 * 0.01, 4.0, 1.0));
        }
        let state = object_state(&points, 0.9, 1.0).expect("state");
        assert!(
            (state.centroid - Point2::new(2.0, 1.0)).norm() < 0.05,
            "{state:?}"
        );
        assert!((state.yaw_rad - yaw).abs() < 2f64.to_radians(), "{state:?}");
        assert!((state.height_m - 0.5).abs() < 1e-9, "{state:?}");
        let untrimmed = object_state(&points, 1.0, 0.5).expect("state");
        assert!((untrimmed.centroid - Point2::new(2.0, 1.0)).norm() > 0.1);
    }
}
