//! The command line: `launch TASK [--duration S] [--run-dir DIR] [--mode M]
//! [--gpu N] ...` as clap parses it, with typed `--mode` and `--profile`.
//!
//! The enums are launch's own: the actor's `RunMode` and shm-schemas'
//! `ObservationProfile` mean the same, but launch starts binaries and never
//! links them (the actor would bring libtorch), so it only checks the
//! spelling here and hands the children the very string it was given.

use std::fmt;
use std::path::PathBuf;

use clap::{Parser, ValueEnum};

/// Runs one task end to end on this host.
#[derive(Debug, Clone, Parser)]
#[command(
    name = "launch",
    version,
    after_help = "Examples:\n  launch sweep --duration 600\n  launch chair-tablecorner --samples 4000 --run-dir runs/chair\n  launch sweep --gpu 0\n  launch sweep --spot-emulator --duration 120"
)]
pub struct Args {
    /// Task name (deploy/tasks/<TASK>.toml) or a path to a task file.
    pub task: String,
    /// Stop after this many seconds (default: run until Ctrl-C).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Run folder (default: runs/<timestamp>-<task>).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Train on CUDA device N instead of the CPU.
    #[arg(long)]
    pub gpu: Option<usize>,
    /// Observation profile: state (vectors; the default on the CPU),
    /// pixels (the paper's image set plus vectors; the default with --gpu)
    /// or proprio (body, hand and goal only: an ablation without the
    /// object's estimated state).
    #[arg(long, value_parser = parse_profile)]
    pub profile: Option<Profile>,
    /// Folder holding the learner and actor binaries (default: this binary's folder).
    #[arg(long)]
    pub bin_dir: Option<PathBuf>,
    /// Which controllers act: ours, only-rl, only-prior, offline-rl
    /// (offline RL: the prior acts, the learner trains on that data alone).
    #[arg(long, default_value = "ours", value_parser = parse_mode)]
    pub mode: Mode,
    /// Stop once the learner has received this many transitions.
    #[arg(long)]
    pub samples: Option<u64>,
    /// Seed of the playpen, the learner and the actors (default: the task file's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Evaluate instead of training: the learning robot runs this many
    /// deterministic episodes from the opposite start (no learner, no
    /// resetting robot) and its success rate goes to DIR/eval-<robot>.json.
    #[arg(long)]
    pub eval_episodes: Option<u64>,
    /// Eval: the policy file to act with (a run's policy.safetensors).
    #[arg(long, requires = "eval_episodes")]
    pub weights: Option<PathBuf>,
    /// Record one training episode in N of the learning robot into
    /// RUN/recording-<robot>.rrd for the rerun viewer (0: none).
    #[arg(long, default_value_t = 0)]
    pub record_every: u64,
    /// Eval: no recording (RUN/eval-recording-<robot>.rrd) and no videos
    /// (RUN/videos/); both are made by default.
    #[arg(long, requires = "eval_episodes")]
    pub no_record: bool,
    /// Synthetic actors: no playpen and no reward server.
    #[arg(long)]
    pub synthetic: bool,
    /// How the playpen keeps time (default: the task file's `[bridge]
    /// mode`): fast (time moves when the robots need it, as fast as the
    /// CPU allows) or realtime (a clock at `speedup` times the wall's).
    #[arg(long, value_enum)]
    pub clock: Option<Clock>,
    /// The Spot path: the task's robots as emulated Spots on the playpen
    /// (`robot-bridge spot-emulator`, real time), driven through the Spot
    /// API by `robot-bridge spot`, which the actors talk to as to any
    /// bridge.
    #[arg(long, conflicts_with_all = ["synthetic", "clock"])]
    pub spot_emulator: bool,
}

/// How the playpen keeps time; the bridge's `--mode`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Clock {
    /// Time moves when a request needs it, as fast as the CPU allows.
    Fast,
    /// Real time times the task file's `speedup`.
    Realtime,
}

impl Clock {
    /// The spelling the bridge's `--mode` takes.
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Fast => "fast",
            Self::Realtime => "realtime",
        }
    }
}

/// Which controllers act (the paper's comparison); the actor's `--mode`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Mode {
    /// The prior and the learned policy together (the paper's method).
    Ours,
    /// The learned policy alone.
    OnlyRl,
    /// The prior alone; no policy acts.
    OnlyPrior,
    /// The prior acts and the learner trains on that data alone.
    OfflineRl,
}

impl Mode {
    /// The spelling the actor's `--mode` takes (and launch's).
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Ours => "ours",
            Self::OnlyRl => "only-rl",
            Self::OnlyPrior => "only-prior",
            Self::OfflineRl => "offline-rl",
        }
    }
}

