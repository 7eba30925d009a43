//! The playpen's physics and cameras, on the world directly (lockstep).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use robot_bridge::config::{BridgeConfig, SceneKind, StepMode, TablePlacement};
use robot_bridge::render::{BodyCamera, Camera, Culling, Lighting, render};
use robot_bridge::world::{
    CHAIR_HOLD_M, Command, GraspHint, GraspOutcome, Gripper, HandPose, NavStatus, ObjectId, Pose2,
    Tag, World, footprint_corners,
};
use shm_schemas::robots::{RobotEntry, Role};

fn entries(n: usize) -> Vec<RobotEntry> {
    let roles = [Role::Learn, Role::Reset];
    (0..n)
        .map(|i| RobotEntry {
            name: format!("spot-{}", i + 1),
            role: roles[i.min(1)],
        })
        .collect()
}

fn world(scene: SceneKind, table: TablePlacement, robots: usize) -> World {
    let cfg = BridgeConfig {
        scene,
        table,
        mode: StepMode::Lockstep,
        ..BridgeConfig::default()
    };
    World::new(cfg, &entries(robots))
}

fn truth(w: &World, id: ObjectId) -> robot_bridge::world::ObjectTruth {
    w.object_truth(id.name()).unwrap()
}

/// One control step: base motion, hand target, then the step's physics.
fn step(w: &mut World, i: usize, dx: f64, dy: f64, dyaw: f64, hand: HandPose) -> f64 {
    let c = Command {
        base_dx_m: dx,
        base_dy_m: dy,
        base_dyaw_rad: dyaw,
        hand,
        gripper: Gripper::Keep,
    };
    let out = w.command(i, &c).unwrap();
    let dt = w.config().control_dt_s;
    w.run_for(dt);
    out.allowed_fraction
}

fn hand_of(w: &World, i: usize) -> HandPose {
    w.observe(i).hand
}

/// Robot 0 at `robot`, the chair at `chair` (backrest towards the robot),
/// grasped at its backrest.
fn holding_chair(table: TablePlacement, robot: Pose2, chair: Pose2) -> World {
    let mut w = world(SceneKind::Chair, table, 1);
    w.set_robot_pose(0, robot).unwrap();
    w.set_object_pose("chair", chair).unwrap();
    let back = chair.apply(-0.22, 0.0);
    let out = w
        .grasp(0, GraspHint::Point([back[0], back[1], 0.8]))
        .unwrap();
    assert_eq!(out, GraspOutcome::Grasped(ObjectId::Chair));
    w
}

#[test]
fn a_chair_dragged_straight_through_the_table_jams() {
    // The table in the middle spans x 2.3..3.7, y 2.1..2.9; the chair's
    // goal is beyond it on the straight line.
    let goal = [5.4, 2.4];
    let mut w = holding_chair(
        TablePlacement::Middle,
        Pose2::new(0.9, 2.4, 0.0),
        Pose2::new(2.0, 2.4, 0.0),
    );
    let max = w.config().max_speed_mps * w.config().control_dt_s;
    for _ in 0..30 {
        let hand = hand_of(&w, 0);
        step(&mut w, 0, max, 0.0, 0.0, hand);
    }
    let chair = truth(&w, ObjectId::Chair);
    let dist = ((chair.pose.x - goal[0]).powi(2) + (chair.pose.y - goal[1]).powi(2)).sqrt();
    assert!(
        chair.pose.x < 2.3,
        "the chair passed through the table: x = {:.2}",
        chair.pose.x
    );
    assert!(dist > 2.5, "the chair came within {dist:.2} m of its goal");
    let robot = w.robot_pose(0);
    assert!(robot.x < 1.5, "the robot got through: x = {:.2}", robot.x);
    // Jammed, not lost: the chair is still in the hand.
    assert_eq!(chair.held_by.as_deref(), Some("spot-1"));
}

