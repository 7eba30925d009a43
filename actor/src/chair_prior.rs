//! The chair prior: follow the RRT* waypoints, each turned into the body
//! frame and then into the policy's own action space (the paper converts
//! the planner's targets so prior and policy act alike).
//!
//! Chair actions are 5-D in [-1, 1]: base (x, y, yaw) displacement in the
//! body frame, scaled by the per-step limits, and hand (x, y) relative to
//! the base (the prior holds the hand still: 0, 0).

use nalgebra::Isometry2;

use crate::planning::waypoint_in_body;

/// Per-step limits of the base, the scale of the action space.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaseLimits {
    /// Largest displacement per step along each body axis, metres.
    pub max_step_m: f32,
    /// Largest turn per step, radians.
    pub max_turn_rad: f32,
}

/// Follows a path of playpen-frame waypoints.
#[derive(Debug, Clone)]
pub struct ChairPrior {
    path: Vec<Isometry2<f32>>,
    next: usize,
    limits: BaseLimits,
    reach_m: f32,
    reach_rad: f32,
}

impl ChairPrior {
    /// A prior following `path` (from the planner), counting a waypoint
    /// reached within `reach_m` and `reach_rad`.
    pub fn new(
        path: Vec<Isometry2<f32>>,
        limits: BaseLimits,
        reach_m: f32,
        reach_rad: f32,
    ) -> Self {
        Self {
            path,
            next: 1,
            limits,
            reach_m,
            reach_rad,
        }
    }

    /// Whether the last waypoint has been reached.
    pub fn done(&self) -> bool {
        self.next >= self.path.len()
    }

    /// The prior's 5-D action for a robot at `body_in_world`.
    pub fn action(&mut self, body_in_world: &Isometry2<f32>) -> [f32; 5] {
        while let Some(target) = self.path.get(self.next) {
            let rel = waypoint_in_body(body_in_world, target);
            let reached = rel.translation.vector.norm() <= self.reach_m
                && rel.rotation.angle().abs() <= self.reach_rad;
            if !reached {
                let scale = |v: f32, limit: f32| (v / limit).clamp(-1.0, 1.0);
                return [
                    scale(rel.translation.x, self.limits.max_step_m),
                    scale(rel.translation.y, self.limits.max_step_m),
                    scale(rel.rotation.angle(), self.limits.max_turn_rad),
                    0.0,
                    0.0,
                ];
            }
            self.next += 1;
        }
        [0.0; 5]
    }
}

/// The body-frame displacement an action asks for (the inverse scaling).
pub fn base_displacement(action: &[f32; 5], limits: &BaseLimits) -> Isometry2<f32> {
    Isometry2::new(
        nalgebra::Vector2::new(action[0], action[1]) * limits.max_step_m,
        action[2] * limits.max_turn_rad,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planning::{CollisionMap, Obstacle, RrtSettings, rrt_star};
    use nalgebra::Vector2;
    use parry2d::shape::Cuboid;
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    #[test]
    fn following_the_planned_path_reaches_the_goal() {
        let map = CollisionMap::pen(Vector2::new(6.0, 5.0), Vector2::new(0.55, 0.25), 0.1)
            .with_obstacle(Obstacle {
                obstacle_in_world: Isometry2::translation(3.0, 2.5),
                shape: Cuboid::new(Vector2::new(0.6, 1.0)),
            });
        let start = Isometry2::new(Vector2::new(1.0, 2.5), 0.0);
        let goal = Isometry2::new(Vector2::new(5.0, 2.5), std::f32::consts::FRAC_PI_2);
        let mut rng = StdRng::seed_from_u64(3);
        let path = rrt_star(&map, start, goal, &RrtSettings::default(), &mut rng).expect("path");
        let limits = BaseLimits {
            max_step_m: 0.3,
            max_turn_rad: 0.3,
        };
        let mut prior = ChairPrior::new(path, limits, 0.05, 0.05);
        let mut body = start;
        for _ in 0..200 {
            if prior.done() {
                break;
            }
            let action = prior.action(&body);
            assert!(action.iter().all(|a| (-1.0..=1.0).contains(a)));
            assert_eq!(&action[3..], &[0.0, 0.0], "the prior holds the hand");
            // Ideal base: the commanded body-frame displacement happens.
            body *= base_displacement(&action, &limits);
        }
        assert!(prior.done(), "did not reach the goal in 200 steps");
        let error = waypoint_in_body(&body, &goal);
        assert!(error.translation.vector.norm() < 0.06, "{error}");
        assert!(error.rotation.angle().abs() < 0.06);
    }
}
