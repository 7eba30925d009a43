//! The safety layer: every base command is checked against the collision
//! map with the robot's footprint before it leaves the actor, and the
//! unsafe part is clipped so the footprint keeps the margin from railings
//! and obstacles along the whole motion. What is clipped is only what
//! would break the margin: a robot at an obstacle still moves along it
//! and turns.

use nalgebra::{Isometry2, Vector2};

use crate::planning::{CollisionMap, interpolate};

/// One control step of the base, in the body frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaseCommand {
    /// Forward / lateral displacement, metres.
    pub delta_m: Vector2<f32>,
    /// Turn, radians.
    pub delta_yaw_rad: f32,
}

impl BaseCommand {
    fn scaled(&self, s: f32) -> Self {
        self.scaled_parts([s; 3])
    }

    /// Forward, sideways and turn each scaled by its own factor.
    fn scaled_parts(&self, s: [f32; 3]) -> Self {
        Self {
            delta_m: Vector2::new(self.delta_m.x * s[0], self.delta_m.y * s[1]),
            delta_yaw_rad: self.delta_yaw_rad * s[2],
        }
    }

    fn parts(&self) -> [f32; 3] {
        [self.delta_m.x, self.delta_m.y, self.delta_yaw_rad]
    }

    /// Where the body ends up after this command from `body_in_world`.
    pub fn target(&self, body_in_world: &Isometry2<f32>) -> Isometry2<f32> {
        body_in_world * Isometry2::new(self.delta_m, self.delta_yaw_rad)
    }
}

/// What the safety layer did to a command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Checked {
    /// The command to send.
    pub command: BaseCommand,
    /// Fraction of the requested command kept (1: untouched); of a
    /// command clipped part by part, the smallest part's.
    pub kept: f32,
}

impl Checked {
    /// Whether the command was clipped.
    pub fn clipped(&self) -> bool {
        self.kept < 1.0
    }
}

/// The safety layer over one collision map.
#[derive(Debug, Clone)]
pub struct SafetyLayer {
    map: CollisionMap,
    clips: u64,
}

impl SafetyLayer {
    /// A layer enforcing `map`'s margin.
    pub fn new(map: CollisionMap) -> Self {
        Self { map, clips: 0 }
    }

    /// Commands clipped so far (a metric).
    pub fn clips(&self) -> u64 {
        self.clips
    }

    /// The map checked against.
    pub fn map(&self) -> &CollisionMap {
        &self.map
    }

    /// Whether moving from `body_in_world` by `command` is acceptable: the
    /// whole motion keeps the margin, or (when the robot already stands
    /// inside the margin) the motion never reduces its clearance.
    pub fn allows(&self, body_in_world: &Isometry2<f32>, command: &BaseCommand) -> bool {
        let target = command.target(body_in_world);
        if self.map.is_free(body_in_world) {
            return self.map.edge_is_free(body_in_world, &target);
        }
        let start = self.map.clearance(body_in_world);
        // The end itself, not its interpolation, which may round apart.
        self.map.clearance(&target) >= start
            && (0..8).all(|i| {
                let pose = interpolate(body_in_world, &target, i as f32 / 8.0);
                self.map.clearance(&pose) >= start
            })
    }

    /// The largest safe part of `command`, so the robot goes as far as it
    /// safely can: the largest safe scaling of the whole command (found
    /// by bisection), and then each of its parts (forward, sideways,
    /// turn, in that order) let go further on its own while the whole
    /// motion stays safe. A robot at the table that asks to go forward
    /// and sideways still goes sideways along it.
    pub fn check(&mut self, body_in_world: &Isometry2<f32>, command: BaseCommand) -> Checked {
        if self.allows(body_in_world, &command) {
            return Checked { command, kept: 1.0 };
        }
        let lo = largest_allowed(0.0, |s| self.allows(body_in_world, &command.scaled(s)));
        self.clips += 1;
        let kept = if lo > 0.0 && self.allows(body_in_world, &command.scaled(lo)) {
            lo
        } else {
            0.0
        };
        let mut scales = [kept; 3];
        let parts = command.parts();
        for part in 0..3 {
            if parts[part] == 0.0 {
                scales[part] = 1.0;
                continue;
            }
            let with = |s: f32| {
                let mut scales = scales;
                scales[part] = s;
                command.scaled_parts(scales)
            };
            scales[part] = if self.allows(body_in_world, &with(1.0)) {
                1.0
            } else {
                largest_allowed(scales[part], |s| self.allows(body_in_world, &with(s)))
            };
        }
        let kept = scales.iter().copied().fold(1.0f32, f32::min);
        tracing::debug!(?scales, "safety layer clipped a base command");
        Checked {
            command: command.scaled_parts(scales),
            kept,
        }
    }
}