#[test]
fn a_chair_taken_round_the_table_arrives() {
    let goal = [5.4, 2.4];
    let mut w = holding_chair(
        TablePlacement::Middle,
        Pose2::new(0.9, 2.4, 0.0),
        Pose2::new(2.0, 2.4, 0.0),
    );
    let route = [
        Pose2::new(0.9, 1.2, 0.0),
        Pose2::new(4.3, 1.2, 0.0),
        Pose2::new(4.3, 2.4, 0.0),
    ];
    w.navigate(0, &route, 60.0).unwrap();
    for _ in 0..(60.0 * w.config().physics_hz) as usize {
        if w.observe(0).nav != NavStatus::Running {
            break;
        }
        w.step();
    }
    assert_eq!(w.observe(0).nav, NavStatus::Arrived);
    let chair = truth(&w, ObjectId::Chair);
    assert_eq!(chair.held_by.as_deref(), Some("spot-1"), "the grasp held");
    let dist = ((chair.pose.x - goal[0]).powi(2) + (chair.pose.y - goal[1]).powi(2)).sqrt();
    assert!(
        dist < 0.15,
        "the chair is {dist:.2} m from its goal: {chair:?}, robot {:?}",
        w.robot_pose(0)
    );
}

/// Robot 0 lets the chair go: where the chair is 3 s later, and 5 s after
/// that.
fn let_go_and_wait(w: &mut World) -> (Pose2, Pose2) {
    w.release(0).unwrap();
    w.run_for(3.0);
    let rest = truth(w, ObjectId::Chair).pose;
    w.run_for(5.0);
    (rest, truth(w, ObjectId::Chair).pose)
}

#[test]
fn a_released_chair_comes_to_rest() {
    let mut w = holding_chair(
        TablePlacement::None,
        Pose2::new(1.0, 2.4, 0.0),
        Pose2::new(2.04, 2.4, 0.0),
    );
    let max = w.config().max_speed_mps * w.config().control_dt_s;
    for _ in 0..4 {
        let hand = hand_of(&w, 0);
        step(&mut w, 0, max, 0.0, 0.0, hand);
    }
    let (rest, later) = let_go_and_wait(&mut w);
    let moved = ((later.x - rest.x).powi(2) + (later.y - rest.y).powi(2)).sqrt();
    assert!(moved < 1e-3, "the released chair drifted {moved:.3} m");
    assert!(rest.x < 3.6, "the chair slid on to x = {:.2}", rest.x);
}

#[test]
fn a_chair_turned_and_released_stops_turning() {
    // Turning with the chair in hand twists it (the grip's spring and the
    // force at the backrest both push on its yaw); once let go, nothing
    // does: its yaw comes to rest with its position.
    let mut w = holding_chair(
        TablePlacement::None,
        Pose2::new(1.5, 2.4, 0.0),
        Pose2::new(2.54, 2.4, 0.0),
    );
    let (step_m, turn) = (
        0.5 * w.config().max_speed_mps * w.config().control_dt_s,
        0.4,
    );
    for _ in 0..6 {
        let hand = hand_of(&w, 0);
        step(&mut w, 0, step_m, 0.0, turn, hand);
    }
    assert_eq!(
        truth(&w, ObjectId::Chair).held_by.as_deref(),
        Some("spot-1")
    );
    let (rest, later) = let_go_and_wait(&mut w);
    let turned = (later.yaw - rest.yaw).abs();
    let moved = ((later.x - rest.x).powi(2) + (later.y - rest.y).powi(2)).sqrt();
    assert!(
        turned < 1e-3 && moved < 1e-3,
        "the released chair went on turning {turned:.3} rad and moving {moved:.3} m in 5 s"
    );
}

