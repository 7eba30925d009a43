//! One episode's record, as the actor writes it to `episodes-<robot>.jsonl`
//! (one JSON object a line) and `diagnose` reads it back: which controller
//! acted at each step, the object's distance and yaw error to its goal
//! after each step, the rewards, how often the policy's action saturated,
//! how the episode ended and how the learner's TD target treats that end.

use serde::{Deserialize, Serialize};

/// How an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EndReason {
    /// A step met the success condition (early stop) or the episode's end
    /// was judged a success.
    Success,
    /// It ran to the horizon without success.
    TimeLimit,
    /// It stopped early without success (a dustpan released too soon).
    EarlyStop,
    /// The object was not detected: no reward could be had; cut short.
    LostDetection,
    /// The object could not be found or grasped: no step was taken.
    Skipped,
    /// The run stopped during the episode (its sample budget was reached,
    /// or a signal came): the steps it took, and nothing after them.
    Stopped,
}

impl EndReason {
    /// Every reason, in the order `diagnose` reports them.
    pub const ALL: [Self; 6] = [
        Self::Success,
        Self::TimeLimit,
        Self::EarlyStop,
        Self::LostDetection,
        Self::Skipped,
        Self::Stopped,
    ];

    /// The reason as the records spell it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Success => "success",
            Self::TimeLimit => "time_limit",
            Self::EarlyStop => "early_stop",
            Self::LostDetection => "lost_detection",
            Self::Skipped => "skipped",
            Self::Stopped => "stopped",
        }
    }
}

/// How the learner's TD target treats an episode's last transition.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TdEnd {
    /// Terminal: no bootstrap (mask 0).
    Terminal,
    /// Truncated: the target bootstraps from the next state.
    Bootstrap,
    /// Nothing was sent (evaluation, or no step).
    None,
}

/// The controller name of a step the prior took alone.
pub const PRIOR: &str = "prior";

/// One episode's record (a field a writer did not know reads as its
/// default).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct EpisodeRecord {
    /// The actor's episode number (a skipped attempt keeps the number).
    pub episode: u64,
    /// The goal `[x, y, yaw]`.
    pub goal: [f64; 3],
    /// Per step: `prior`, `policy` or `residual`.
    pub controllers: Vec<String>,
    /// Per step: the object's distance to the goal after the step, metres.
    pub distance_m: Vec<f64>,
    /// Per step: the object's yaw error to the goal after the step, radians.
    pub yaw_error_rad: Vec<f64>,
    /// Per step: the reward.
    pub rewards: Vec<f64>,
    /// The object's estimated state `[x, y, yaw]` when the episode began
    /// (its start; `None` for a skipped attempt).
    pub start: Option<[f64; 3]>,
    /// The robot's body pose `[x, y, yaw]` when the episode began.
    pub robot_start: Option<[f64; 3]>,
    /// Per step: the action that drove it, in the policy's scale (the
    /// prior's, the policy's or their sum, before the safety layer).
    pub actions: Vec<Vec<f32>>,
    /// Policy action components at |a| >= 0.99, over the steps the policy
    /// took part in.
    pub saturated: u32,
    /// Policy action components over those steps.
    pub policy_components: u32,
    /// The policy version that acted last (0: none).
    pub policy_version: u64,
    /// Grasp attempts that failed before the episode (or before it was
    /// skipped).
    pub grasp_failures: u64,
    /// How it ended.
    pub end: Option<EndReason>,
    /// How the learner treats that end.
    pub td_end: Option<TdEnd>,
    /// Whether it counts as a success.
    pub success: bool,
    /// A lost detection: why the reward server refused what it saw
    /// (`camera: reason`; empty: it detected nothing at all).
    pub lost_because: Vec<String>,
    /// A lost detection or a skipped episode in the playpen: where the
    /// object and the robots truly were at that step, or when the last
    /// grasp failed (`WorldService.GroundTruth`; never a source of
    /// reward). `None` on a real robot or when nothing was lost.
    pub lost_truth: Option<Truth>,
}

/// The playpen's true poses at one moment, `[x, y, yaw]` each.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Truth {
    /// The task's object.
    pub object: [f64; 3],
    /// Each robot by name.
    pub robots: Vec<(String, [f64; 3])>,
}

impl EpisodeRecord {
    /// Steps the policy took part in (alone or as a residual).
    pub fn policy_steps(&self) -> usize {
        self.controllers.iter().filter(|c| *c != PRIOR).count()
    }

    /// Adds one step: who acted, the action that drove it, the policy's
    /// own action (its saturation is counted when the policy took part),
    /// the object's pose after the step and the reward.
    pub fn step(
        &mut self,
        controller: &str,
        action: &[f32],
        policy_action: &[f32],
        object: [f64; 3],
        reward: f64,
    ) {
        self.controllers.push(controller.to_owned());
        self.actions.push(action.to_vec());
        let [gx, gy, gyaw] = self.goal;
        self.distance_m
            .push(((object[0] - gx).powi(2) + (object[1] - gy).powi(2)).sqrt());
        let d = (object[2] - gyaw).rem_euclid(std::f64::consts::TAU);
        self.yaw_error_rad.push(d.min(std::f64::consts::TAU - d));
        self.rewards.push(reward);
        if controller != PRIOR {
            self.policy_components += policy_action.len() as u32;
            self.saturated += policy_action.iter().filter(|a| a.abs() >= 0.99).count() as u32;
        }
    }
}

