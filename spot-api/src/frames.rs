//! Frames: a Spot's poses (`SE3Pose`, `SE2Pose`) as isometries and back,
//! and a transform between two frames of a frame tree snapshot (each
//! frame names its parent; the tree's root has none).

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

use crate::bosdyn::api;

/// Frames a snapshot may nest before it is taken for a cycle.
const MAX_DEPTH: usize = 64;

/// `pose` as an isometry (a missing rotation is the identity).
pub fn iso(pose: &api::Se3Pose) -> Isometry3<f64> {
    let p = pose.position.unwrap_or_default();
    let q = pose.rotation.map_or(UnitQuaternion::identity(), |q| {
        if q.w == 0.0 && q.x == 0.0 && q.y == 0.0 && q.z == 0.0 {
            UnitQuaternion::identity()
        } else {
            UnitQuaternion::from_quaternion(Quaternion::new(q.w, q.x, q.y, q.z))
        }
    });
    Isometry3::from_parts(Translation3::new(p.x, p.y, p.z), q)
}

/// An isometry as a Spot's pose.
pub fn se3(pose: &Isometry3<f64>) -> api::Se3Pose {
    let t = pose.translation.vector;
    let q = pose.rotation;
    api::Se3Pose {
        position: Some(api::Vec3 {
            x: t.x,
            y: t.y,
            z: t.z,
        }),
        rotation: Some(api::Quaternion {
            x: q.i,
            y: q.j,
            z: q.k,
            w: q.w,
        }),
    }
}

/// A planar pose `[x, y, yaw]` at height `z` as an isometry.
pub fn from_planar(p: [f64; 3], z: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(p[0], p[1], z),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), p[2]),
    )
}

/// An isometry's planar part `[x, y, yaw]` (the yaw of its heading).
pub fn planar(pose: &Isometry3<f64>) -> [f64; 3] {
    let t = pose.translation.vector;
    let heading = pose.rotation * Vector3::x();
    [t.x, t.y, heading.y.atan2(heading.x)]
}

/// A planar pose as a Spot's `SE2Pose`.
pub fn se2(p: [f64; 3]) -> api::Se2Pose {
    api::Se2Pose {
        position: Some(api::Vec2 { x: p[0], y: p[1] }),
        angle: p[2],
    }
}

/// `root_tform_frame`, the root being the first frame with no parent
/// above `frame`; `None` when `frame` is not in the snapshot.
fn from_root(snapshot: &api::FrameTreeSnapshot, frame: &str) -> Option<(String, Isometry3<f64>)> {
    let mut pose = Isometry3::identity();
    let mut at = frame.to_owned();
    for _ in 0..MAX_DEPTH {
        let Some(edge) = snapshot.child_to_parent_edge_map.get(&at) else {
            // A frame without an entry is a root only if something
            // names it as a parent (or it is where we started from).
            return (at == frame
                || snapshot
                    .child_to_parent_edge_map
                    .values()
                    .any(|e| e.parent_frame_name == at))
            .then_some((at, pose));
        };
        if edge.parent_frame_name.is_empty() {
            return Some((at, pose));
        }
        let step = edge
            .parent_tform_child
            .as_ref()
            .map_or(Isometry3::identity(), iso);
        pose = step * pose;
        at = edge.parent_frame_name.clone();
    }
    None
}

/// `parent_tform_child` from `snapshot`; `None` when either frame is
/// missing or they hang from different roots.
pub fn tform(
    snapshot: &api::FrameTreeSnapshot,
    parent: &str,
    child: &str,
) -> Option<Isometry3<f64>> {
    let (root_p, root_tform_parent) = from_root(snapshot, parent)?;
    let (root_c, root_tform_child) = from_root(snapshot, child)?;
    (root_p == root_c).then(|| root_tform_parent.inverse() * root_tform_child)
}

/// The floor's height in the `vision` frame: the ground plane estimate's
/// frame (`gpe`) where the state has it, else 0.
pub fn floor_in_vision(state: &api::RobotState) -> f64 {
    state
        .kinematic_state
        .as_ref()
        .and_then(|k| k.transforms_snapshot.as_ref())
        .and_then(|s| tform(s, "vision", "gpe"))
        .map_or(0.0, |t| t.translation.vector.z)
}

/// The vision frame of a robot state: `vision_tform_body`, and the hand
/// in the body frame when the state has one.
pub fn body_and_hand(state: &api::RobotState) -> Option<(Isometry3<f64>, Option<Isometry3<f64>>)> {
    let snapshot = state
        .kinematic_state
        .as_ref()?
        .transforms_snapshot
        .as_ref()?;
    let body = tform(snapshot, "vision", "body")?;
    Some((body, tform(snapshot, "body", "hand")))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn edge(parent: &str, p: [f64; 3], z: f64) -> api::frame_tree_snapshot::ParentEdge {
        api::frame_tree_snapshot::ParentEdge {
            parent_frame_name: parent.to_owned(),
            parent_tform_child: Some(se3(&from_planar(p, z))),
        }
    }

    #[test]
    fn a_transform_between_two_branches_goes_through_their_root() {
        let snapshot = api::FrameTreeSnapshot {
            child_to_parent_edge_map: [
                ("vision".to_owned(), edge("", [0.0; 3], 0.0)),
                ("body".to_owned(), edge("vision", [1.0, 2.0, 0.5], 0.4)),
                ("hand".to_owned(), edge("body", [0.8, 0.0, 0.0], 0.3)),
                ("odom".to_owned(), edge("vision", [-1.0, 0.0, 0.0], 0.0)),
            ]
            .into_iter()
            .collect(),
        };
        let vision_hand = tform(&snapshot, "vision", "hand").expect("both in the tree");
        let expected = from_planar([1.0, 2.0, 0.5], 0.4) * from_planar([0.8, 0.0, 0.0], 0.3);
        assert!((vision_hand.translation.vector - expected.translation.vector).norm() < 1e-12);
        let odom_body = tform(&snapshot, "odom", "body").expect("both in the tree");
        let [x, y, yaw] = planar(&odom_body);
        assert!((x - 2.0).abs() < 1e-12 && (y - 2.0).abs() < 1e-12 && (yaw - 0.5).abs() < 1e-12);
        assert!(
            tform(&snapshot, "vision", "gripper").is_none(),
            "an unknown frame"
        );
    }
}