#[test]
fn a_chair_pinned_against_the_table_holds_the_robot_back() {
    // The arm reaches forward with the chair held: in the open the chair
    // follows the hand; pinned against the table's west side it stays in
    // the hand and holds the hand back, and then the base, which may
    // still step aside; once the robot backs off, it follows again.
    let reach = |table| {
        let mut w = holding_chair(table, Pose2::new(1.0, 2.4, 0.0), Pose2::new(2.04, 2.4, 0.0));
        let mut hand = hand_of(&w, 0);
        hand.x = 1.3;
        let mut events = Vec::new();
        for _ in 0..3 {
            step(&mut w, 0, 0.0, 0.0, 0.0, hand);
            events.extend(w.take_events(0));
        }
        (w, events)
    };
    let (w, events) = reach(TablePlacement::None);
    let chair = truth(&w, ObjectId::Chair);
    assert_eq!(chair.held_by.as_deref(), Some("spot-1"), "{events:?}");
    assert!(
        chair.pose.x > 2.3,
        "the chair followed the hand: x = {:.2}",
        chair.pose.x
    );
    // The hand got where it was sent (the chair slowed it at most).
    assert!(
        (hand_of(&w, 0).x - 1.3).abs() < 0.01,
        "{:?} {events:?}",
        hand_of(&w, 0)
    );

    let (mut w, events) = reach(TablePlacement::Middle);
    let stretch = |w: &World| {
        let chair = truth(w, ObjectId::Chair).pose;
        let grasp = chair.apply(-0.22, 0.0);
        let body = w.robot_pose(0);
        let h = hand_of(w, 0);
        let hand = body.apply(h.x, h.y);
        ((hand[0] - grasp[0]).powi(2) + (hand[1] - grasp[1]).powi(2)).sqrt()
    };
    let chair = truth(&w, ObjectId::Chair);
    assert_eq!(chair.held_by.as_deref(), Some("spot-1"), "{events:?}");
    assert!(
        chair.pose.x < 2.1,
        "the chair went into the table: x = {:.2}",
        chair.pose.x
    );
    assert!(
        hand_of(&w, 0).x < 1.25,
        "the hand reached on: {:?}",
        hand_of(&w, 0)
    );
    assert!(stretch(&w) <= CHAIR_HOLD_M + 0.01, "{:.3}", stretch(&w));
    assert!(w.observe(0).held_steps > 0);
    assert!(
        events.iter().any(|e| e.contains("holds the robot back")),
        "{events:?}"
    );
    // Walking on into the table: the base goes no further than the grip
    // lets it, and the chair stays in the hand.
    let max = w.config().max_speed_mps * w.config().control_dt_s;
    let x0 = w.robot_pose(0).x;
    for _ in 0..6 {
        let hand = hand_of(&w, 0);
        step(&mut w, 0, max, 0.0, 0.0, hand);
    }
    assert!(
        w.robot_pose(0).x - x0 < 0.05,
        "the robot walked on {:.2} m",
        w.robot_pose(0).x - x0
    );
    assert_eq!(w.observe(0).holding, Some(ObjectId::Chair));
    assert!(stretch(&w) <= CHAIR_HOLD_M + 0.01, "{:.3}", stretch(&w));
    // Held at that stretch, the robot still steps aside along the table:
    // only the motion away from the grip is held back, and the chair
    // slides along with the hand.
    let (y0, chair_y0) = (w.robot_pose(0).y, truth(&w, ObjectId::Chair).pose.y);
    for _ in 0..3 {
        let hand = hand_of(&w, 0);
        step(&mut w, 0, 0.0, 0.5 * max, 0.0, hand);
    }
    let chair = truth(&w, ObjectId::Chair);
    assert!(
        w.robot_pose(0).y - y0 > 0.1 && chair.pose.y - chair_y0 > 0.05,
        "the robot stepped {:.2} m aside, the chair {:.2} m",
        w.robot_pose(0).y - y0,
        chair.pose.y - chair_y0
    );
    assert_eq!(chair.held_by.as_deref(), Some("spot-1"));
    assert!(stretch(&w) <= CHAIR_HOLD_M + 0.01, "{:.3}", stretch(&w));
    // Backing off frees it: the chair comes along.
    let before = (truth(&w, ObjectId::Chair).pose.x, w.robot_pose(0).x);
    for _ in 0..2 {
        let hand = hand_of(&w, 0);
        step(&mut w, 0, -0.5 * max, 0.0, 0.0, hand);
    }
    let after = (truth(&w, ObjectId::Chair), w.robot_pose(0).x);
    assert_eq!(after.0.held_by.as_deref(), Some("spot-1"));
    assert!(
        after.0.pose.x < before.0 - 0.05 && stretch(&w) <= CHAIR_HOLD_M + 0.01,
        "the chair stayed at x = {:.2} (from {:.2}, {:.2} m from the hand); the robot went \
         from {:.2} to {:.2}",
        after.0.pose.x,
        before.0,
        stretch(&w),
        before.1,
        after.1
    );
}

