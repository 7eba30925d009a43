//! Sweeping: the robot pushes the bag into the target with a broom, the
//! prior keeps the broom head near the bag ([`sweep_prior`]), and after a
//! success (and at each goal switch) the resetting robot puts the bag back.

use protocol::pb::reward::ObjectState;
use protocol::{HandPose, Pose2};
use rand::rngs::StdRng;

use super::{Approach, Hold, Prior, StepView, Task, skip_wrist_draw};
use crate::config::ActorConfig;
use crate::episode::action::ActionScale;
use crate::episode::action::ActionSpace;
use crate::episode::eval::in_region;
use crate::episode::links::LoopError;
use crate::episode::rig::Rig;

/// Sweeping.
#[derive(Debug, Clone, Copy, Default)]
pub struct Sweep;

/// The sweeping prior: keep the broom head within `radius` of the last
/// detected bag position; inside it the prior does nothing.
pub fn sweep_prior(
    body: Pose2,
    hand: HandPose,
    bag: (f64, f64),
    radius: f64,
    scale: ActionScale,
) -> [f32; 5] {
    let head = body.apply(hand.x, hand.y);
    let (dx, dy) = (bag.0 - head[0], bag.1 - head[1]);
    let d = (dx * dx + dy * dy).sqrt();
    if d <= radius {
        return [0.0; 5];
    }
    let local = {
        let (s, c) = body.yaw.sin_cos();
        [c * dx + s * dy, -s * dx + c * dy]
    };
    let k = (d - radius) / d;
    [
        (local[0] * k / scale.step_m).clamp(-1.0, 1.0) as f32,
        (local[1] * k / scale.step_m).clamp(-1.0, 1.0) as f32,
        0.0,
        0.0,
        0.0,
    ]
}

/// [`sweep_prior`] around the bag's latest estimate.
#[derive(Debug, Clone, Copy)]
struct SweepPrior {
    radius: f64,
    scale: ActionScale,
}

impl Prior for SweepPrior {
    fn act(&mut self, now: &StepView, _rng: &mut StdRng) -> Vec<f32> {
        sweep_prior(
            now.body,
            now.hand,
            (now.object.x, now.object.y),
            self.radius,
            self.scale,
        )
        .to_vec()
    }
}

