//! The chair prior's planner: RRT* in SE(2) over a collision map that holds
//! only the railings and the table TOP (the paper's simplified model: it
//! knows nothing of the chair or of chair-table contact), and the
//! conversion of its waypoints into the body frame the policy acts in.

use nalgebra::{Isometry2, Point2, Vector2};
use parry2d::query;
use parry2d::shape::Cuboid;
use rand::Rng;

/// A rectangle of the map (a railing or an obstacle) placed in the playpen.
#[derive(Debug, Clone)]
pub struct Obstacle {
    /// Pose of the rectangle's centre in the playpen frame.
    pub obstacle_in_world: Isometry2<f32>,
    /// The rectangle.
    pub shape: Cuboid,
}

/// What the planner may not run the robot into.
#[derive(Debug, Clone)]
pub struct CollisionMap {
    obstacles: Vec<Obstacle>,
    /// The pen's extent (x, y from 0).
    pub size_m: Vector2<f32>,
    /// The robot's footprint (Spot: about 1.1 x 0.5 m).
    pub footprint: Cuboid,
    /// Clearance kept from every obstacle.
    pub margin_m: f32,
}

impl CollisionMap {
    /// A pen of `size_m` with 10 cm railings just outside its edges.
    pub fn pen(size_m: Vector2<f32>, footprint_half_m: Vector2<f32>, margin_m: f32) -> Self {
        let t = 0.05;
        let (w, h) = (size_m.x, size_m.y);
        let railing = |x: f32, y: f32, hx: f32, hy: f32| Obstacle {
            obstacle_in_world: Isometry2::translation(x, y),
            shape: Cuboid::new(Vector2::new(hx, hy)),
        };
        Self {
            obstacles: vec![
                railing(w / 2.0, -t, w / 2.0 + t, t),
                railing(w / 2.0, h + t, w / 2.0 + t, t),
                railing(-t, h / 2.0, t, h / 2.0 + t),
                railing(w + t, h / 2.0, t, h / 2.0 + t),
            ],
            size_m,
            footprint: Cuboid::new(footprint_half_m),
            margin_m,
        }
    }

    /// The free pose nearest `body` with its heading, stepping out 0.1 m
    /// at a time in 16 directions up to `max_m`: where a robot standing
    /// inside the margin (pushed against a railing, say) steps to before
    /// the planner, which starts only from free poses, takes over.
    pub fn nearest_free(&self, body: Isometry2<f32>, max_m: f32) -> Option<Isometry2<f32>> {
        if self.is_free(&body) {
            return Some(body);
        }
        self.step_outs(body, max_m).into_iter().next()
    }

    /// In each of 16 directions, the nearest free pose along it with
    /// `body`'s heading (0.1 m at a time up to `max_m`); the nearest
    /// first, and among those as far, anticlockwise from the world's +x.
    pub fn step_outs(&self, body: Isometry2<f32>, max_m: f32) -> Vec<Isometry2<f32>> {
        let rings = (max_m / 0.1).floor() as usize;
        let mut out: Vec<(usize, Isometry2<f32>)> = (0..16)
            .filter_map(|k| {
                let a = k as f32 * std::f32::consts::TAU / 16.0;
                (1..=rings).find_map(|ring| {
                    let r = ring as f32 * 0.1;
                    let mut p = body;
                    p.translation.vector += Vector2::new(r * a.cos(), r * a.sin());
                    self.is_free(&p).then_some((ring, p))
                })
            })
            .collect();
        // Stable: among those as far, the directions stay in their order.
        out.sort_by_key(|&(ring, _)| ring);
        out.into_iter().map(|(_, p)| p).collect()
    }

    /// Its obstacles: the railings, then those added.
    pub fn obstacles(&self) -> &[Obstacle] {
        &self.obstacles
    }

    /// Adds an obstacle (for the chair prior: the table top only).
    pub fn with_obstacle(mut self, obstacle: Obstacle) -> Self {
        self.obstacles.push(obstacle);
        self
    }

    /// The smallest distance from the footprint at `body_in_world` to any
    /// obstacle (0 when touching or overlapping).
    pub fn clearance(&self, body_in_world: &Isometry2<f32>) -> f32 {
        self.obstacles
            .iter()
            .map(|o| {
                query::distance(
                    body_in_world,
                    &self.footprint,
                    &o.obstacle_in_world,
                    &o.shape,
                )
                .unwrap_or(0.0)
            })
            .fold(f32::INFINITY, f32::min)
    }