#[test]
fn the_broom_pushes_the_bag_into_the_target() {
    let mut w = world(SceneKind::Sweep, TablePlacement::None, 2);
    w.set_robot_pose(0, Pose2::new(1.5, 2.5, 0.0)).unwrap();
    w.set_object_pose("bag", Pose2::new(2.6, 2.5, 0.0)).unwrap();
    // The target rectangle of this test: x 4.2..5.2, y 2.0..3.0.
    let in_target = |p: Pose2| (4.2..=5.2).contains(&p.x) && (2.0..=3.0).contains(&p.y);
    let hand = HandPose {
        x: 0.8,
        y: 0.0,
        z: 0.3,
        yaw: 0.0,
    };
    let max = w.config().max_speed_mps * w.config().control_dt_s;
    let mut pushed = false;
    for _ in 0..20 {
        step(&mut w, 0, max * 0.6, 0.0, 0.0, hand);
        let bag = truth(&w, ObjectId::Bag).pose;
        if in_target(bag) {
            pushed = true;
            break;
        }
    }
    let bag = truth(&w, ObjectId::Bag).pose;
    assert!(pushed, "the bag is at ({:.2}, {:.2})", bag.x, bag.y);
    assert_eq!(
        truth(&w, ObjectId::Broom).held_by.as_deref(),
        Some("spot-1")
    );
    // Without the broom in the way the bag does not move by itself.
    let mut still = world(SceneKind::Sweep, TablePlacement::None, 2);
    let before = truth(&still, ObjectId::Bag).pose;
    still.run_for(5.0);
    assert_eq!(truth(&still, ObjectId::Bag).pose, before);
}

#[test]
fn the_broom_cannot_push_the_bag_through_a_railing() {
    let mut w = world(SceneKind::Sweep, TablePlacement::None, 2);
    // Facing the south railing, the bag between broom and railing.
    w.set_robot_pose(0, Pose2::new(2.0, 1.2, -std::f64::consts::FRAC_PI_2))
        .unwrap();
    w.set_object_pose("bag", Pose2::new(2.0, 0.3, 0.0)).unwrap();
    let hand = HandPose {
        x: 1.3,
        y: 0.0,
        z: 0.3,
        yaw: 0.0,
    };
    let max = w.config().max_speed_mps * w.config().control_dt_s;
    for _ in 0..20 {
        step(&mut w, 0, max, 0.0, 0.0, hand);
    }
    let bag = truth(&w, ObjectId::Bag).pose;
    assert!(
        bag.y > 0.0,
        "the bag went through the railing: y = {:.2}",
        bag.y
    );
    assert!((0.0..=6.0).contains(&bag.x));
}

#[test]
fn the_resetter_carries_the_bag_and_drops_it() {
    let mut w = world(SceneKind::Sweep, TablePlacement::None, 2);
    w.set_object_pose("bag", Pose2::new(3.0, 3.0, 0.3)).unwrap();
    w.set_robot_pose(1, Pose2::new(3.8, 3.0, std::f64::consts::PI))
        .unwrap();
    // The sweeper's broom right beside the bag: the resetter takes the bag.
    w.set_robot_pose(0, Pose2::new(2.0, 3.2, 0.0)).unwrap();
    w.run_for(0.1);
    assert!(((w.object_truth("broom").unwrap().pose.x) - 2.8).abs() < 0.2);
    let out = w.grasp(1, GraspHint::Point([2.9, 3.1, 0.1])).unwrap();
    assert_eq!(out, GraspOutcome::Grasped(ObjectId::Bag));
    w.set_robot_pose(0, Pose2::new(1.0, 1.0, 0.0)).unwrap();
    let mut hand = hand_of(&w, 1);
    hand.z = 0.8;
    let max = w.config().max_speed_mps * w.config().control_dt_s;
    for _ in 0..6 {
        step(&mut w, 1, 0.0, max, 0.0, hand);
        let bag = truth(&w, ObjectId::Bag);
        let h = w.hand_world(1);
        assert!((bag.pose.x - h[0]).abs() < 1e-9 && (bag.pose.y - h[1]).abs() < 1e-9);
        assert_eq!(bag.held_by.as_deref(), Some("spot-2"));
    }
    let drop_at = w.hand_world(1);
    let event = w.release(1).unwrap();
    assert!(event.contains("dropped the bag"), "{event}");
    w.run_for(2.0);
    let bag = truth(&w, ObjectId::Bag);
    assert!(bag.held_by.is_none());
    let moved = ((bag.pose.x - 3.0).powi(2) + (bag.pose.y - 3.0).powi(2)).sqrt();
    assert!(moved > 1.5, "the bag moved {moved:.2} m");
    assert!((bag.pose.x - drop_at[0]).abs() < 0.05 && (bag.pose.y - drop_at[1]).abs() < 0.05);
}

