//! The paper's Algorithm 2 (the dustpan prior) on the playpen's dustpan
//! model: its procedurally generated episodes must stand the dustpan up now
//! and then, as the paper's prior did (18% in Table 2), or the prior data
//! hold no success for offline RL or RLPD to learn from.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use actor::episode::{ActionScale, ActionSpace, DustpanPrior, command_of};
use rand::SeedableRng;
use rand::rngs::StdRng;
use robot_bridge::config::{BridgeConfig, SceneKind, StepMode, TablePlacement};
use robot_bridge::world::{GraspHint, GraspOutcome, Gripper, Pose2, World};
use shm_schemas::robots::{RobotEntry, Role};

/// One episode of the prior from a fresh grasp; whether the dustpan stood.
fn episode(seed: u64) -> bool {
    let cfg = BridgeConfig {
        scene: SceneKind::Dustpan,
        table: TablePlacement::None,
        mode: StepMode::Lockstep,
        ..BridgeConfig::default()
    };
    let robots = [RobotEntry {
        name: "spot-1".into(),
        role: Role::Learn,
    }];
    let mut w = World::new(cfg, &robots);
    w.set_robot_pose(0, Pose2::new(1.4, 2.5, 0.0)).unwrap();
    w.set_object_pose("dustpan", Pose2::new(3.4, 2.5, std::f64::consts::PI))
        .unwrap();
    let out = w.grasp(0, GraspHint::Point([2.35, 2.5, 0.0])).unwrap();
    assert_eq!(
        out,
        GraspOutcome::Grasped(robot_bridge::world::ObjectId::Dustpan)
    );
    let scale = ActionScale {
        step_m: 0.3,
        turn_rad: 0.5,
    };
    let horizon = 8;
    let mut rng = StdRng::seed_from_u64(seed);
    let prior = DustpanPrior::new(&mut rng);
    let grip_z = w.observe(0).hand.z;
    for step in 0..horizon {
        let hand = w.observe(0).hand;
        let action = prior.action(step, horizon, &mut rng);
        let mut command = command_of(ActionSpace::Wrist, &action, hand, grip_z, scale);
        let last = command.gripper == Gripper::Open || step + 1 == horizon;
        // Move first, then let go on the episode's last step (as the actor does).
        command.gripper = Gripper::Keep;
        w.command(0, &command).unwrap();
        let dt = w.config().control_dt_s;
        w.run_for(dt);
        if last {
            break;
        }
    }
    w.release(0).unwrap();
    w.run_for(1.0);
    w.object_truth("dustpan").unwrap().upright
}

#[test]
fn algorithm_2_stands_the_dustpan_in_some_episodes() {
    let n = 200;
    let stood = (0..n).filter(|&s| episode(s)).count();
    let rate = stood as f64 / n as f64;
    eprintln!("Algorithm 2: the dustpan stood in {stood} of {n} episodes");
    // The paper's prior: 18%; here 13 of 200. Not never, not nearly always.
    assert!(
        (0.03..=0.45).contains(&rate),
        "Algorithm 2 stood the dustpan in {stood} of {n} episodes"
    );
}
