//! Chair moving: the robot grasps the chair by its backrest and pushes it
//! to a goal beside the table; the prior is [`ChairPrior`] along an RRT*
//! path to the body pose that puts the chair at the goal.

use protocol::Pose2;
use protocol::pb::reward::ObjectState;
use rand::rngs::StdRng;
use taskfile::bridge::CHAIR_BACK_OFFSET_M;

use super::{Approach, Hold, Prior, StepView, Task, skip_wrist_draw};
use crate::chair_prior::{BaseLimits, ChairPrior};
use crate::config::ActorConfig;
use crate::episode::action::{ActionSpace, HAND_NEUTRAL_X};
use crate::episode::eval::near;
use crate::episode::links::LoopError;
use crate::episode::map::{free_pose_facing, with_object};
use crate::episode::rig::Rig;
use crate::planning::{CollisionMap, RrtSettings, rrt_star};

/// Chair moving (either table placement).
#[derive(Debug, Clone, Copy, Default)]
pub struct Chair;

impl Prior for ChairPrior {
    fn act(&mut self, now: &StepView, _rng: &mut StdRng) -> Vec<f32> {
        self.action(&Pose2::iso(now.body)).to_vec()
    }
}

impl Task for Chair {
    fn object(&self) -> &'static str {
        "chair"
    }

    fn reward_name(&self) -> &'static str {
        "chair"
    }

    fn action_space(&self) -> ActionSpace {
        ActionSpace::BaseAndHand
    }

    /// From goal images: the paper extracts each goal from its image.
    fn goals(&self, rig: &mut Rig, poses: &[[f64; 3]]) -> Result<Vec<ObjectState>, LoopError> {
        poses
            .iter()
            .enumerate()
            .map(|(k, &[x, y, yaw])| {
                rig.links.goal_from_image(
                    self.reward_name(),
                    self.object(),
                    k,
                    Pose2::new(x, y, yaw),
                )
            })
            .collect()
    }

    fn approach(&self, object: &ObjectState, _goal: &ObjectState, _body: Pose2) -> Vec<Approach> {
        // Facing the chair's forward direction, hand at the backrest.
        let o = Pose2::new(object.x, object.y, object.yaw);
        let back = o.apply(-CHAIR_BACK_OFFSET_M, 0.0);
        let stand = o.apply(-CHAIR_BACK_OFFSET_M - HAND_NEUTRAL_X, 0.0);
        vec![Approach {
            stand: Pose2::new(stand[0], stand[1], object.yaw),
            grip: [back[0], back[1], 0.85],
            facing: (back[0], back[1]),
        }]
    }

    /// The backrest can be reached from up to 30 degrees aside.
    fn approach_turn_deg(&self) -> f64 {
        30.0
    }

    fn take_hold(&self, rig: &mut Rig, grip: [f64; 3], _turned: f64) -> Result<Hold, LoopError> {
        let reply = rig.links.grasp(grip)?;
        Ok(if reply.success {
            Hold::Ready
        } else {
            Hold::Failed(reply.reason)
        })
    }

    /// RRT* over the table-top map to the body pose that would put the
    /// chair at the goal.
    fn prior(
        &self,
        rig: &Rig,
        goal: &ObjectState,
        start: Pose2,
        rng: &mut StdRng,
    ) -> Box<dyn Prior> {
        let g = Pose2::new(goal.x, goal.y, goal.yaw);
        let target = g.apply(-(HAND_NEUTRAL_X + CHAIR_BACK_OFFSET_M), 0.0);
        let map = rig.prior_map();
        let start = Pose2::iso(start);
        let settings = RrtSettings::default();
        let path = rrt_star(
            &map,
            start,
            Pose2::iso(Pose2::new(target[0], target[1], goal.yaw)),
            &settings,
            rng,
        )
        .unwrap_or_else(|| vec![start]);
        skip_wrist_draw(rng);
        Box::new(ChairPrior::new(
            path,
            BaseLimits {
                max_step_m: rig.scale.step_m as f32,
                max_turn_rad: rig.scale.turn_rad as f32,
            },
            0.1,
            0.15,
        ))
    }

    fn stops_early(&self, cfg: &ActorConfig, _last: bool, success: bool) -> bool {
        cfg.early_stop && success
    }

    fn holds_object(&self) -> bool {
        true
    }

    fn after_episode(&self, rig: &mut Rig) -> Result<(), LoopError> {
        rig.let_go()
    }

    fn episode_success(&self, rewards: &[f64], _success: bool) -> bool {
        rewards.iter().any(|r| *r > 1.0)
    }

    /// Near the goal opposite the current one (a single goal: where the
    /// scene puts the chair).
    fn eval_start(
        &self,
        poses: &[[f64; 3]],
        current: usize,
        _cfg: &ActorConfig,
        rng: &mut StdRng,
    ) -> Option<Pose2> {
        (poses.len() >= 2).then(|| near(poses[(current + 1) % poses.len()], rng))
    }
}

/// Where the robot stands to grasp a chair at `chair` by its backrest: a
/// free pose within 30 degrees of straight behind it, or None when the
/// table or a railing is in the way (the chair itself is an obstacle).
pub fn chair_grasp_pose(map: &CollisionMap, chair: Pose2) -> Option<Pose2> {
    let back = chair.apply(-CHAIR_BACK_OFFSET_M, 0.0);
    let map = with_object(map.clone(), (chair.x, chair.y), 0.3);
    free_pose_facing(&map, (back[0], back[1]), chair.yaw, HAND_NEUTRAL_X, 30.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_chair_is_approached_from_behind_its_backrest() {
        let chair = ObjectState {
            x: 3.0,
            y: 2.0,
            yaw: std::f64::consts::FRAC_PI_2,
            part_height_m: 0.0,
        };
        let a = Chair.approach(&chair, &chair, Pose2::default());
        assert_eq!(a.len(), 1);
        let a = a[0];
        // Facing +y, the backrest 0.22 m behind the centre, the body the
        // hand's reach behind that.
        assert!((a.grip[0] - 3.0).abs() < 1e-9 && (a.grip[1] - 1.78).abs() < 1e-9);
        assert!((a.stand.y - (1.78 - HAND_NEUTRAL_X)).abs() < 1e-9);
        assert!((a.stand.yaw - chair.yaw).abs() < 1e-9);
        assert_eq!(a.facing, (a.grip[0], a.grip[1]));
    }

    #[test]
    fn an_eval_start_lies_near_the_other_goal() {
        use rand::SeedableRng;
        let poses = [[1.0, 1.0, 0.0], [4.0, 3.0, 1.0]];
        let cfg = ActorConfig::default();
        let mut rng = StdRng::seed_from_u64(7);
        for _ in 0..50 {
            let p = Chair
                .eval_start(&poses, 0, &cfg, &mut rng)
                .expect("two goals");
            assert!((p.x - 4.0).abs() <= 0.15 && (p.y - 3.0).abs() <= 0.15);
            assert!((p.yaw - 1.0).abs() <= 0.3);
        }
        assert_eq!(Chair.eval_start(&poses[..1], 0, &cfg, &mut rng), None);
    }
}
