//! The pen as the planner and the safety layer see it: the collision map of
//! railings, table and objects, and the search for a free pose to approach
//! something from.

use nalgebra::{Isometry2, Vector2};
use parry2d::shape::Cuboid;
use protocol::Pose2;
use taskfile::bridge::{PEN_X_M, PEN_Y_M, ROBOT_HALF_M};

use crate::config::ActorConfig;
use crate::planning::{CollisionMap, Obstacle};

/// A free pose `dist` from `centre` facing it, as close to facing
/// `preferred_yaw` as the map allows: the approach direction is turned in
/// 15 degree steps up to `max_turn_deg` either way.
pub fn free_pose_facing(
    map: &CollisionMap,
    centre: (f64, f64),
    preferred_yaw: f64,
    dist: f64,
    max_turn_deg: f64,
) -> Option<Pose2> {
    let steps = (max_turn_deg / 15.0).floor() as i32;
    (0..=steps)
        .flat_map(|k| if k == 0 { vec![0] } else { vec![k, -k] })
        .map(|k| preferred_yaw + f64::from(k) * 15f64.to_radians())
        .flat_map(|yaw| {
            // Farther out too, within the arm's reach.
            [dist, dist + 0.15, dist + 0.3]
                .map(|d| Pose2::new(centre.0 - d * yaw.cos(), centre.1 - d * yaw.sin(), yaw))
        })
        .find(|p| inside_pen(map, *p) && map.is_free(&Pose2::iso(*p)))
}

/// The pen's railings and the table top (`[actor] table`) with the robot's
/// footprint and the safety margin: the map the chair prior, navigation
/// and the safety layer share.
pub fn collision_map(cfg: &ActorConfig) -> CollisionMap {
    let map = pen_map(cfg.safety_margin_m);
    match cfg.table {
        Some([x, y, hx, hy]) => map.with_obstacle(Obstacle {
            obstacle_in_world: Isometry2::translation(x as f32, y as f32),
            shape: Cuboid::new(Vector2::new(hx as f32, hy as f32)),
        }),
        None => map,
    }
}

/// The pen's railings alone, for the robot's footprint with `margin_m`.
pub fn pen_map(margin_m: f64) -> CollisionMap {
    CollisionMap::pen(
        Vector2::new(PEN_X_M as f32, PEN_Y_M as f32),
        Vector2::new(ROBOT_HALF_M[0] as f32, ROBOT_HALF_M[1] as f32),
        margin_m as f32,
    )
}

/// Whether the footprint at `pose` lies inside the pen with the map's
/// margin (the map's railings only bound it from outside).
pub fn inside_pen(map: &CollisionMap, pose: Pose2) -> bool {
    let m = f64::from(map.margin_m);
    let (w, h) = (f64::from(map.size_m.x), f64::from(map.size_m.y));
    let [hx, hy] = ROBOT_HALF_M;
    [(hx, hy), (hx, -hy), (-hx, hy), (-hx, -hy)]
        .iter()
        .map(|(bx, by)| pose.apply(*bx, *by))
        .all(|[x, y]| (m..=w - m).contains(&x) && (m..=h - m).contains(&y))
}

/// `map` with a square object of half size `half` at `at`.
pub(crate) fn with_object(map: CollisionMap, at: (f64, f64), half: f32) -> CollisionMap {
    map.with_obstacle(Obstacle {
        obstacle_in_world: Isometry2::translation(at.0 as f32, at.1 as f32),
        shape: Cuboid::new(Vector2::new(half, half)),
    })
}