/// The dustpan grasped at its handle, the hand raised to `z` and turned to
/// `wrist` (relative to the body), then released.
fn dustpan_release(z: f64, wrist: f64) -> (robot_bridge::world::ObjectTruth, String) {
    let mut w = world(SceneKind::Dustpan, TablePlacement::None, 1);
    w.set_robot_pose(0, Pose2::new(1.4, 2.5, 0.0)).unwrap();
    w.set_object_pose("dustpan", Pose2::new(3.4, 2.5, std::f64::consts::PI))
        .unwrap();
    let lying = truth(&w, ObjectId::Dustpan);
    assert!(lying.part_height_m < 0.05 && !lying.upright);
    let out = w.grasp(0, GraspHint::Point([2.35, 2.5, 0.0])).unwrap();
    assert_eq!(out, GraspOutcome::Grasped(ObjectId::Dustpan));
    let mut hand = hand_of(&w, 0);
    hand.z = z;
    hand.yaw = wrist;
    for _ in 0..3 {
        step(&mut w, 0, 0.0, 0.0, 0.0, hand);
    }
    let held = truth(&w, ObjectId::Dustpan);
    assert!(
        (held.part_height_m - z.min(1.05) - 0.02).abs() < 0.02,
        "{held:?}"
    );
    let event = w.release(0).unwrap();
    w.run_for(1.0);
    (truth(&w, ObjectId::Dustpan), event)
}

#[test]
fn the_dustpan_stands_only_when_released_upright_and_aligned() {
    let quarter = std::f64::consts::FRAC_PI_2;
    let (upright, event) = dustpan_release(1.1, quarter);
    assert!(upright.upright, "{event}");
    assert!(upright.part_height_m > 1.0, "{upright:?}");
    assert!(event.contains("stands"), "{event}");

    let (other_way, event) = dustpan_release(1.1, -quarter);
    assert!(other_way.upright, "{event}");

    let (tilted, event) = dustpan_release(0.6, quarter);
    assert!(!tilted.upright, "{event}");
    assert!(tilted.part_height_m < 0.05, "{tilted:?}");
    assert!(event.contains("fell"), "{event}");

    let (twisted, event) = dustpan_release(1.1, 0.8);
    assert!(!twisted.upright, "{event}");
    let (unturned, event) = dustpan_release(1.1, 0.0);
    assert!(!unturned.upright, "{event}");
    assert!(event.contains("fell"), "{event}");
}

#[test]
fn grasps_fail_out_of_reach_or_where_nothing_is() {
    let mut w = world(SceneKind::Chair, TablePlacement::Corner, 1);
    w.set_robot_pose(0, Pose2::new(1.0, 1.0, 0.0)).unwrap();
    w.set_object_pose("chair", Pose2::new(4.0, 3.0, 0.0))
        .unwrap();
    let far = w.grasp(0, GraspHint::Point([3.78, 3.0, 0.8])).unwrap();
    match far {
        GraspOutcome::Failed(reason) => assert!(reason.contains("out of reach"), "{reason}"),
        other => panic!("{other:?}"),
    }
    let nothing = w.grasp(0, GraspHint::Point([1.8, 1.0, 0.5])).unwrap();
    match nothing {
        GraspOutcome::Failed(reason) => assert!(reason.contains("no graspable part"), "{reason}"),
        other => panic!("{other:?}"),
    }
    assert!(w.observe(0).holding.is_none());
}

#[test]
fn robots_never_enter_the_railings() {
    let mut w = world(SceneKind::Sweep, TablePlacement::None, 2);
    w.set_robot_pose(0, Pose2::new(1.0, 1.0, -2.0)).unwrap();
    let margin = w.config().railing_margin_m;
    let max = w.config().max_speed_mps * w.config().control_dt_s;
    let mut clipped = 0;
    for k in 0..40 {
        let hand = hand_of(&w, 0);
        let yaw = if k % 10 == 0 { 0.4 } else { 0.0 };
        if step(&mut w, 0, max, max * 0.5, yaw, hand) < 1.0 {
            clipped += 1;
        }
        for [x, y] in footprint_corners(w.robot_pose(0)) {
            let clearance = x.min(6.0 - x).min(y).min(5.0 - y);
            assert!(
                clearance > margin - 0.01,
                "step {k}: a corner is {clearance:.3} m from the railing"
            );
        }
    }
    assert!(clipped > 0, "the robot was driven into the railing");
    assert_eq!(w.observe(0).clipped_commands, clipped);
    assert!(w.observe(0).clipped_steps > 0);
}

