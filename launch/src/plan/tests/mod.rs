//! The plan of every flag combination launch accepts, and the refusal of
//! every one it does not, without starting a process: the helpers here,
//! the process graph in `graph`, each flag's reach in `flags`, the
//! refusals in `refusals`.

use std::path::Path;
use std::time::Duration;

use clap::Parser;
use shm_schemas::robots::{RobotEntry, Role};

use super::*;

/// The sweep task's robots: a learning robot and a resetting one.
fn sweep_robots() -> Vec<RobotEntry> {
    vec![
        RobotEntry {
            name: "spot-1".to_owned(),
            role: Role::Learn,
        },
        RobotEntry {
            name: "spot-2".to_owned(),
            role: Role::Reset,
        },
    ]
}

fn args(extra: &[&str]) -> Args {
    let mut all = vec!["launch", "sweep"];
    all.extend_from_slice(extra);
    Args::try_parse_from(all).unwrap()
}

/// Plans `launch sweep EXTRA...` with the weights file (if any) present.
fn try_plan(extra: &[&str], weights_found: bool) -> Result<Plan, PlanError> {
    let robots = sweep_robots();
    let facts = Facts {
        config: "deploy/tasks/sweep.toml",
        robots: &robots,
        run_dir: Path::new("runs/r"),
        run_id: "7-sweep-1",
        weights_found,
        cores: 2,
    };
    plan(&args(extra), &facts)
}

fn plan_of(extra: &[&str]) -> Plan {
    try_plan(extra, true).unwrap()
}

fn refusal(extra: &[&str], weights_found: bool) -> String {
    try_plan(extra, weights_found).unwrap_err().to_string()
}

fn t(items: &[&str]) -> Vec<Arg> {
    items.iter().map(|s| Arg::Text((*s).to_owned())).collect()
}

fn names(p: &Plan) -> Vec<&str> {
    p.processes.iter().map(|s| s.name.as_str()).collect()
}

fn spec<'p>(p: &'p Plan, name: &str) -> &'p ProcessSpec {
    p.processes.iter().find(|s| s.name == name).unwrap()
}

/// A process's command line with each address shown as `<ADDR of NAME>`.
fn line(p: &Plan, name: &str) -> Vec<String> {
    spec(p, name)
        .args
        .iter()
        .map(|a| match a {
            Arg::Text(s) => s.clone(),
            Arg::AddressOf(of) => format!("<ADDR of {of}>"),
        })
        .collect()
}

/// The value after `flag` on a process's command line.
fn value_of(p: &Plan, name: &str, flag: &str) -> Option<String> {
    let l = line(p, name);
    l.iter().position(|a| a == flag).map(|i| l[i + 1].clone())
}

mod flags;
mod graph;
mod refusals;

#[test]
fn the_cpu_learner_leaves_a_core_to_the_playpen() {
    assert_eq!(
        value_of(&plan_of(&[]), "learner", "--threads").as_deref(),
        Some("1")
    );
    // On a GPU, or beside synthetic actors (no playpen), libtorch chooses.
    assert_eq!(
        value_of(&plan_of(&["--gpu", "0"]), "learner", "--threads"),
        None
    );
    assert_eq!(
        value_of(&plan_of(&["--synthetic"]), "learner", "--threads"),
        None
    );
}

#[test]
fn the_clock_reaches_the_bridge_only() {
    let p = plan_of(&["--clock", "realtime"]);
    assert_eq!(
        value_of(&p, "robot-bridge", "--mode").as_deref(),
        Some("realtime")
    );
    assert_eq!(value_of(&plan_of(&[]), "robot-bridge", "--mode"), None);
    assert_eq!(value_of(&p, "learner", "--mode"), None);
}
