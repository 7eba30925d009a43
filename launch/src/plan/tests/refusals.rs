//! Every command line launch refuses, named by its flag and value.

use super::*;

#[test]
fn a_policy_mode_is_not_evaluated_without_weights() {
    for mode in ["ours", "only-rl", "offline-rl"] {
        let why = refusal(&["--eval-episodes", "2", "--mode", mode], true);
        assert_eq!(
            why,
            format!(
                "--mode {mode} evaluates a policy: say which with --weights FILE (a run's \
                 policy.safetensors)"
            )
        );
    }
}

#[test]
fn every_other_bad_combination_is_refused_naming_the_flag() {
    assert_eq!(
        refusal(&["--eval-episodes", "0", "--mode", "only-prior"], true),
        "--eval-episodes 0: must be positive"
    );
    assert_eq!(
        refusal(
            &[
                "--eval-episodes",
                "2",
                "--synthetic",
                "--mode",
                "only-prior"
            ],
            true
        ),
        "--eval-episodes needs the playpen, not --synthetic"
    );
    assert_eq!(
        refusal(
            &[
                "--eval-episodes",
                "2",
                "--weights",
                "/nonexistent/p.safetensors"
            ],
            false
        ),
        "--weights /nonexistent/p.safetensors: no such file"
    );
    assert_eq!(
        refusal(
            &[
                "--eval-episodes",
                "2",
                "--weights",
                "p.safetensors",
                "--mode",
                "only-prior"
            ],
            true
        ),
        "--weights with --mode only-prior: the prior alone acts, without a policy"
    );
    assert_eq!(
        refusal(&["--duration", "0"], true),
        "--duration 0: must be a positive number of seconds"
    );
}

#[test]
fn with_several_faults_the_first_check_names_the_refusal() {
    // A missing file is named before the mode it does not fit.
    assert_eq!(
        try_plan(
            &[
                "--eval-episodes",
                "2",
                "--weights",
                "w",
                "--mode",
                "only-prior"
            ],
            false
        ),
        Err(PlanError::NoWeightsFile("w".into()))
    );
    assert_eq!(
        try_plan(&["--eval-episodes", "0", "--synthetic"], true),
        Err(PlanError::NoEvalEpisodes)
    );
}

#[test]
fn duration_must_be_positive_and_finite() {
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let e = check_duration(Some(bad)).unwrap_err();
        assert!(
            e.to_string().starts_with(&format!("--duration {bad}:")),
            "{e}"
        );
    }
    assert_eq!(check_duration(None), Ok(None));
    assert_eq!(
        check_duration(Some(1.5)),
        Ok(Some(Duration::from_millis(1500)))
    );
    assert_eq!(
        plan_of(&["--duration", "6"]).stop.duration,
        Some(Duration::from_secs(6))
    );
}

#[test]
fn bad_values_and_lone_weights_are_refused_by_the_command_line() {
    for (flag, value) in [("--mode", "best"), ("--profile", "rgbd")] {
        let e = Args::try_parse_from(["launch", "sweep", flag, value]).unwrap_err();
        let text = e.to_string();
        assert!(text.contains(&format!("{flag} \"{value}\"")), "{text}");
    }
    let e = Args::try_parse_from(["launch", "sweep", "--gpu", "one"]).unwrap_err();
    assert!(e.to_string().contains("one"), "{e}");
    assert!(Args::try_parse_from(["launch", "sweep", "--weights", "w"]).is_err());
    assert!(Args::try_parse_from(["launch", "sweep", "--eval-episodes", "-1"]).is_err());
}

#[test]
fn a_task_is_a_name_under_deploy_tasks_or_a_toml_path() {
    assert_eq!(task_file("sweep"), Path::new("deploy/tasks/sweep.toml"));
    assert_eq!(task_file("/tmp/x/my.toml"), Path::new("/tmp/x/my.toml"));
    assert_eq!(task_file("my.toml"), Path::new("my.toml"));
    assert_eq!(
        task_file("dir/sweep"),
        Path::new("deploy/tasks/dir/sweep.toml")
    );
}