#[test]
fn the_same_seed_and_commands_give_the_same_world() {
    let run = |seed: u64| {
        let cfg = BridgeConfig {
            scene: SceneKind::Sweep,
            mode: StepMode::Lockstep,
            seed,
            noise: robot_bridge::config::NoiseConfig {
                depth_noise_m: 0.01,
                ..Default::default()
            },
            ..BridgeConfig::default()
        };
        let mut w = World::new(cfg, &entries(2));
        let hand = HandPose {
            x: 0.8,
            y: 0.1,
            z: 0.3,
            yaw: 0.2,
        };
        for k in 0..10 {
            step(&mut w, 0, 0.2, 0.05 * (k as f64).sin(), 0.1, hand);
            step(&mut w, 1, -0.1, 0.0, -0.2, HandPose::default());
        }
        let cam = Camera::third_person(48);
        let frame = render(
            &cam,
            &w.draw_boxes(&[]),
            Lighting::at(w.time_s(), 0.0, 600.0),
            0.01,
            seed,
            Culling::Aabb,
        );
        (w.ground_truth(), w.robot_pose(0), w.robot_pose(1), frame)
    };
    let a = run(7);
    let b = run(7);
    assert_eq!(a.0, b.0);
    assert_eq!((a.1, a.2), (b.1, b.2));
    assert_eq!(a.3, b.3);
    let c = run(8);
    assert_ne!(a.0, c.0, "another seed places the bag elsewhere");
}

#[test]
fn depth_back_projects_to_the_true_point() {
    let w = world(SceneKind::Chair, TablePlacement::Middle, 1);
    for px in [64, 128] {
        let cam = Camera::third_person(px);
        let frame = render(
            &cam,
            &w.draw_boxes(&[]),
            Lighting::at(0.0, 0.0, 600.0),
            0.0,
            0,
            Culling::Aabb,
        );
        // A floor point: project it, back-project the pixel it falls in,
        // and compare with where that pixel's ray meets the floor.
        let (u, v, _) = cam.project([1.0, 4.0, 0.0]);
        let (u, v) = (u.floor() + 0.5, v.floor() + 0.5);
        let k = v as usize * px as usize + u as usize;
        let p = cam.back_project(u, v, frame.depth_m[k] as f64);
        assert!(p.z.abs() < 0.01, "floor point at height {:.4}", p.z);
        assert!((p.x - 1.0).abs() < 0.1 && (p.y - 4.0).abs() < 0.1);
        // The table top's centre (z = 0.765).
        let (u, v, _) = cam.project([3.0, 2.5, 0.765]);
        let (u, v) = (u.floor() + 0.5, v.floor() + 0.5);
        let k = v as usize * px as usize + u as usize;
        assert_eq!(frame.tags[k], Some(Tag::Table));
        let p = cam.back_project(u, v, frame.depth_m[k] as f64);
        assert!((p.z - 0.765).abs() < 0.01, "table top at height {:.4}", p.z);
        // A point exactly at a pixel centre on the table top: the pixel's
        // ray meets the top plane at a known point.
        let ray_hit = {
            let near = cam.back_project(u, v, 1.0);
            let eye = cam.pose.translation.vector;
            let d = near.coords - eye;
            let t = (0.765 - eye.z) / d.z;
            eye + d * t
        };
        assert!((p.coords - ray_hit).norm() < 0.01, "{p:?} vs {ray_hit:?}");
    }
}