    /// Whether the footprint at `body_in_world` keeps the margin: the
    /// same answer as `clearance(..) >= margin_m`, with the exact distance
    /// computed only for the obstacles whose bounding box comes within the
    /// margin of the footprint's (the gap between two bounding boxes never
    /// exceeds the gap between the shapes).
    pub fn is_free(&self, body_in_world: &Isometry2<f32>) -> bool {
        let body = self.footprint.aabb(body_in_world);
        // Float slack: a box gap this close to the margin is decided exactly.
        let sure = self.margin_m + 1e-3;
        self.obstacles.iter().all(|o| {
            let other = o.shape.aabb(&o.obstacle_in_world);
            let gap = Vector2::new(
                (other.mins.x - body.maxs.x)
                    .max(body.mins.x - other.maxs.x)
                    .max(0.0),
                (other.mins.y - body.maxs.y)
                    .max(body.mins.y - other.maxs.y)
                    .max(0.0),
            )
            .norm();
            gap >= sure
                || query::distance(
                    body_in_world,
                    &self.footprint,
                    &o.obstacle_in_world,
                    &o.shape,
                )
                .unwrap_or(0.0)
                    >= self.margin_m
        })
    }

    /// Whether the straight SE(2) motion between two poses keeps the margin,
    /// checked every 5 cm and 5 degrees.
    pub fn edge_is_free(&self, from: &Isometry2<f32>, to: &Isometry2<f32>) -> bool {
        let d = (to.translation.vector - from.translation.vector).norm();
        let turn = (to.rotation.angle() - from.rotation.angle()).abs();
        let steps = ((d / 0.05).max(turn / 5f32.to_radians()).ceil() as usize).max(1);
        (0..=steps).all(|i| self.is_free(&interpolate(from, to, i as f32 / steps as f32)))
    }
}

/// The pose a fraction `s` of the way from `a` to `b` (shortest turn).
pub fn interpolate(a: &Isometry2<f32>, b: &Isometry2<f32>, s: f32) -> Isometry2<f32> {
    let t = a.translation.vector.lerp(&b.translation.vector, s);
    let da = wrap(b.rotation.angle() - a.rotation.angle());
    Isometry2::new(t, a.rotation.angle() + s * da)
}

fn wrap(angle: f32) -> f32 {
    let tau = std::f32::consts::TAU;
    (angle + std::f32::consts::PI).rem_euclid(tau) - std::f32::consts::PI
}

/// A pose with its heading computed once (the search compares each node
/// with every sample).
#[derive(Debug, Clone, Copy)]
struct Se2 {
    t: Vector2<f32>,
    heading: f32,
}

impl Se2 {
    fn of(p: &Isometry2<f32>) -> Self {
        Self {
            t: p.translation.vector,
            heading: p.rotation.angle(),
        }
    }
}

fn se2_between(a: &Se2, b: &Se2) -> f32 {
    const TURN_WEIGHT: f32 = 0.5;
    (a.t - b.t).norm() + TURN_WEIGHT * wrap(b.heading - a.heading).abs()
}

/// Settings of one RRT* search.
#[derive(Debug, Clone, Copy)]
pub struct RrtSettings {
    /// Samples drawn at most.
    pub iterations: usize,
    /// Longest edge, in SE(2) distance.
    pub step: f32,
    /// Rewiring radius.
    pub radius: f32,
    /// Fraction of samples drawn at the goal.
    pub goal_bias: f64,
    /// How close (SE(2) distance) counts as reaching the goal.
    pub tolerance: f32,
}

impl Default for RrtSettings {
    fn default() -> Self {
        Self {
            iterations: 3000,
            step: 0.4,
            radius: 0.8,
            goal_bias: 0.1,
            tolerance: 0.15,
        }
    }
}

/// How a robot standing inside the margin gets out before it plans.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOut {
    /// How far it looks for the nearest free pose, metres.
    pub nearest_m: f32,
    /// Where the planner finds no way on from that pose (a corner between
    /// a railing and the object, say): how far it looks along each other
    /// direction, metres.
    pub other_m: f32,
    /// How many of those other poses it plans from at most.
    pub others: usize,
}

impl StepOut {
    /// The actor's walks: the nearest free pose within 0.5 m, or where
    /// that leads nowhere, the nearest free pose of one of 4 other
    /// directions within 1 m.
    pub const WALK: Self = Self {
        nearest_m: 0.5,
        other_m: 1.0,
        others: 4,
    };
}

