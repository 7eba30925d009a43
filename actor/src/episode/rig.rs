//! The learning robot as the loop and its task drive it: the connections,
//! the `[actor]` section, the action scale, and the few moves that both the
//! loop and the tasks make (walk somewhere, set the hand's height, let go).

use protocol::{Command, HandPose, Pose2};
use rand::rngs::StdRng;

use super::action::ActionScale;
use super::links::{Links, LoopError};
use super::map::collision_map;
use super::observation::hand_of;
use crate::config::ActorConfig;
use crate::planning::{CollisionMap, RrtSettings};

/// What a task's hooks may use of the learning robot.
#[derive(Debug)]
pub struct Rig {
    /// The `[actor]` section.
    pub cfg: ActorConfig,
    /// Connections.
    pub links: Links,
    /// Base action scale.
    pub scale: ActionScale,
    /// The dustpan's standing height (reward section), for the reset.
    pub handle_threshold_m: f64,
}

impl Rig {
    /// The map of the chair prior and the safety layer (railings and table).
    pub fn prior_map(&self) -> CollisionMap {
        collision_map(&self.cfg)
    }

    /// Plans with RRT* and walks there; `false` when no path was found or
    /// the walk did not arrive.
    pub fn go_to(
        &mut self,
        map: &CollisionMap,
        goal: Pose2,
        rng: &mut StdRng,
    ) -> Result<bool, LoopError> {
        let settings = RrtSettings {
            iterations: 2500,
            ..RrtSettings::default()
        };
        self.links.walk_to(map, goal, &settings, rng)
    }

    /// One control step moving only the hand, to height `z`.
    pub fn hand_to(&mut self, z: f64) -> Result<(), LoopError> {
        let obs = self.links.observe()?;
        self.links.command(&Command {
            hand: HandPose { z, ..hand_of(&obs) },
            ..Command::default()
        })?;
        Ok(())
    }

    /// Opens the hand, lifts the arm clear and steps back, so the next
    /// estimate sees the whole object.
    pub fn let_go(&mut self) -> Result<(), LoopError> {
        self.links.release()?;
        self.links.command(&Command {
            base_dx_m: -0.5 * self.scale.step_m,
            hand: HandPose::default(),
            ..Command::default()
        })?;
        Ok(())
    }
}
