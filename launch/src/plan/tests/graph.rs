//! Which processes a run starts, in which order, with which command lines.

use super::*;

#[test]
fn the_sweep_task_runs_bridge_reward_learner_and_two_actors() {
    let p = plan_of(&[]);
    assert_eq!(
        names(&p),
        [
            "robot-bridge",
            "reward-server",
            "learner",
            "actor-spot-1",
            "actor-spot-2"
        ]
    );
    let binaries: Vec<_> = p.processes.iter().map(|s| s.binary).collect();
    assert_eq!(
        binaries,
        ["robot-bridge", "reward-server", "learner", "actor", "actor"]
    );
    let bridge = spec(&p, "robot-bridge");
    assert_eq!(
        bridge.args,
        t(&[
            "sim",
            "--config",
            "deploy/tasks/sweep.toml",
            "--listen",
            "127.0.0.1:0",
            "--token-file",
            "runs/r/tokens/robot-bridge.token",
        ])
    );
    let reward = spec(&p, "reward-server");
    assert_eq!(
        reward.args,
        t(&[
            "--config",
            "deploy/tasks/sweep.toml",
            "--listen",
            "127.0.0.1:0",
            "--token-file",
            "runs/r/tokens/reward-server.token",
        ])
    );
    for server in [bridge, reward] {
        assert_eq!(
            server.ready,
            Readiness::Listening {
                timeout: Duration::from_secs(30)
            }
        );
    }
    let learner = spec(&p, "learner");
    assert_eq!(
        learner.args,
        t(&[
            "--config",
            "deploy/tasks/sweep.toml",
            "--run-dir",
            "runs/r",
            "--run-id",
            "7-sweep-1",
            "--cpu",
            "--threads",
            "1",
            "--profile",
            "state",
        ])
    );
    assert_eq!(
        learner.ready,
        Readiness::Line {
            needle: "ready",
            timeout: Duration::from_secs(60)
        }
    );
    for (robot, role) in [("spot-1", "learn"), ("spot-2", "reset")] {
        let actor = spec(&p, &format!("actor-{robot}"));
        let mut want = t(&[
            "--config",
            "deploy/tasks/sweep.toml",
            "--robot",
            robot,
            "--role",
            role,
            "--run-id",
            "7-sweep-1",
            "--run-dir",
            "runs/r",
            "--bridge",
        ]);
        want.push(Arg::AddressOf("robot-bridge".to_owned()));
        want.push(Arg::Text("--reward".to_owned()));
        want.push(Arg::AddressOf("reward-server".to_owned()));
        want.extend(t(&[
            "--bridge-token-file",
            "runs/r/tokens/robot-bridge.token",
            "--reward-token-file",
            "runs/r/tokens/reward-server.token",
            "--mode",
            "ours",
            "--profile",
            "state",
        ]));
        assert_eq!(actor.args, want, "{robot}");
        assert_eq!(actor.ready, Readiness::Started);
    }
    assert!(p.processes.iter().all(|s| s.env.is_empty()));
    assert_eq!(p.profile, Profile::State);
    assert_eq!(
        p.stop,
        StopRule {
            duration: None,
            samples: None,
            when_exits: None
        }
    );
}

#[test]
fn actors_stop_first_and_servers_last() {
    let p = plan_of(&[]);
    let order: Vec<_> = p
        .stop_order
        .iter()
        .map(|&i| p.processes[i].name.as_str())
        .collect();
    assert_eq!(
        order,
        [
            "actor-spot-2",
            "actor-spot-1",
            "learner",
            "reward-server",
            "robot-bridge"
        ]
    );
}

#[test]
fn every_process_restarts_and_only_the_learner_resumes() {
    let p = plan_of(&[]);
    for s in &p.processes {
        assert_eq!(s.restart.max_restarts, MAX_RESTARTS, "{}", s.name);
        if s.name == "learner" {
            assert_eq!(
                s.restart.resume,
                Some(Resume {
                    flag: "--resume",
                    when_exists: Path::new("runs/r").join("journal.bin"),
                })
            );
        } else {
            assert_eq!(s.restart.resume, None, "{}", s.name);
        }
    }
}

#[test]
fn a_server_address_is_only_used_after_that_server_started() {
    for extra in [&[][..], &["--eval-episodes", "2", "--mode", "only-prior"]] {
        let p = plan_of(extra);
        for (i, s) in p.processes.iter().enumerate() {
            for a in &s.args {
                if let Arg::AddressOf(of) = a {
                    let at = p.processes.iter().position(|o| &o.name == of).unwrap();
                    assert!(at < i, "{} needs {of} first", s.name);
                    assert!(matches!(p.processes[at].ready, Readiness::Listening { .. }));
                }
            }
        }
    }
}

#[test]
fn synthetic_runs_no_bridge_and_no_reward_server() {
    let p = plan_of(&["--synthetic"]);
    assert_eq!(names(&p), ["learner", "actor-spot-1", "actor-spot-2"]);
    let l = line(&p, "actor-spot-1");
    assert!(l.contains(&"--synthetic".to_owned()), "{l:?}");
    for flag in ["--bridge", "--reward", "--mode"] {
        assert!(!l.contains(&flag.to_owned()), "{flag} in {l:?}");
    }
    assert_eq!(p.stop_order, [2, 1, 0]);
}

#[test]
fn eval_runs_bridge_reward_and_the_learning_robot_alone() {
    let p = plan_of(&[
        "--eval-episodes",
        "5",
        "--weights",
        "train/policy.safetensors",
    ]);
    assert_eq!(names(&p), ["robot-bridge", "reward-server", "actor-spot-1"]);
    let l = line(&p, "actor-spot-1");
    let tail = &l[l.len() - 5..];
    assert_eq!(
        tail,
        [
            "--eval",
            "--episodes",
            "5",
            "--weights",
            "train/policy.safetensors"
        ]
    );
    assert_eq!(
        value_of(&p, "actor-spot-1", "--mode").as_deref(),
        Some("ours")
    );
    assert_eq!(
        p.stop.when_exits,
        Some(2),
        "the run ends with the evaluation"
    );
}

#[test]
fn the_prior_is_evaluated_without_weights() {
    let p = plan_of(&["--eval-episodes", "3", "--mode", "only-prior"]);
    assert_eq!(names(&p), ["robot-bridge", "reward-server", "actor-spot-1"]);
    let l = line(&p, "actor-spot-1");
    assert!(!l.contains(&"--weights".to_owned()), "{l:?}");
    assert_eq!(
        value_of(&p, "actor-spot-1", "--mode").as_deref(),
        Some("only-prior")
    );
    assert_eq!(
        value_of(&p, "actor-spot-1", "--episodes").as_deref(),
        Some("3")
    );
}