impl Task for Sweep {
    fn object(&self) -> &'static str {
        "bag"
    }

    fn reward_name(&self) -> &'static str {
        "sweep"
    }

    fn action_space(&self) -> ActionSpace {
        ActionSpace::BaseAndHand
    }

    fn goals(&self, _rig: &mut Rig, poses: &[[f64; 3]]) -> Result<Vec<ObjectState>, LoopError> {
        Ok(poses
            .iter()
            .map(|g| ObjectState {
                x: g[0],
                y: g[1],
                yaw: g[2],
                part_height_m: 0.0,
            })
            .collect())
    }

    fn approach(&self, object: &ObjectState, goal: &ObjectState, _body: Pose2) -> Vec<Approach> {
        // Behind the bag, looking at the target.
        let (dx, dy) = (goal.x - object.x, goal.y - object.y);
        let yaw = dy.atan2(dx);
        let back = 0.95 + 0.3;
        vec![Approach {
            stand: Pose2::new(
                object.x - back * yaw.cos(),
                object.y - back * yaw.sin(),
                yaw,
            ),
            grip: [object.x, object.y, 0.1],
            facing: (object.x, object.y),
        }]
    }

    /// The bag can be pushed from any side.
    fn approach_turn_deg(&self) -> f64 {
        180.0
    }

    /// Nothing to grasp: the broom pushes.
    fn take_hold(&self, _rig: &mut Rig, _grip: [f64; 3], _turned: f64) -> Result<Hold, LoopError> {
        Ok(Hold::Ready)
    }

    fn prior(
        &self,
        rig: &Rig,
        _goal: &ObjectState,
        _start: Pose2,
        rng: &mut StdRng,
    ) -> Box<dyn Prior> {
        skip_wrist_draw(rng);
        Box::new(SweepPrior {
            radius: rig.cfg.sweep_radius_m,
            scale: rig.scale,
        })
    }

    fn stops_early(&self, _cfg: &ActorConfig, _last: bool, success: bool) -> bool {
        success
    }

    fn holds_object(&self) -> bool {
        false
    }

    /// Sweeping has one target: its goal cycle is the other robot putting
    /// the bag somewhere new.
    fn reset_robot_puts_back(&self) -> bool {
        true
    }

    /// The bag dropped at a random point of the reset region (where the
    /// resetting robot drops it in training).
    fn eval_start(
        &self,
        _poses: &[[f64; 3]],
        _current: usize,
        cfg: &ActorConfig,
        rng: &mut StdRng,
    ) -> Option<Pose2> {
        Some(in_region(cfg.reset_region, rng))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SCALE: ActionScale = ActionScale {
        step_m: 0.1,
        turn_rad: 0.3,
    };

    fn hand() -> HandPose {
        HandPose {
            x: 1.0,
            y: 0.0,
            z: 0.1,
            yaw: 0.0,
        }
    }

    #[test]
    fn inside_the_radius_the_prior_does_nothing() {
        // The broom head sits 1 m ahead of the body at (2, 2).
        let body = Pose2::new(1.0, 2.0, 0.0);
        assert_eq!(sweep_prior(body, hand(), (2.2, 2.1), 0.3, SCALE), [0.0; 5]);
    }

    #[test]
    fn outside_it_the_prior_moves_the_head_back_to_the_radius() {
        let body = Pose2::new(1.0, 2.0, 0.0);
        // 0.05 m beyond the radius, straight ahead: half a step forward.
        let a = sweep_prior(body, hand(), (2.35, 2.0), 0.3, SCALE);
        assert!((a[0] - 0.5).abs() < 1e-5 && a[1].abs() < 1e-6, "{a:?}");
        assert_eq!(&a[2..], &[0.0, 0.0, 0.0]);
        // The same offset seen by a body facing +y is a step to its right.
        let body = Pose2::new(2.0, 1.0, std::f64::consts::FRAC_PI_2);
        let a = sweep_prior(body, hand(), (2.35, 2.0), 0.3, SCALE);
        assert!(a[0].abs() < 1e-5 && (a[1] + 0.5).abs() < 1e-5, "{a:?}");
    }

    #[test]
    fn a_far_bag_asks_for_at_most_a_full_step() {
        let body = Pose2::new(1.0, 2.0, 0.3);
        for bag in [(5.0, 4.0), (0.0, 0.0), (1.0, 4.5), (-3.0, 2.0)] {
            let a = sweep_prior(body, hand(), bag, 0.3, SCALE);
            assert!(a.iter().all(|v| (-1.0..=1.0).contains(v)), "{bag:?}: {a:?}");
            assert!(a[0].abs().max(a[1].abs()) > 0.99, "{bag:?}: {a:?}");
            assert_eq!(&a[2..], &[0.0, 0.0, 0.0]);
        }
        // Deterministic: the same inputs give the same action.
        assert_eq!(
            sweep_prior(body, hand(), (5.0, 4.0), 0.3, SCALE),
            sweep_prior(body, hand(), (5.0, 4.0), 0.3, SCALE)
        );
    }

    #[test]
    fn an_eval_start_lies_in_the_reset_region() {
        use rand::SeedableRng;
        let cfg = ActorConfig {
            reset_region: [4.0, 3.5, 2.0, 1.5],
            ..ActorConfig::default()
        };
        let mut rng = StdRng::seed_from_u64(3);
        for _ in 0..50 {
            let p = Sweep.eval_start(&[], 0, &cfg, &mut rng).expect("a start");
            assert!(
                (2.0..=4.0).contains(&p.x) && (1.5..=3.5).contains(&p.y),
                "{p:?}"
            );
            assert!(p.yaw.abs() <= std::f64::consts::PI);
        }
    }
}
