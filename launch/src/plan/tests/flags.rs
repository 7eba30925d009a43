//! Each flag reaches the processes that take it, and only those.

use super::*;

#[test]
fn samples_end_the_run_and_reach_the_learner_alone() {
    let p = plan_of(&["--samples", "80"]);
    assert_eq!(p.stop.samples, Some(80));
    // The learner tells the actors the budget in its progress.
    assert_eq!(value_of(&p, "learner", "--samples").as_deref(), Some("80"));
    for s in p.processes.iter().filter(|s| s.name != "learner") {
        assert!(!line(&p, &s.name).contains(&"80".to_owned()), "{}", s.name);
    }
}

#[test]
fn recording_reaches_the_learning_robot_alone_and_eval_can_turn_it_off() {
    let p = plan_of(&["--record-every", "5"]);
    assert_eq!(
        value_of(&p, "actor-spot-1", "--record-every").as_deref(),
        Some("5")
    );
    for name in ["actor-spot-2", "learner", "robot-bridge", "reward-server"] {
        assert_eq!(value_of(&p, name, "--record-every"), None, "{name}");
    }
    assert_eq!(
        value_of(&plan_of(&[]), "actor-spot-1", "--record-every"),
        None
    );
    let eval = ["--eval-episodes", "3", "--mode", "only-prior"];
    let on = line(&plan_of(&eval), "actor-spot-1");
    assert!(!on.contains(&"--no-record".to_owned()), "{on:?}");
    let off = line(
        &plan_of(&[&eval[..], &["--no-record"]].concat()),
        "actor-spot-1",
    );
    assert!(
        off.contains(&"--no-record".to_owned()) && off.contains(&"--no-videos".to_owned()),
        "{off:?}"
    );
}

#[test]
fn the_seed_reaches_the_playpen_the_learner_and_the_actors() {
    let p = plan_of(&["--seed", "42"]);
    for name in ["robot-bridge", "learner", "actor-spot-1", "actor-spot-2"] {
        assert_eq!(
            value_of(&p, name, "--seed").as_deref(),
            Some("42"),
            "{name}"
        );
    }
    assert_eq!(value_of(&p, "reward-server", "--seed"), None);
    assert_eq!(line(&p, "robot-bridge")[7..], ["--seed", "42"]);
}

/// The learner and both actors are told `--profile PROFILE`.
fn learner_and_actors_get_profile(p: &Plan, profile: &str) {
    for name in ["learner", "actor-spot-1", "actor-spot-2"] {
        assert_eq!(
            value_of(p, name, "--profile").as_deref(),
            Some(profile),
            "{name}"
        );
    }
}

#[test]
fn a_gpu_trains_the_learner_on_it_with_pixels_by_default() {
    let p = plan_of(&["--gpu", "1"]);
    let l = line(&p, "learner");
    assert_eq!(value_of(&p, "learner", "--gpu").as_deref(), Some("1"));
    assert!(!l.contains(&"--cpu".to_owned()), "{l:?}");
    assert_eq!(p.profile, Profile::Pixels);
    learner_and_actors_get_profile(&p, "pixels");
    for name in ["robot-bridge", "reward-server", "actor-spot-1"] {
        assert_eq!(value_of(&p, name, "--gpu"), None, "{name}");
        assert_eq!(
            value_of(&p, name, "--profile").is_some(),
            name.starts_with("actor")
        );
    }
}

#[test]
fn an_explicit_profile_wins_over_the_device_default() {
    let p = plan_of(&["--gpu", "0", "--profile", "state"]);
    assert_eq!(p.profile, Profile::State);
    assert_eq!(
        value_of(&p, "learner", "--profile").as_deref(),
        Some("state")
    );
    let p = plan_of(&["--profile", "pixels"]);
    assert_eq!(
        value_of(&p, "actor-spot-2", "--profile").as_deref(),
        Some("pixels")
    );
    assert!(line(&p, "learner").contains(&"--cpu".to_owned()));
    // The ablation without the object reaches the learner and every actor.
    let p = plan_of(&["--profile", "proprio"]);
    assert_eq!(p.profile, Profile::Proprio);
    learner_and_actors_get_profile(&p, "proprio");
}

#[test]
fn the_mode_reaches_the_actors_spelled_as_given() {
    for mode in ["ours", "only-rl", "only-prior", "offline-rl"] {
        let p = plan_of(&["--mode", mode]);
        for name in ["actor-spot-1", "actor-spot-2"] {
            assert_eq!(
                value_of(&p, name, "--mode").as_deref(),
                Some(mode),
                "{name}"
            );
        }
        assert_eq!(value_of(&p, "learner", "--mode"), None);
    }
}

#[test]
fn the_spot_emulator_puts_the_spot_path_between_the_actors_and_the_playpen() {
    let p = plan_of(&["--spot-emulator", "--seed", "5"]);
    assert_eq!(
        names(&p),
        [
            "spot-emulator",
            "robot-bridge",
            "reward-server",
            "learner",
            "actor-spot-1",
            "actor-spot-2"
        ]
    );
    let emulator = line(&p, "spot-emulator");
    assert_eq!(emulator[0], "spot-emulator");
    assert_eq!(
        value_of(&p, "spot-emulator", "--dir").as_deref(),
        Some("runs/r/spot-emulator")
    );
    assert_eq!(
        value_of(&p, "spot-emulator", "--seed").as_deref(),
        Some("5")
    );
    // The bridge drives the emulator's Spots, on the map's calibration the
    // emulator was given, and is the actors' bridge.
    let bridge = line(&p, "robot-bridge");
    assert_eq!(bridge[..3], ["spot", "--emulator", "runs/r/spot-emulator"]);
    assert_eq!(value_of(&p, "robot-bridge", "--seed"), None);
    for name in ["spot-emulator", "robot-bridge"] {
        assert_eq!(
            value_of(&p, name, "--playpen-in-map").as_deref(),
            Some(crate::plan::EMULATED_PLAYPEN_IN_MAP),
            "{name}"
        );
    }
    let actor = &p.processes[names(&p).iter().position(|n| *n == "actor-spot-1").unwrap()];
    assert!(
        actor
            .args
            .contains(&Arg::AddressOf("robot-bridge".to_owned()))
    );
    // The emulator stops last: the bridge sits its robots down first.
    assert_eq!(p.stop_order.last(), Some(&0));
    for other in ["--synthetic", "--clock=fast"] {
        assert!(
            Args::try_parse_from(["launch", "sweep", "--spot-emulator", other]).is_err(),
            "{other}: the Spot path is the playpen in real time"
        );
    }
}
