//! State estimation on the simulated playpen's rendered RGB-D frames, with
//! the task files' own `[reward]` sections: the estimate sees only pixels
//! and depth, and is compared with the world's ground truth.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use reward_server::config::RewardConfig;
use reward_server::estimate::{Estimate, RejectReason, RgbdFrame, estimate};
use reward_server::geometry::Intrinsics;
use reward_server::rewards::yaw_error;
use robot_bridge::config::{BridgeConfig, StepMode};
use robot_bridge::render::{Camera, Culling, Lighting, RgbdFrame as Rendered, render};
use robot_bridge::world::{ObjectId, Pose2, World};
use taskfile::TaskFile;

fn task(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(format!("../deploy/tasks/{name}.toml"))
}

fn world(name: &str, tweak: impl FnOnce(&mut BridgeConfig)) -> (World, RewardConfig) {
    let file = TaskFile::load(&task(name)).unwrap();
    let mut cfg = file.bridge().unwrap().clone();
    cfg.mode = StepMode::Lockstep;
    tweak(&mut cfg);
    (
        World::new(cfg, file.robots().entries()),
        file.reward().unwrap().clone(),
    )
}

fn shot(w: &World, px: u32) -> Rendered {
    let noise = &w.config().noise;
    render(
        &Camera::third_person(px),
        &w.draw_boxes(&[]),
        Lighting::at(
            w.time_s(),
            noise.lighting_amplitude,
            noise.lighting_period_s,
        ),
        noise.depth_noise_m,
        1,
        Culling::Aabb,
    )
}

fn view(f: &Rendered) -> RgbdFrame<'_> {
    let k = f.camera.intrinsics;
    RgbdFrame {
        camera: &f.camera.name,
        width: f.camera.px as usize,
        height: f.camera.px as usize,
        rgb: &f.rgb,
        depth_m: &f.depth_m,
        intrinsics: Intrinsics {
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
        },
        camera_in_world: f.camera.pose,
    }
}

fn estimate_of(w: &World, reward: &RewardConfig, px: u32) -> Estimate {
    let frame = shot(w, px);
    estimate(reward, &[view(&frame)]).unwrap()
}

#[test]
fn chair_position_within_5_cm_and_yaw_within_10_degrees() {
    let (mut w, reward) = world("chair-tablecorner", |_| {});
    let poses = [
        Pose2::new(2.0, 1.0, 0.1),
        Pose2::new(3.5, 2.5, 1.2),
        Pose2::new(1.5, 3.5, -2.4),
        Pose2::new(4.2, 1.6, 3.0),
        Pose2::new(2.8, 3.2, -0.9),
    ];
    for px in [128, 256] {
        for pose in poses {
            w.set_object_pose("chair", pose).unwrap();
            let est = estimate_of(&w, &reward, px);
            let got = est
                .accepted
                .unwrap_or_else(|| panic!("{px} px, {pose:?}: no chair ({:?})", est.rejected))
                .state;
            let err =
                ((got.centroid.x - pose.x).powi(2) + (got.centroid.y - pose.y).powi(2)).sqrt();
            let yaw = yaw_error(got.yaw_rad, pose.yaw, 1).to_degrees();
            assert!(
                err < 0.05,
                "{px} px, {pose:?}: position off by {err:.3} m ({got:?})"
            );
            assert!(
                yaw < 10.0,
                "{px} px, {pose:?}: yaw off by {yaw:.1} deg ({got:?})"
            );
        }
    }
}

#[test]
fn bag_position_within_5_cm() {
    let (mut w, reward) = world("sweep", |_| {});
    for pose in [
        Pose2::new(2.6, 2.5, 0.3),
        Pose2::new(4.8, 3.9, 1.0),
        Pose2::new(1.2, 4.0, -0.5),
        Pose2::new(3.4, 1.4, 2.0),
    ] {
        w.set_object_pose("bag", pose).unwrap();
        for px in [128, 256] {
            let est = estimate_of(&w, &reward, px);
            let got = est
                .accepted
                .unwrap_or_else(|| panic!("{px} px, {pose:?}: no bag ({:?})", est.rejected))
                .state;
            let err =
                ((got.centroid.x - pose.x).powi(2) + (got.centroid.y - pose.y).powi(2)).sqrt();
            assert!(err < 0.05, "{px} px, {pose:?}: bag off by {err:.3} m");
        }
    }
}