#[test]
fn lighting_changes_over_time_and_clutter_stays_outside_the_pen() {
    let cfg = BridgeConfig {
        scene: SceneKind::Chair,
        mode: StepMode::Lockstep,
        noise: robot_bridge::config::NoiseConfig {
            clutter: true,
            lighting_amplitude: 0.6,
            lighting_period_s: 100.0,
            ..Default::default()
        },
        ..BridgeConfig::default()
    };
    let w = World::new(cfg, &entries(1));
    let cam = Camera::third_person(96);
    let boxes = w.draw_boxes(&[]);
    let bright = render(
        &cam,
        &boxes,
        Lighting::at(0.0, 0.6, 100.0),
        0.0,
        0,
        Culling::Aabb,
    );
    let dark = render(
        &cam,
        &boxes,
        Lighting::at(50.0, 0.6, 100.0),
        0.0,
        0,
        Culling::Aabb,
    );
    let mean = |f: &robot_bridge::render::RgbdFrame| {
        f.rgb.iter().map(|&b| b as f64).sum::<f64>() / f.rgb.len() as f64
    };
    assert!(
        mean(&dark) < 0.7 * mean(&bright),
        "{} vs {}",
        mean(&dark),
        mean(&bright)
    );
    let mut clutter = 0;
    for (k, tag) in bright.tags.iter().enumerate() {
        if *tag == Some(Tag::Clutter) {
            clutter += 1;
            let (u, v) = ((k % 96) as f64 + 0.5, (k / 96) as f64 + 0.5);
            let p = cam.back_project(u, v, bright.depth_m[k] as f64);
            let inside = (0.0..=6.0).contains(&p.x) && (0.0..=5.0).contains(&p.y);
            assert!(!inside, "clutter seen inside the pen at {p:?}");
        }
    }
    assert!(clutter > 10, "the clutter is in view ({clutter} pixels)");
    // A goal image draws the chair elsewhere without moving it.
    let before = w.object_truth("chair").unwrap();
    let goal = w.draw_boxes(&[(ObjectId::Chair, Pose2::new(4.0, 3.0, 0.0))]);
    assert_ne!(goal, boxes);
    assert_eq!(w.object_truth("chair").unwrap(), before);
}

#[test]
fn the_culled_renderers_draw_what_the_naive_one_draws() {
    // Every scene, the fixed cameras and each robot's (which stand close
    // to boxes, some reaching behind the camera), at sizes that are and
    // are not multiples of the screen tiles.
    for (scene, table, seed) in [
        (SceneKind::Sweep, TablePlacement::None, 2),
        (SceneKind::Chair, TablePlacement::Corner, 5),
        (SceneKind::Chair, TablePlacement::Middle, 7),
        (SceneKind::Dustpan, TablePlacement::None, 3),
    ] {
        let w = world(scene, table, seed);
        let boxes = w.draw_boxes(&[]);
        let mut cams = vec![
            Camera::third_person(64),
            Camera::third_person(100),
            Camera::overhead(48),
        ];
        for i in 0..w.robot_names().len() {
            for (k, m) in BodyCamera::ALL.iter().enumerate() {
                let px = if k % 2 == 0 { 64 } else { 40 };
                cams.push(Camera::body(*m, m.name(), px, w.robot_pose(i)));
            }
        }
        for cam in cams {
            let draw = |culling| render(&cam, &boxes, Lighting::at(0.0, 0.0, 1.0), 0.0, 0, culling);
            let naive = draw(Culling::None);
            assert_eq!(draw(Culling::Aabb), naive, "{scene:?} {}", cam.name);
            assert_eq!(draw(Culling::Screen), naive, "{scene:?} {}", cam.name);
        }
    }
}

#[test]
fn a_bag_the_sweeper_hides_from_the_fixed_camera_is_seen_by_a_flank_camera() {
    // Where a sweeping episode lost the bag (truth from its record): the
    // bag 0.7 m to the left of the sweeper, which stands between it and
    // the fixed camera south of the pen; the front pair looks past it.
    let mut w = world(SceneKind::Sweep, TablePlacement::None, 2);
    let body = Pose2::new(1.62, 3.42, 0.2);
    w.set_robot_pose(0, body).unwrap();
    w.set_object_pose("bag", Pose2::new(1.83, 4.17, -2.09))
        .unwrap();
    let boxes = w.draw_boxes(&[]);
    let bag_pixels = |cam: &Camera| {
        let frame = render(
            cam,
            &boxes,
            Lighting::at(0.0, 0.0, 1.0),
            0.0,
            0,
            Culling::Screen,
        );
        let bag = Some(Tag::Object(ObjectId::Bag));
        frame.tags.iter().filter(|t| **t == bag).count()
    };
    assert_eq!(bag_pixels(&Camera::third_person(256)), 0);
    for mount in &BodyCamera::ALL[..2] {
        let cam = Camera::body(*mount, mount.name(), 64, body);
        assert_eq!(bag_pixels(&cam), 0, "{}", mount.name());
    }
    let left = Camera::body(BodyCamera::Left, "left", 64, body);
    assert!(bag_pixels(&left) > 20, "{}", bag_pixels(&left));
}
