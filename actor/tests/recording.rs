//! A short rerun recording written by the actor's recorder and read back
//! with the rerun crate's own decoder: every entity a step logs is there,
//! on the `sample` and `sim_time` timelines, with the archetype it was
//! logged as; the map is static.

use actor::episode::links::Looked;
use actor::planning::{CollisionMap, Obstacle};
use actor::recording::{Recorder, StepFrame, entity, read_contents};
use nalgebra::{Isometry2, Vector2};
use parry2d::shape::Cuboid;
use protocol::pb::common as cpb;
use protocol::pb::reward as rpb;

fn frame(camera: &str, w: u32, h: u32, t: f64) -> cpb::RgbdImage {
    cpb::RgbdImage {
        camera: camera.into(),
        width: w,
        height: h,
        rgb: vec![90; (w * h * 3) as usize],
        depth_m: (0..w * h)
            .flat_map(|i| (1.0 + i as f32 * 1e-3).to_le_bytes())
            .collect(),
        sim_time_s: t,
        ..Default::default()
    }
}

fn detection(camera: &str, b: (u32, u32, u32, u32), why: &str) -> rpb::Detection {
    let (x0, y0, x1, y1) = b;
    rpb::Detection {
        camera: camera.into(),
        r#box: Some(rpb::Box { x0, y0, x1, y1 }),
        score: 0.9,
        rejected_because: why.into(),
        mask: vec![1; ((x1 - x0) * (y1 - y0)) as usize],
        ..Default::default()
    }
}

fn looked(t: f64, detected: bool) -> Looked {
    let reply = rpb::EvaluateReply {
        state: detected.then_some(rpb::ObjectState {
            x: 2.0,
            y: 1.5,
            yaw: 0.3,
            part_height_m: 0.4,
        }),
        reward: detected.then_some(1.5),
        accepted: if detected {
            vec![detection("third_person", (4, 4, 12, 10), "")]
        } else {
            Vec::new()
        },
        rejected: vec![detection("third_person", (20, 2, 26, 8), "outside the pen")],
        terms: [("-x", -0.5), ("e^-x", 0.6)]
            .iter()
            .map(|&(n, v)| rpb::RewardTerm {
                name: n.into(),
                value: v,
            })
            .collect(),
        ..Default::default()
    };
    Looked {
        frames: vec![
            frame("third_person", 32, 24, t),
            frame("front_left", 16, 12, t),
        ],
        reply,
    }
}

#[test]
fn a_recording_reads_back_with_every_entity_a_step_logs() {
    let dir = std::env::temp_dir().join(format!("recording-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("recording-spot-1.rrd");
    let mut rec = Recorder::create(&path, "run", "spot-1", 2).unwrap();
    let map = CollisionMap::pen(Vector2::new(6.0, 4.0), Vector2::new(0.55, 0.25), 0.1)
        .with_obstacle(Obstacle {
            obstacle_in_world: Isometry2::new(Vector2::new(3.0, 2.0), 0.5),
            shape: Cuboid::new(Vector2::new(0.7, 0.4)),
        });
    rec.map(&map);
    let truth = runfiles::record::Truth {
        object: [2.1, 1.4, 0.2],
        robots: vec![
            ("spot-1".into(), [1.0, 1.0, 0.0]),
            ("spot-2".into(), [5.0, 3.0, 3.1]),
        ],
    };
    assert!(rec.records(0) && !rec.records(1) && rec.records(2));
    for (step, detected) in [(0, true), (1, false)] {
        let l = looked(0.5 * f64::from(step + 1), detected);
        rec.step(&StepFrame {
            episode: 0,
            step,
            looked: Some(&l),
            goal: [4.0, 3.0, 1.0],
            truth: Some(&truth),
            robot: ("spot-1", [1.0, 1.0, 0.0]),
            action: &[0.1, -0.2, 0.3],
            prior: &[0.1, -0.2, 0.3],
            policy: &[0.0, 0.5, -0.5],
            controller: "prior",
            clipped: step == 1,
        });
    }
    rec.end(0, "TimeLimit", false);
    // Episode 1 is not recorded.
    rec.skip();
    rec.skip();
    drop(rec);

    let contents = read_contents(&path).unwrap();
    let has = |path: &str, archetype: &str| {
        let e = contents
            .get(path)
            .unwrap_or_else(|| panic!("no {path} in {:?}", contents.keys().collect::<Vec<_>>()));
        assert!(
            e.components.iter().any(|c| c.starts_with(archetype)),
            "{path}: {:?}, not {archetype}",
            e.components
        );
        e
    };
    for cam in ["third_person", "front_left"] {
        let rgb = has(&format!("/cameras/{cam}/rgb"), "Image:");
        assert_eq!(rgb.rows, 2, "{cam}");
        assert!(rgb.timelines.contains("sample") && rgb.timelines.contains("sim_time"));
        has(&format!("/cameras/{cam}/depth"), "DepthImage:");
    }
    let boxes = has("/cameras/third_person/rgb/detections", "Boxes2D:");
    assert!(
        boxes.components.iter().any(|c| c == "Boxes2D:labels"),
        "{boxes:?}"
    );
    has("/cameras/third_person/rgb/masks", "SegmentationImage:");
    has("/cameras", "AnnotationContext:");
    for static_entity in ["/map/pen", "/map/collision"] {
        let e = has(static_entity, "LineStrips2D:");
        assert!(e.timelines.is_empty(), "{static_entity} is static: {e:?}");
    }
    for pose in [
        "/map/robots/spot-1",
        "/map/robots/spot-2",
        "/map/object/goal",
        "/map/object/estimate",
        "/map/object/truth",
    ] {
        has(pose, "Arrows2D:");
    }
    // The second step saw nothing: its estimate is cleared, and it is said.
    assert_eq!(contents["/map/object/estimate"].rows, 2);
    assert_eq!(has("/reward/total", "Scalars:").rows, 1);
    has(
        &entity(&["reward", "terms", "e^-x"]).to_string(),
        "Scalars:",
    );
    for kind in ["executed", "prior", "policy"] {
        for i in 0..3 {
            has(&format!("/action/{kind}/{i}"), "Scalars:");
        }
    }
    has("/controller", "TextLog:");
    assert_eq!(has("/safety/clipped", "Scalars:").rows, 2);
    // The episode's start and end, the lost detection, the clip.
    assert_eq!(has("/log", "TextLog:").rows, 4);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_recording_that_cannot_be_made_names_its_path_and_a_bad_rate_its_value() {
    let dir = std::env::temp_dir().join(format!("recording-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // A folder where the file should be: the recording cannot be created.
    let path = dir.join("recording-spot-1.rrd");
    std::fs::create_dir_all(&path).unwrap();
    let e = Recorder::create(&path, "run", "spot-1", 1)
        .unwrap_err()
        .to_string();
    assert!(e.contains(&path.display().to_string()), "{e}");
    let e = Recorder::create(&dir.join("r.rrd"), "run", "spot-1", 0)
        .unwrap_err()
        .to_string();
    assert!(e.contains("every 0 episodes"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}
