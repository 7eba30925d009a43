//! The pen as the planner and the safety layer see it: the collision map of
//! railings, table and objects, and the search for a free pose to approach
//! something from.

use nalgebra::{Isometry2, Vector2};
use parry2d::shape::Cuboid;
use protocol::Pose2;
use taskfile::bridge::{PEN_X_M, PEN_Y_M, ROBOT_HALF_M};

use crate::config::ActorConfig;
use crate::planning::{CollisionMap, Obstacle};

/// A free pose `dist` from `centre` facing it, or farther out within the
/// arm's reach (`dist + 0.15`, `dist + 0.3`), as close to facing
/// `preferred_yaw` as the map allows ([`free_pose_facing_at`]).
pub fn free_pose_facing(
    map: &CollisionMap,
    centre: (f64, f64),
    preferred_yaw: f64,
    dist: f64,
    max_turn_deg: f64,
) -> Option<Pose2> {
    free_pose_facing_at(
        map,
        centre,
        preferred_yaw,
        &[dist, dist + 0.15, dist + 0.3],
        max_turn_deg,
    )
}

/// A free pose facing `centre` from one of `dists` (tried in order for
/// each direction), as close to facing `preferred_yaw` as the map allows:
/// the approach direction is turned in 15 degree steps up to
/// `max_turn_deg` either way.
pub fn free_pose_facing_at(
    map: &CollisionMap,
    centre: (f64, f64),
    preferred_yaw: f64,
    dists: &[f64],
    max_turn_deg: f64,
) -> Option<Pose2> {
    let steps = (max_turn_deg / 15.0).floor() as i32;
    (0..=steps)
        .flat_map(|k| if k == 0 { vec![0] } else { vec![k, -k] })
        .map(|k| preferred_yaw + f64::from(k) * 15f64.to_radians())
        .flat_map(|yaw| {
            dists
                .iter()
                .map(move |d| Pose2::new(centre.0 - d * yaw.cos(), centre.1 - d * yaw.sin(), yaw))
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

/// Where a robot waits while another fetches the object at `object`: a
/// free pose facing the object at least `clear_m` from it, and at least
/// `aside_m` from the fetching robot's straight way there (from
/// `fetcher`), the nearest such to `body`; with none that far aside, the
/// one farthest aside. Candidates lie on a 0.4 m grid over the pen.
pub fn wait_pose(
    map: &CollisionMap,
    object: (f64, f64),
    fetcher: Pose2,
    body: Pose2,
    clear_m: f64,
    aside_m: f64,
) -> Option<Pose2> {
    let (nx, ny) = ((PEN_X_M / 0.4) as i32, (PEN_Y_M / 0.4) as i32);
    let candidates: Vec<(Pose2, f64)> = (1..nx)
        .flat_map(|i| (1..ny).map(move |j| (f64::from(i) * 0.4, f64::from(j) * 0.4)))
        .filter(|&(x, y)| (x - object.0).hypot(y - object.1) >= clear_m)
        .map(|(x, y)| Pose2::new(x, y, (object.1 - y).atan2(object.0 - x)))
        .filter(|p| inside_pen(map, *p) && map.is_free(&Pose2::iso(*p)))
        .map(|p| {
            (
                p,
                segment_distance((p.x, p.y), (fetcher.x, fetcher.y), object),
            )
        })
        .collect();
    let walk = |p: &Pose2| (p.x - body.x).hypot(p.y - body.y);
    let aside = candidates
        .iter()
        .filter(|(_, d)| *d >= aside_m)
        .min_by(|a, b| walk(&a.0).total_cmp(&walk(&b.0)));
    aside
        .or_else(|| candidates.iter().max_by(|a, b| a.1.total_cmp(&b.1)))
        .map(|(p, _)| *p)
}

/// The distance from `p` to the segment from `a` to `b`.
fn segment_distance(p: (f64, f64), a: (f64, f64), b: (f64, f64)) -> f64 {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((p.0 - a.0) * dx + (p.1 - a.1) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p.0 - a.0 - t * dx).hypot(p.1 - a.1 - t * dy)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_waiting_robot_stands_clear_of_the_object_and_of_the_fetchers_way() {
        // The bag in the top-left corner, the resetting robot at its home
        // in the bottom-right one, the sweeper beside the bag.
        let bag = (0.36, 4.34);
        let fetcher = Pose2::new(4.6, 0.8, std::f64::consts::PI);
        let body = Pose2::new(1.2, 3.6, 2.5);
        let map = pen_map(0.1).with_obstacle(Obstacle {
            obstacle_in_world: Pose2::iso(fetcher),
            shape: Cuboid::new(Vector2::new(0.7, 0.4)),
        });
        let p = wait_pose(&map, bag, fetcher, body, 2.2, 1.5).expect("a pose");
        assert!((p.x - bag.0).hypot(p.y - bag.1) >= 2.2, "{p:?}");
        assert!(
            segment_distance((p.x, p.y), (fetcher.x, fetcher.y), bag) >= 1.5,
            "{p:?}"
        );
        assert!(inside_pen(&map, p) && map.is_free(&Pose2::iso(p)), "{p:?}");
        // Facing the bag.
        let local = p.inverse_apply(bag.0, bag.1);
        assert!(local[0] > 0.0 && local[1].abs() < 1e-6, "{local:?}");
    }

    #[test]
    fn the_distance_to_a_segment_is_to_its_nearest_point() {
        assert!((segment_distance((1.0, 1.0), (0.0, 0.0), (2.0, 0.0)) - 1.0).abs() < 1e-12);
        assert!((segment_distance((3.0, 0.0), (0.0, 0.0), (2.0, 0.0)) - 1.0).abs() < 1e-12);
        assert!((segment_distance((0.0, 2.0), (0.0, 0.0), (0.0, 0.0)) - 2.0).abs() < 1e-12);
    }
}