/// What one step's observation holds; the learner's and actor's `--profile`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Profile {
    /// Vectors only (the CPU default).
    State,
    /// The paper's image set plus vectors (the default with `--gpu`).
    Pixels,
    /// Body, hand and goal, without the object's estimate nor images.
    Proprio,
}

impl Profile {
    /// The spelling the children's `--profile` takes (and launch's).
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::State => "state",
            Self::Pixels => "pixels",
            Self::Proprio => "proprio",
        }
    }
}

impl fmt::Display for Mode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl fmt::Display for Profile {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A `--mode` or `--profile` that names no known value.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ValueError {
    /// `--mode` is none of [`Mode`]'s spellings.
    #[error("--mode {0:?}: expected one of {expected}", expected = spellings::<Mode>())]
    Mode(String),
    /// `--profile` is none of [`Profile`]'s spellings.
    #[error("--profile {0:?}: expected one of {expected}", expected = spellings::<Profile>())]
    Profile(String),
}

/// Every spelling of a value enum, comma separated.
fn spellings<E: ValueEnum>() -> String {
    E::value_variants()
        .iter()
        .filter_map(|v| v.to_possible_value())
        .map(|v| v.get_name().to_owned())
        .collect::<Vec<_>>()
        .join(", ")
}

// Hand-written parsers on top of the derived spellings rather than clap's
// `value_enum`: clap's own refusal reads "invalid value 'rgbd' for
// '--profile <PROFILE>'", and scripts and the end-to-end tests look for the
// text launch has always printed (`--profile "rgbd": expected ...`), which
// clap now shows after its own words.

/// Parses `--mode`.
pub fn parse_mode(s: &str) -> Result<Mode, ValueError> {
    Mode::from_str(s, false).map_err(|_| ValueError::Mode(s.to_owned()))
}

/// Parses `--profile`.
pub fn parse_profile(s: &str) -> Result<Profile, ValueError> {
    Profile::from_str(s, false).map_err(|_| ValueError::Profile(s.to_owned()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_spelling_parses_and_is_passed_on_unchanged() {
        for m in Mode::value_variants() {
            let name = m.to_possible_value().unwrap().get_name().to_owned();
            assert_eq!(name, m.as_str());
            assert_eq!(parse_mode(&name), Ok(*m));
        }
        for p in Profile::value_variants() {
            let name = p.to_possible_value().unwrap().get_name().to_owned();
            assert_eq!(name, p.as_str());
            assert_eq!(parse_profile(&name), Ok(*p));
        }
        let names: Vec<_> = Mode::value_variants().iter().map(|m| m.as_str()).collect();
        assert_eq!(names, ["ours", "only-rl", "only-prior", "offline-rl"]);
    }

    #[test]
    fn a_bad_value_is_named_with_what_was_expected() {
        assert_eq!(
            parse_mode("only_rl").unwrap_err().to_string(),
            "--mode \"only_rl\": expected one of ours, only-rl, only-prior, offline-rl"
        );
        assert_eq!(
            parse_profile("rgbd").unwrap_err().to_string(),
            "--profile \"rgbd\": expected one of state, pixels, proprio"
        );
        // Case matters, as it did when these were plain strings.
        assert!(parse_mode("Ours").is_err());
        assert!(parse_profile("PIXELS").is_err());
    }

    #[test]
    fn clap_refuses_a_bad_value_naming_the_flag_and_the_value() {
        let e = Args::try_parse_from(["launch", "sweep", "--profile", "rgbd"]).unwrap_err();
        let text = e.to_string();
        assert!(text.contains("--profile \"rgbd\""), "{text}");
        assert_eq!(
            e.exit_code(),
            2,
            "the exit code launch always gave a refusal"
        );
        let e = Args::try_parse_from(["launch", "sweep", "--mode", "best"]).unwrap_err();
        assert!(e.to_string().contains("--mode \"best\""), "{e}");
    }

    #[test]
    fn defaults() {
        let a = Args::try_parse_from(["launch", "sweep"]).unwrap();
        assert_eq!(a.mode, Mode::Ours);
        assert_eq!(a.profile, None);
        assert!(!a.synthetic);
    }

    #[test]
    fn weights_need_eval_episodes() {
        let e = Args::try_parse_from(["launch", "sweep", "--weights", "p.safetensors"]);
        let text = e.unwrap_err().to_string();
        assert!(text.contains("--eval-episodes"), "{text}");
    }
}