/// The episodes that took a step (a skipped one took none).
pub fn stepped(records: &[EpisodeRecord]) -> Vec<&EpisodeRecord> {
    records.iter().filter(|e| !e.rewards.is_empty()).collect()
}

/// The episodes that took a step ([`stepped`]), split into
/// their first and last fifth: ceil(n / 5) episodes each (all of them
/// when there are fewer than 5). Figure 4's curve rises when the last
/// fifth succeeds more often than the first.
pub fn first_and_last_fifth(records: &[EpisodeRecord]) -> [Vec<&EpisodeRecord>; 2] {
    let stepped = stepped(records);
    let fifth = stepped.len().div_ceil(5);
    let last = stepped[stepped.len() - fifth..].to_vec();
    let mut first = stepped;
    first.truncate(fifth);
    [first, last]
}

/// (successes, episodes) of some episodes.
pub fn successes(episodes: &[&EpisodeRecord]) -> (u64, u64) {
    (
        episodes.iter().filter(|e| e.success).count() as u64,
        episodes.len() as u64,
    )
}

/// Why a records file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum RecordsError {
    /// The file could not be read.
    #[error("cannot read episode records {path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// A line is not a record.
    #[error("episode records {path} line {line}: {why}")]
    Line {
        /// The file.
        path: std::path::PathBuf,
        /// 1-based line number.
        line: usize,
        /// What was wrong.
        why: String,
    },
}

/// Every record of an `episodes-<robot>.jsonl` file, in order. A last
/// line cut short by a crash is left out; any other bad line is an error
/// naming the file and the line.
pub fn read_records(path: &std::path::Path) -> Result<Vec<EpisodeRecord>, RecordsError> {
    let text = std::fs::read_to_string(path).map_err(|source| RecordsError::Io {
        path: path.to_owned(),
        source,
    })?;
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::with_capacity(lines.len());
    for (i, line) in lines.iter().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        match serde_json::from_str(line) {
            Ok(r) => out.push(r),
            Err(_) if i + 1 == lines.len() && !text.ends_with('\n') => {}
            Err(e) => {
                return Err(RecordsError::Line {
                    path: path.to_owned(),
                    line: i + 1,
                    why: e.to_string(),
                });
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_step_records_distance_yaw_error_and_saturation() {
        let mut r = EpisodeRecord {
            goal: [1.0, 2.0, 3.0],
            ..EpisodeRecord::default()
        };
        r.step(
            "policy",
            &[0.5],
            &[1.0, -0.995, 0.2],
            [4.0, 6.0, -3.0],
            -1.5,
        );
        r.step("prior", &[0.25], &[1.0, 1.0, 1.0], [4.0, 6.0, -3.0], -1.0);
        assert_eq!(r.controllers, vec!["policy", "prior"]);
        assert_eq!(r.actions, vec![vec![0.5], vec![0.25]]);
        assert!((r.distance_m[0] - 5.0).abs() < 1e-12);
        // 3 and -3 rad are 2 pi - 6 apart.
        assert!((r.yaw_error_rad[0] - (std::f64::consts::TAU - 6.0)).abs() < 1e-12);
        assert_eq!((r.saturated, r.policy_components), (2, 3));
    }

    #[test]
    fn the_fifths_are_of_the_episodes_that_took_a_step() {
        let episode = |success: bool, steps: usize| EpisodeRecord {
            success,
            rewards: vec![0.0; steps],
            ..EpisodeRecord::default()
        };
        // 12 practised episodes and 3 skipped: fifths of ceil(12 / 5) = 3.
        let mut records: Vec<EpisodeRecord> = (0..12).map(|i| episode(i >= 8, 4)).collect();
        records.insert(1, episode(false, 0));
        records.insert(5, episode(false, 0));
        records.push(episode(false, 0));
        let [first, last] = first_and_last_fifth(&records);
        assert_eq!(successes(&first), (0, 3));
        assert_eq!(successes(&last), (3, 3));
        assert!(first.iter().chain(&last).all(|e| !e.rewards.is_empty()));
        // Fewer than five: each fifth is one episode.
        let [first, last] = first_and_last_fifth(&records[..3]);
        assert_eq!((first.len(), last.len()), (1, 1));
        let [first, last] = first_and_last_fifth(&[]);
        assert!(first.is_empty() && last.is_empty());
    }

    #[test]
    fn records_round_trip_and_a_torn_last_line_is_left_out() {
        let dir = std::env::temp_dir().join(format!("runfiles-records-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join(crate::episode_records_file("spot-1"));
        let r = EpisodeRecord {
            episode: 3,
            end: Some(EndReason::LostDetection),
            td_end: Some(TdEnd::Bootstrap),
            ..EpisodeRecord::default()
        };
        let line = serde_json::to_string(&r).expect("json");
        assert!(line.contains("\"end\":\"lost_detection\""), "{line}");
        std::fs::write(&path, format!("{line}\n{line}\n{}", &line[..10])).expect("write");
        assert_eq!(
            read_records(&path).expect("read"),
            vec![r.clone(), r.clone()]
        );
        std::fs::write(&path, format!("{line}\nnot json\n{line}\n")).expect("write");
        let err = read_records(&path).expect_err("bad line").to_string();
        assert!(
            err.contains("line 2") && err.contains("episodes-spot-1.jsonl"),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