#[test]
fn a_standing_dustpan_is_told_from_a_lying_one() {
    let (mut w, reward) = world("dustpan-standup", |_| {});
    let threshold = reward.handle_height_threshold_m;
    let lying = estimate_of(&w, &reward, 128).accepted.unwrap().state;
    assert!(lying.height_m < threshold, "lying: {lying:?}");
    // Grasp the handle, raise it upright, release: it stands.
    w.set_robot_pose(0, Pose2::new(1.4, 2.5, 0.0)).unwrap();
    w.set_object_pose("dustpan", Pose2::new(3.4, 2.5, std::f64::consts::PI))
        .unwrap();
    let grasp = w
        .grasp(0, robot_bridge::world::GraspHint::Point([2.35, 2.5, 0.0]))
        .unwrap();
    assert_eq!(
        grasp,
        robot_bridge::world::GraspOutcome::Grasped(ObjectId::Dustpan)
    );
    let hand = robot_bridge::world::HandPose {
        x: 0.95,
        y: 0.0,
        z: 1.1,
        yaw: std::f64::consts::FRAC_PI_2,
    };
    w.command(
        0,
        &robot_bridge::world::Command {
            hand,
            ..Default::default()
        },
    )
    .unwrap();
    w.run_for(1.5);
    assert!(w.release(0).unwrap().contains("stands"));
    // Move the robot out of the camera's way.
    w.set_robot_pose(0, Pose2::new(0.8, 0.8, 0.0)).unwrap();
    let standing = estimate_of(&w, &reward, 128).accepted.unwrap().state;
    assert!(standing.height_m >= threshold, "standing: {standing:?}");
    assert!(w.object_truth("dustpan").unwrap().upright);
}

#[test]
fn look_alike_clutter_outside_the_pen_is_rejected() {
    for name in ["chair-tablecorner", "sweep", "dustpan-standup"] {
        let (w, reward) = world(name, |c| c.noise.clutter = true);
        let est = estimate_of(&w, &reward, 256);
        let outside: Vec<_> = est
            .rejected
            .iter()
            .filter(|r| r.reason == RejectReason::OutsidePen)
            .collect();
        assert!(
            !outside.is_empty(),
            "{name}: the clutter was not seen: {est:?}"
        );
        for r in &outside {
            let (x, y) = r.position_m.unwrap();
            assert!(
                !(0.0..=6.0).contains(&x) || !(0.0..=5.0).contains(&y),
                "{x} {y}"
            );
        }
        let got = est.accepted.expect("the real object is still found").state;
        let truth = w.ground_truth();
        let near = truth.iter().any(|o| {
            ((o.pose.x - got.centroid.x).powi(2) + (o.pose.y - got.centroid.y).powi(2)).sqrt() < 1.2
        });
        assert!(near, "{name}: accepted {got:?}, truth {truth:?}");
    }
}

#[test]
fn estimates_hold_through_depth_noise_and_dimmed_light() {
    let (mut w, reward) = world("chair-tablemiddle", |c| {
        c.noise.depth_noise_m = 0.01;
        c.noise.lighting_amplitude = 0.6;
        c.noise.lighting_period_s = 20.0;
    });
    let pose = Pose2::new(2.6, 1.4, 0.7);
    w.set_object_pose("chair", pose).unwrap();
    w.run_for(10.0);
    let truth = w.object_truth("chair").unwrap().pose;
    let est = estimate_of(&w, &reward, 256);
    let got = est
        .accepted
        .unwrap_or_else(|| panic!("{:?}", est.rejected))
        .state;
    let err = ((got.centroid.x - truth.x).powi(2) + (got.centroid.y - truth.y).powi(2)).sqrt();
    assert!(err < 0.08, "position off by {err:.3} m under noise");
    assert!(yaw_error(got.yaw_rad, truth.yaw, 1).to_degrees() < 15.0);
}
