//! The sweeping task's resetting robot: it answers the learning robot's
//! reset requests by carrying the bag back to the reset region.

use std::time::Duration;

use nalgebra::Vector2;
use parry2d::shape::Cuboid;
use protocol::{Pose2, wrap_angle};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use shm_schemas::{CycleChannel, CycleKind, CycleMessage, Transport};

use super::links::{Links, LoopError};
use super::map::{free_pose_facing, free_pose_facing_at, with_object};
use super::observation::body_of;
use super::summary::Summary;
use super::task::Task;
use super::task::sweep::Sweep;
use crate::config::ActorConfig;
use crate::planning::{CollisionMap, Obstacle, RrtSettings};

/// The resetting robot of the sweeping task: waits for "bag needs reset",
/// finds the bag with the reward server, grasps it, carries it to the reset
/// region, drops it, walks home and says "reset done". It plans around the
/// other robots' reported poses.
#[derive(Debug)]
pub struct ResetLoop<'a> {
    /// The `[actor]` section.
    pub cfg: ActorConfig,
    /// The transport (signals, cycle channel).
    pub transport: &'a Transport,
    /// The reset handshake.
    pub channel: CycleChannel,
    /// Connections.
    pub links: Links,
    /// The other robots, to plan around.
    pub others: Vec<String>,
    /// The actor id.
    pub actor_id: u32,
}

/// Half the box another robot takes up, as the resetting robot plans
/// around it (its body with the broom or arm held in front), metres.
const ROBOT_BOX_HALF_M: [f64; 2] = [0.65, 0.35];

/// Another robot standing at `pose`, as the resetting robot plans around it.
fn robot_obstacle(pose: Pose2) -> Obstacle {
    let [hx, hy] = ROBOT_BOX_HALF_M;
    Obstacle {
        obstacle_in_world: Pose2::iso(pose),
        shape: Cuboid::new(Vector2::new(hx as f32, hy as f32)),
    }
}

/// How many drop points one carry draws at most before it gives up.
const DROP_DRAWS: usize = 32;

/// Half the bag's larger side: a drop point at least this far outside
/// another robot's box lets the bag fall clear of it.
const BAG_HALF_M: f64 = 0.15;

/// Where the resetting robot at `body` carries the bag: a drop point drawn
/// uniformly from `region` (`[x_min, y_min, x_max, y_max]`), clear of the
/// robots at `others`, and a free pose 0.85 m short of it facing it: from
/// `body`'s side, or where that pose is not free, from a side turned in 15
/// degree steps up to 180 degrees either way ([`free_pose_facing_at`]),
/// its yaw wrapped to (-pi, pi]. The robot waiting for the
/// reset often stands in the reset region and covers the straight approach
/// of most of it; a point with no free approach is drawn again, up to
/// [`DROP_DRAWS`] times. Each draw takes two numbers from `rng`, x then y,
/// and a first draw whose straight approach is free is the one kept.
pub(crate) fn carry_pose(
    map: &CollisionMap,
    others: &[Pose2],
    region: [f64; 4],
    body: Pose2,
    rng: &mut StdRng,
) -> Option<((f64, f64), Pose2)> {
    (0..DROP_DRAWS).find_map(|_| {
        let r = region;
        let drop = (rng.random_range(r[0]..=r[2]), rng.random_range(r[1]..=r[3]));
        if others.iter().any(|o| covers(*o, drop, BAG_HALF_M)) {
            return None;
        }
        let straight = (drop.1 - body.y).atan2(drop.0 - body.x);
        let carry = free_pose_facing_at(map, drop, straight, &[0.85], 180.0)?;
        Some((
            drop,
            Pose2 {
                yaw: wrap_angle(carry.yaw),
                ..carry
            },
        ))
    })
}

/// Whether `p` lies within `pad` of the box of a robot at `robot`
/// ([`robot_obstacle`]).
fn covers(robot: Pose2, p: (f64, f64), pad: f64) -> bool {
    let [hx, hy] = ROBOT_BOX_HALF_M;
    let (dx, dy) = (p.0 - robot.x, p.1 - robot.y);
    let (c, s) = (robot.yaw.cos(), robot.yaw.sin());
    let (lx, ly) = (c * dx + s * dy, -s * dx + c * dy);
    lx.abs() <= hx + pad && ly.abs() <= hy + pad
}

