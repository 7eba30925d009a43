//! Every goal of the chair tasks can be reached with the chair held at its
//! backrest: the robot behind it must stand clear of the table and the
//! railings, at the goal and at the evaluation's jittered starts near it
//! (an unreachable goal makes every evaluation episode a failed grasp).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use actor::config::ActorConfig;
use actor::episode::{chair_grasp_pose, collision_map};
use protocol::Pose2;
use taskfile::TaskFile;

#[test]
fn the_robot_can_hold_the_chair_at_every_goal() {
    for task in ["chair-tablecorner", "chair-tablemiddle"] {
        let file = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../deploy/tasks")
            .join(format!("{task}.toml"));
        let file = TaskFile::load(&file).expect("task file");
        let cfg = ActorConfig::from_task(&file).expect("actor section");
        let info = file.task();
        let map = collision_map(&cfg);
        assert!(
            info.goals.len() >= 2,
            "{task}: a goal cycle needs two goals"
        );
        for g in &info.goals {
            for (dx, dy, dyaw) in [
                (0.0, 0.0, 0.0),
                (0.15, 0.15, 0.3),
                (-0.15, -0.15, -0.3),
                (0.15, -0.15, 0.3),
                (-0.15, 0.15, -0.3),
            ] {
                let chair = Pose2::new(g[0] + dx, g[1] + dy, g[2] + dyaw);
                assert!(
                    chair_grasp_pose(&map, chair).is_some(),
                    "{task}: no free pose to hold the chair at {chair:?} (goal {g:?})"
                );
            }
        }
    }
}
