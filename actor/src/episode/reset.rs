//! The sweeping task's resetting robot: it answers the learning robot's
//! reset requests by carrying the bag back to the reset region.

use std::time::Duration;

use nalgebra::Vector2;
use parry2d::shape::Cuboid;
use protocol::Pose2;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use shm_schemas::{CycleChannel, CycleKind, CycleMessage, Transport};

use super::links::{Links, LoopError};
use super::map::{free_pose_facing, with_object};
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

impl ResetLoop<'_> {
    fn map(&mut self, bag: Option<(f64, f64)>) -> Result<CollisionMap, LoopError> {
        let mut map = super::map::pen_map(self.cfg.safety_margin_m);
        for name in self.others.clone() {
            let pose = self.links.other_pose(&name)?;
            map = map.with_obstacle(Obstacle {
                obstacle_in_world: Pose2::iso(pose),
                shape: Cuboid::new(Vector2::new(0.65, 0.35)),
            });
        }
        if let Some(b) = bag {
            // The bag itself (0.3 x 0.2 m): walked up to, not into.
            map = with_object(map, b, 0.15);
        }
        Ok(map)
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
            // A drop point the walk reaches (another robot or a railing
            // may block the way to the first one drawn).
            let mut arrived = false;
            for _ in 0..self.cfg.grasp_attempts {
                let r = self.cfg.reset_region;
                let drop = (rng.random_range(r[0]..=r[2]), rng.random_range(r[1]..=r[3]));
                let body = body_of(&self.links.observe()?);
                let yaw = (drop.1 - body.y).atan2(drop.0 - body.x);
                let carry = Pose2::new(drop.0 - 0.85 * yaw.cos(), drop.1 - 0.85 * yaw.sin(), yaw);
                arrived = self.go(carry, None, rng)?;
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
            let _ = self.go(Pose2::new(h[0], h[1], h[2]), None, rng)?;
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
        }
        summary.stage_s = self.links.times;
        Ok(())
    }
}