/// Where the resetting robot walks after a reset: its home, or where
/// another robot stands on it, the nearest free pose within 1 m of it.
pub(crate) fn home_pose(map: &CollisionMap, home: Pose2) -> Pose2 {
    if map.is_free(&Pose2::iso(home)) {
        return home;
    }
    map.nearest_free(Pose2::iso(home), 1.0)
        .map_or(home, |p| Pose2::from_iso(&p))
}

impl ResetLoop<'_> {
    fn map(&mut self, bag: Option<(f64, f64)>) -> Result<CollisionMap, LoopError> {
        let others = self.other_poses()?;
        Ok(self.map_around(&others, bag))
    }

    /// The pen with the robots at `others` and the bag at `bag`.
    fn map_around(&self, others: &[Pose2], bag: Option<(f64, f64)>) -> CollisionMap {
        let mut map = super::map::pen_map(self.cfg.safety_margin_m);
        for pose in others {
            map = map.with_obstacle(robot_obstacle(*pose));
        }
        if let Some(b) = bag {
            // The bag itself (0.3 x 0.2 m): walked up to, not into.
            map = with_object(map, b, 0.15);
        }
        map
    }

    /// Where the other robots stand.
    fn other_poses(&mut self) -> Result<Vec<Pose2>, LoopError> {
        self.others
            .clone()
            .iter()
            .map(|name| self.links.other_pose(name))
            .collect()
    }

    fn go(
        &mut self,
        goal: Pose2,
        bag: Option<(f64, f64)>,
        rng: &mut StdRng,
    ) -> Result<bool, LoopError> {
        let map = self.map(bag)?;
        self.links.walk_to(&map, goal, &RrtSettings::default(), rng)
    }

    fn reset_once(
        &mut self,
        hint: Option<(f64, f64)>,
        rng: &mut StdRng,
    ) -> Result<bool, LoopError> {
        for attempt in 1..=self.cfg.grasp_attempts {
            let Some(seen) =
                self.links
                    .evaluate(self.transport, Sweep.reward_name(), None, None, false)?
            else {
                tracing::warn!("the reward server did not answer");
                return Ok(false);
            };
            let Some(bag) = seen.state else {
                tracing::warn!(attempt, "the bag is not in view");
                // Walk up to where the sweeper last saw it and look there.
                if let Some(h) = hint {
                    let body = body_of(&self.links.observe()?);
                    let yaw = (h.1 - body.y).atan2(h.0 - body.x);
                    let map = self.map(None)?;
                    if let Some(stand) = free_pose_facing(&map, h, yaw, 1.3, 180.0) {
                        self.go(stand, Some(h), rng)?;
                    }
                }
                continue;
            };
            let body = body_of(&self.links.observe()?);
            let yaw = (bag.y - body.y).atan2(bag.x - body.x);
            let map = self.map(Some((bag.x, bag.y)))?;
            let Some(stand) = free_pose_facing(&map, (bag.x, bag.y), yaw, 0.85, 180.0) else {
                tracing::warn!(attempt, "no free pose next to the bag");
                continue;
            };
            if !self.go(stand, Some((bag.x, bag.y)), rng)? {
                tracing::warn!(attempt, "could not reach the bag");
                continue;
            }
            let reply = self.links.grasp([bag.x, bag.y, 0.2])?;
            if !reply.success {
                tracing::warn!(attempt, "grasp failed: {}", reply.reason);
                continue;
            }
            // A drop point the walk reaches (a railing may block the way
            // to the first one drawn).
            let mut arrived = false;
            for _ in 0..self.cfg.grasp_attempts {
                let body = body_of(&self.links.observe()?);
                let others = self.other_poses()?;
                let map = self.map_around(&others, None);
                let Some((drop, carry)) =
                    carry_pose(&map, &others, self.cfg.reset_region, body, rng)
                else {
                    // The other robot may have moved by the next attempt.
                    tracing::warn!(
                        "no drop point in the reset region {:?} has a free pose to carry the bag to",
                        self.cfg.reset_region
                    );
                    continue;
                };
                arrived = self
                    .links
                    .walk_to(&map, carry, &RrtSettings::default(), rng)?;
                if arrived {
                    break;
                }
                tracing::warn!(
                    "could not carry the bag to ({:.2}, {:.2}); stopped at {:?}",
                    drop.0,
                    drop.1,
                    body_of(&self.links.observe()?)
                );
            }
            self.links.release()?;
            let h = self.cfg.reset_home;
            let map = self.map(None)?;
            let home = home_pose(&map, Pose2::new(h[0], h[1], h[2]));
            let _ = self
                .links
                .walk_to(&map, home, &RrtSettings::default(), rng)?;
            return Ok(arrived);
        }
        Ok(false)
    }

    /// Answers reset requests until a signal.
    pub fn run(&mut self, summary: &mut Summary) -> Result<(), LoopError> {
        let mut rng = StdRng::seed_from_u64(self.cfg.seed ^ 0x5e5e7);
        let mut last = None;
        while self.transport.wait(Duration::from_millis(1)) {
            let m = match self.channel.try_recv() {
                Ok(Some(m)) => m,
                Ok(None) => continue,
                Err(e) => {
                    tracing::warn!("{e}");
                    continue;
                }
            };
            if m.kind() != Some(CycleKind::NeedsReset) || last == Some(m.cycle) {
                continue;
            }
            last = Some(m.cycle);
            tracing::info!(cycle = m.cycle, "resetting the bag");
            let hint = (m.object_x_m.is_finite() && m.object_y_m.is_finite())
                .then(|| (f64::from(m.object_x_m), f64::from(m.object_y_m)));
            let ok = match self.reset_once(hint, &mut rng) {
                Ok(ok) => ok,
                Err(LoopError::Stopped) => break,
                Err(e) => return Err(e),
            };
            let kind = if ok {
                CycleKind::ResetDone
            } else {
                CycleKind::ResetFailed
            };
            if ok {
                tracing::info!(cycle = m.cycle, "bag put back");
                summary.resets += 1;
            } else {
                summary.reset_failures += 1;
            }
            if let Err(e) = self.channel.send(CycleMessage::new(
                kind,
                self.actor_id,
                m.cycle,
                m.goal_index,
            )) {
                tracing::warn!("{e}");
            }
            summary.stage_s = self.links.times;
            summary.walks = self.links.walks;
        }
        summary.stage_s = self.links.times;
        summary.walks = self.links.walks;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episode::map::pen_map;

    const REGION: [f64; 4] = [1.0, 1.0, 2.5, 4.0];

    /// A reset of a sweeping run: the sweeper waits in the reset region
    /// while the resetting robot, holding the bag near the target, carries
    /// it there.
    const SWEEPER: Pose2 = Pose2 {
        x: 2.42,
        y: 2.82,
        yaw: 1.14,
    };
    const HOLDING: Pose2 = Pose2 {
        x: 3.55,
        y: 3.83,
        yaw: 1.90,
    };

    fn with_sweeper() -> CollisionMap {
        pen_map(0.1).with_obstacle(robot_obstacle(SWEEPER))
    }

    #[test]
    fn a_carry_steers_clear_of_the_robot_waiting_in_the_reset_region() {
        let map = with_sweeper();
        let mut blocked_straight = 0;
        for seed in 0..200 {
            let mut rng = StdRng::seed_from_u64(seed);
            let (drop, carry) =
                carry_pose(&map, &[SWEEPER], REGION, HOLDING, &mut rng).expect("a drop");
            assert!(map.is_free(&Pose2::iso(carry)), "seed {seed}: {carry:?}");
            assert!((REGION[0]..=REGION[2]).contains(&drop.0), "{drop:?}");
            assert!((REGION[1]..=REGION[3]).contains(&drop.1), "{drop:?}");
            assert!(
                !covers(SWEEPER, drop, BAG_HALF_M),
                "onto the sweeper: {drop:?}"
            );
            assert!(carry.yaw > -std::f64::consts::PI && carry.yaw <= std::f64::consts::PI);
            let short = (drop.0 - carry.x).hypot(drop.1 - carry.y);
            assert!((short - 0.85).abs() < 1e-9, "{short}");
            // Where the carry used to go: the first point, straight on.
            let mut rng = StdRng::seed_from_u64(seed);
            let first = (rng.random_range(1.0..=2.5), rng.random_range(1.0..=4.0));
            let yaw = (first.1 - HOLDING.y).atan2(first.0 - HOLDING.x);
            let straight = Pose2::new(first.0 - 0.85 * yaw.cos(), first.1 - 0.85 * yaw.sin(), yaw);
            blocked_straight += usize::from(!map.is_free(&Pose2::iso(straight)));
        }
        // The sweeper covers the straight approach of nearly all of the
        // region's points: the carry used to walk there and fail.
        assert!(blocked_straight >= 150, "{blocked_straight} of 200 blocked");
    }

    #[test]
    fn a_free_straight_approach_of_the_first_point_is_the_carry_drawn_as_before() {
        // The sweeper in the far corner of the region blocks some turned
        // approaches and the straight approach of a few points.
        let sweeper = Pose2::new(1.3, 1.4, 0.0);
        let map = pen_map(0.1).with_obstacle(robot_obstacle(sweeper));
        let body = Pose2::new(4.6, 0.8, std::f64::consts::PI);
        let (mut kept, mut changed) = (0, 0);
        for seed in 0..200 {
            let mut expected = StdRng::seed_from_u64(seed);
            let drop = (
                expected.random_range(1.0..=2.5),
                expected.random_range(1.0..=4.0),
            );
            let yaw = (drop.1 - body.y).atan2(drop.0 - body.x);
            let straight = Pose2::new(drop.0 - 0.85 * yaw.cos(), drop.1 - 0.85 * yaw.sin(), yaw);
            let mut rng = StdRng::seed_from_u64(seed);
            let got = carry_pose(&map, &[sweeper], REGION, body, &mut rng).expect("a drop");
            if map.is_free(&Pose2::iso(straight)) && !covers(sweeper, drop, BAG_HALF_M) {
                assert_eq!(got, (drop, straight), "seed {seed}");
                // Two numbers taken, no more.
                assert_eq!(rng.random::<u64>(), expected.random::<u64>(), "seed {seed}");
                kept += 1;
            } else {
                // Turned, or another point.
                assert_ne!(got.1, straight, "seed {seed}");
                assert!(map.is_free(&Pose2::iso(got.1)), "seed {seed}");
                changed += 1;
            }
        }
        assert!(
            kept >= 100 && changed >= 5,
            "{kept} kept, {changed} changed"
        );
    }

    #[test]
    fn no_drop_point_is_found_where_no_approach_is_free() {
        let blocked = pen_map(0.1).with_obstacle(Obstacle {
            obstacle_in_world: Pose2::iso(Pose2::new(1.75, 2.5, 0.0)),
            shape: Cuboid::new(Vector2::new(2.5, 3.0)),
        });
        let mut rng = StdRng::seed_from_u64(1);
        assert_eq!(carry_pose(&blocked, &[], REGION, HOLDING, &mut rng), None);
    }

    #[test]
    fn the_walk_home_steps_aside_of_a_robot_standing_on_it() {
        let home = Pose2::new(4.6, 0.8, std::f64::consts::PI);
        assert_eq!(home_pose(&pen_map(0.1), home), home);
        let map = pen_map(0.1).with_obstacle(robot_obstacle(Pose2::new(4.6, 1.4, 0.0)));
        assert!(!map.is_free(&Pose2::iso(home)));
        let aside = home_pose(&map, home);
        assert!(map.is_free(&Pose2::iso(aside)), "{aside:?}");
        assert!((aside.x - home.x).hypot(aside.y - home.y) <= 1.0 + 1e-6);
        // Its heading kept (pi may come back as -pi).
        assert!((aside.yaw.cos() - home.yaw.cos()).abs() < 1e-6);
        assert!((aside.yaw.sin() - home.yaw.sin()).abs() < 1e-6);
    }
}