/// The largest scale in [`lo`, 1] that `allowed` accepts, to 8 bisection
/// steps: `lo` itself is taken as allowed, 1 as not.
fn largest_allowed(mut lo: f32, allowed: impl Fn(f32) -> bool) -> f32 {
    let mut hi = 1.0f32;
    for _ in 0..8 {
        let mid = 0.5 * (lo + hi);
        if allowed(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planning::Obstacle;
    use parry2d::shape::Cuboid;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    /// A command of `x` forward, `y` to the left and `yaw` of turn.
    fn command(x: f32, y: f32, yaw: f32) -> BaseCommand {
        BaseCommand {
            delta_m: Vector2::new(x, y),
            delta_yaw_rad: yaw,
        }
    }

    fn layer() -> SafetyLayer {
        SafetyLayer::new(
            CollisionMap::pen(Vector2::new(6.0, 5.0), Vector2::new(0.55, 0.25), 0.15)
                .with_obstacle(Obstacle {
                    obstacle_in_world: Isometry2::translation(3.0, 2.5),
                    shape: Cuboid::new(Vector2::new(0.6, 1.0)),
                }),
        )
    }

    #[test]
    fn a_command_into_the_railing_stops_short_of_the_margin() {
        let mut safety = layer();
        // Facing the +x railing, 1 m away from it (front edge 0.45 m away).
        let body = Isometry2::new(Vector2::new(5.0, 0.8), 0.0);
        let checked = safety.check(&body, command(0.5, 0.0, 0.0));
        assert!(checked.clipped());
        assert!(checked.kept > 0.5 && checked.kept < 0.65, "{checked:?}");
        let end = checked.command.target(&body);
        assert!(safety.map().clearance(&end) >= 0.15);
        assert_eq!(safety.clips(), 1);
        // Backing away is never clipped.
        let back = safety.check(&body, command(-0.3, 0.0, 0.2));
        assert!(!back.clipped());
    }

    #[test]
    fn at_the_margin_the_robot_still_moves_along_it() {
        let mut safety = layer();
        // Facing the +x railing with the front edge at the margin: forward
        // is refused, sideways along the railing is not.
        let body = Isometry2::new(Vector2::new(5.3, 0.8), 0.0);
        let forward = safety.check(&body, command(0.2, 0.0, 0.0));
        assert!(forward.kept < 0.01, "{forward:?}");
        let both = safety.check(&body, command(0.2, 0.25, 0.0));
        assert!(both.command.delta_m.x < 0.01, "{both:?}");
        assert!((both.command.delta_m.y - 0.25).abs() < 1e-6, "{both:?}");
        assert!(both.clipped());
        let end = both.command.target(&body);
        assert!(
            safety.map().edge_is_free(&body, &end)
                || safety.map().clearance(&end) >= safety.map().clearance(&body)
        );
    }

    /// The safety property over 100,000 random poses and commands: from a
    /// pose that keeps the margin, no command that leaves the layer brings
    /// the footprint within the margin anywhere along its motion; from a
    /// pose inside the margin, none reduces the clearance.
    #[test]
    fn no_command_leaves_that_breaks_the_margin() {
        let mut safety = layer();
        let mut rng = StdRng::seed_from_u64(42);
        let (mut safe_starts, mut clipped) = (0, 0);
        for _ in 0..100_000 {
            let body = Isometry2::new(
                Vector2::new(rng.random_range(0.0..6.0), rng.random_range(0.0..5.0)),
                rng.random_range(-3.2..3.2),
            );
            let command = BaseCommand {
                delta_m: Vector2::new(rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5)),
                delta_yaw_rad: rng.random_range(-0.5..0.5),
            };
            let checked = safety.check(&body, command);
            clipped += usize::from(checked.clipped());
            let end = checked.command.target(&body);
            if safety.map().is_free(&body) {
                safe_starts += 1;
                assert!(
                    safety.map().edge_is_free(&body, &end),
                    "{body} + {command:?} -> {checked:?} breaks the margin"
                );
            } else {
                assert!(
                    safety.map().clearance(&end) >= safety.map().clearance(&body),
                    "{body} + {command:?} -> {checked:?} moves closer while inside the margin"
                );
            }
        }
        // The samples exercised both cases and the clipping itself.
        assert!(safe_starts > 20_000, "{safe_starts}");
        assert!(clipped > 5_000, "{clipped}");
    }
}