/// Where a robot at `body` starts its path to `goal`, and the path
/// ([`rrt_star`]). A free `body` is its own start. Inside the margin the
/// start is the nearest free pose ([`CollisionMap::nearest_free`] within
/// `step.nearest_m`); where the planner finds no way from there, the
/// nearest free pose of each other direction ([`CollisionMap::step_outs`]
/// within `step.other_m`, nearest first, `step.others` at most), the
/// first from which it does. With no way from any, the start is the
/// nearest free pose (or `body`, with none) and the path `None`.
pub fn plan_stepping_out<R: Rng>(
    map: &CollisionMap,
    body: Isometry2<f32>,
    goal: Isometry2<f32>,
    settings: &RrtSettings,
    step: StepOut,
    rng: &mut R,
) -> (Isometry2<f32>, Option<Vec<Isometry2<f32>>>) {
    let start = map.nearest_free(body, step.nearest_m).unwrap_or(body);
    let path = rrt_star(map, start, goal, settings, rng);
    if path.is_some() || start == body {
        return (start, path);
    }
    for other in map
        .step_outs(body, step.other_m)
        .into_iter()
        .filter(|p| *p != start)
        .take(step.others)
    {
        if let Some(path) = rrt_star(map, other, goal, settings, rng) {
            return (other, Some(path));
        }
    }
    (start, None)
}

/// A collision-free path from `start` to `goal` as body waypoints in the
/// playpen frame, or `None` when no path was found within the budget.
pub fn rrt_star<R: Rng>(
    map: &CollisionMap,
    start: Isometry2<f32>,
    goal: Isometry2<f32>,
    settings: &RrtSettings,
    rng: &mut R,
) -> Option<Vec<Isometry2<f32>>> {
    if !map.is_free(&start) || !map.is_free(&goal) {
        return None;
    }
    let mut nodes = vec![start];
    let mut keys = vec![Se2::of(&start)];
    let mut parent: Vec<usize> = vec![0];
    let mut cost: Vec<f32> = vec![0.0];
    let mut best_goal: Option<usize> = None;
    for _ in 0..settings.iterations {
        let sample = if rng.random_bool(settings.goal_bias) {
            goal
        } else {
            Isometry2::new(
                Vector2::new(
                    rng.random_range(0.0..map.size_m.x),
                    rng.random_range(0.0..map.size_m.y),
                ),
                rng.random_range(-std::f32::consts::PI..std::f32::consts::PI),
            )
        };
        // The first of the nearest nodes, each distance computed once.
        let key = Se2::of(&sample);
        let (mut nearest, mut d) = (0, se2_between(&keys[0], &key));
        for (i, k) in keys.iter().enumerate().skip(1) {
            let di = se2_between(k, &key);
            if di.total_cmp(&d) == std::cmp::Ordering::Less {
                (nearest, d) = (i, di);
            }
        }
        let new = if d > settings.step {
            interpolate(&nodes[nearest], &sample, settings.step / d)
        } else {
            sample
        };
        if !map.edge_is_free(&nodes[nearest], &new) {
            continue;
        }
        // Choose the cheapest parent among the neighbours, then rewire them.
        let new_key = Se2::of(&new);
        let neighbours: Vec<(usize, f32)> = keys
            .iter()
            .enumerate()
            .map(|(i, k)| (i, se2_between(k, &new_key)))
            .filter(|&(_, d)| d <= settings.radius)
            .collect();
        let mut best_parent = nearest;
        let mut best_cost = cost[nearest] + se2_between(&keys[nearest], &new_key);
        for &(i, d) in &neighbours {
            let c = cost[i] + d;
            if c < best_cost && map.edge_is_free(&nodes[i], &new) {
                best_parent = i;
                best_cost = c;
            }
        }
        let id = nodes.len();
        nodes.push(new);
        keys.push(new_key);
        parent.push(best_parent);
        cost.push(best_cost);
        for &(i, _) in &neighbours {
            let c = best_cost + se2_between(&new_key, &keys[i]);
            if c < cost[i] && map.edge_is_free(&new, &nodes[i]) {
                parent[i] = id;
                cost[i] = c;
            }
        }
        if se2_between(&new_key, &Se2::of(&goal)) <= settings.tolerance
            && best_goal.is_none_or(|g| cost[id] < cost[g])
        {
            best_goal = Some(id);
        }
    }
    let mut path = vec![goal];
    let mut at = best_goal?;
    loop {
        path.push(nodes[at]);
        if at == 0 {
            break;
        }
        at = parent[at];
    }
    path.reverse();
    Some(path)
}

/// A playpen-frame waypoint in the body frame of a robot at `body_in_world`
/// (the paper's `W_body = W_global T^-1`).
pub fn waypoint_in_body(
    body_in_world: &Isometry2<f32>,
    waypoint_in_world: &Isometry2<f32>,
) -> Isometry2<f32> {
    body_in_world.inverse() * waypoint_in_world
}

/// A floor point in the body frame of a robot at `body_in_world`.
pub fn point_in_body(body_in_world: &Isometry2<f32>, point_in_world: &Point2<f32>) -> Point2<f32> {
    body_in_world.inverse_transform_point(point_in_world)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    #[test]
    fn a_robot_inside_the_margin_steps_out_to_the_nearest_free_pose() {
        let map = pen_with_table();
        // 0.2 m from the railing at y = 0: its side is inside the margin.
        let body = Isometry2::new(Vector2::new(1.5, 0.2), 0.0);
        assert!(!map.is_free(&body));
        let out = map.nearest_free(body, 0.5).expect("a free pose");
        assert!(map.is_free(&out));
        let moved = (out.translation.vector - body.translation.vector).norm();
        assert!((0.15..=0.2 + 1e-5).contains(&moved), "{moved}");
        assert!(out.translation.y > body.translation.y, "{out:?}");
        assert!((out.rotation.angle() - body.rotation.angle()).abs() < 1e-6);
        // A free pose is its own nearest; none within reach gives none.
        assert_eq!(map.nearest_free(out, 0.5), Some(out));
        let deep = Isometry2::new(Vector2::new(3.0, 2.5), 0.0);
        assert_eq!(map.nearest_free(deep, 0.3), None);
    }

    #[test]
    fn where_the_nearest_free_pose_leads_nowhere_the_robot_steps_out_another_way() {
        // Sweeping: the robot stands at its home by the railing at x = 0
        // with the bag (0.3 m around it in the map) against its front; it
        // is inside the margin. The pre-grasp pose is up the railing.
        let map = pen_with_box((1.24, 0.72), (0.3, 0.3));
        let body = Isometry2::new(Vector2::new(0.786, 1.0), 0.0);
        let goal = Isometry2::new(Vector2::new(0.70, 1.87), -0.834);
        assert!(!map.is_free(&body) && map.is_free(&goal));
        let settings = RrtSettings {
            iterations: 2500,
            ..RrtSettings::default()
        };
        let step = StepOut::WALK;
        let nearest = map.nearest_free(body, step.nearest_m).expect("a free pose");
        assert_eq!(map.step_outs(body, step.nearest_m).first(), Some(&nearest));
        for seed in 0..6 {
            // From the nearest free pose the planner finds no way ...
            let mut rng = StdRng::seed_from_u64(seed);
            assert!(
                rrt_star(&map, nearest, goal, &settings, &mut rng).is_none(),
                "{seed}"
            );
            // ... from another direction's it does.
            let mut rng = StdRng::seed_from_u64(seed);
            let (start, path) = plan_stepping_out(&map, body, goal, &settings, step, &mut rng);
            let path = path.unwrap_or_else(|| panic!("seed {seed}: no path"));
            assert_ne!(start, nearest);
            assert!(map.is_free(&start), "{start:?}");
            let moved = (start.translation.vector - body.translation.vector).norm();
            assert!(moved <= step.other_m + 1e-5, "{moved}");
            assert_eq!(path.first(), Some(&start));
            assert!(path.iter().all(|p| map.is_free(p)), "{path:?}");
            let end = path.last().expect("a goal");
            assert!(se2_between(&Se2::of(end), &Se2::of(&goal)) <= settings.tolerance);
        }
        // Without the other directions it stays where it was.
        let (start, path) = plan_stepping_out(
            &map,
            body,
            goal,
            &settings,
            StepOut { others: 0, ..step },
            &mut StdRng::seed_from_u64(0),
        );
        assert_eq!((start, path), (nearest, None));
    }

    #[test]
    fn stepping_out_plans_as_before_wherever_the_nearest_free_pose_has_a_way() {
        let map = pen_with_table();
        let settings = RrtSettings::default();
        let step = StepOut::WALK;
        let goal = Isometry2::new(Vector2::new(4.5, 4.0), 1.0);
        // Free, and inside the margin by a railing.
        for body in [
            Isometry2::new(Vector2::new(1.0, 1.0), 0.0),
            Isometry2::new(Vector2::new(1.5, 0.2), 0.0),
        ] {
            let start = map.nearest_free(body, step.nearest_m).expect("free");
            let direct = rrt_star(&map, start, goal, &settings, &mut StdRng::seed_from_u64(3));
            assert!(direct.is_some());
            let stepped = plan_stepping_out(
                &map,
                body,
                goal,
                &settings,
                step,
                &mut StdRng::seed_from_u64(3),
            );
            assert_eq!(stepped, (start, direct));
        }
    }

    /// The 6 x 5 m pen with a table top of 1.2 x 2.0 m in the middle.
    fn pen_with_table() -> CollisionMap {
        pen_with_box((3.0, 2.5), (0.6, 1.0))
    }

    /// The 6 x 5 m pen (the robot's footprint, a 0.1 m margin) with one
    /// box centred at `at` of half-extents `half`, metres.
    fn pen_with_box(at: (f32, f32), half: (f32, f32)) -> CollisionMap {
        CollisionMap::pen(Vector2::new(6.0, 5.0), Vector2::new(0.55, 0.25), 0.1).with_obstacle(
            Obstacle {
                obstacle_in_world: Isometry2::translation(at.0, at.1),
                shape: Cuboid::new(Vector2::new(half.0, half.1)),
            },
        )
    }

    #[test]
    fn the_quick_free_test_agrees_with_the_clearance() {
        let map = pen_with_table();
        let mut rng = StdRng::seed_from_u64(4);
        let mut free = 0;
        for _ in 0..20_000 {
            let pose = Isometry2::new(
                Vector2::new(rng.random_range(-0.5..6.5), rng.random_range(-0.5..5.5)),
                rng.random_range(-3.2..3.2),
            );
            let exact = map.clearance(&pose) >= map.margin_m;
            assert_eq!(map.is_free(&pose), exact, "{pose:?}");
            free += usize::from(exact);
        }
        assert!(
            free > 2_000 && free < 18_000,
            "both answers are exercised: {free}"
        );
    }

    #[test]
    fn a_path_around_the_table_is_found_and_is_collision_free() {
        let map = pen_with_table();
        let start = Isometry2::new(Vector2::new(1.0, 2.5), 0.0);
        let goal = Isometry2::new(Vector2::new(5.0, 2.5), std::f32::consts::FRAC_PI_2);
        assert!(
            !map.edge_is_free(&start, &goal),
            "the straight line crosses the table"
        );
        let mut rng = StdRng::seed_from_u64(3);
        let path = rrt_star(&map, start, goal, &RrtSettings::default(), &mut rng).expect("path");
        assert_eq!(path.first(), Some(&start));
        assert_eq!(path.last(), Some(&goal));
        for pair in path.windows(2) {
            assert!(map.edge_is_free(&pair[0], &pair[1]), "{pair:?}");
        }
        // It went around: some waypoint is clear of the table's rows.
        assert!(path.iter().any(|p| (p.translation.y - 2.5).abs() > 1.0));
    }

    #[test]
    fn no_path_is_reported_when_the_goal_is_walled_off() {
        // A wall across the whole pen at x = 3.
        let map = pen_with_box((3.0, 2.5), (0.1, 2.6));
        let start = Isometry2::new(Vector2::new(1.0, 2.5), 0.0);
        let goal = Isometry2::new(Vector2::new(5.0, 2.5), 0.0);
        let settings = RrtSettings {
            iterations: 1500,
            ..RrtSettings::default()
        };
        let mut rng = StdRng::seed_from_u64(3);
        assert_eq!(rrt_star(&map, start, goal, &settings, &mut rng), None);
        // A goal inside an obstacle is refused outright.
        let inside = Isometry2::new(Vector2::new(3.0, 2.5), 0.0);
        assert_eq!(rrt_star(&map, start, inside, &settings, &mut rng), None);
    }

    #[test]
    fn world_to_body_on_known_poses() {
        // Robot at (2, 1) facing +y; a waypoint 1 m further along +y, facing -x.
        let body = Isometry2::new(Vector2::new(2.0, 1.0), std::f32::consts::FRAC_PI_2);
        let waypoint = Isometry2::new(Vector2::new(2.0, 2.0), std::f32::consts::PI);
        let w = waypoint_in_body(&body, &waypoint);
        assert!(
            (w.translation.vector - Vector2::new(1.0, 0.0)).norm() < 1e-6,
            "{w}"
        );
        assert!((w.rotation.angle() - std::f32::consts::FRAC_PI_2).abs() < 1e-6);
        // A point to the robot's left (world -x) is at body +y.
        let p = point_in_body(&body, &Point2::new(1.0, 1.0));
        assert!((p - Point2::new(0.0, 1.0)).norm() < 1e-6, "{p}");
        // Back to the world again.
        assert!(((body * w).translation.vector - waypoint.translation.vector).norm() < 1e-6);
    }
}
