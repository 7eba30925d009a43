//! [`TaskFile`]: a task file read and parsed once. It refuses a section it
//! does not know (a misspelt `[lerner]` would otherwise silently give the
//! defaults), checks every section it owns, cross-checks the facts the file
//! states twice (the task's name against `[reward] task` and `[bridge]
//! scene`, the sweeping goal against `[reward] target`, `[reward] pen`
//! against the playpen), and hands each component its own section.

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use shm_schemas::config::{ConfigError, TransportConfig, section_of};
use shm_schemas::observation::ObservationConfig;
use shm_schemas::robots::{RobotEntry, Robots, RobotsError, TaskInfo};

use crate::bridge::{BridgeConfig, PEN_X_M, PEN_Y_M};
use crate::family::TaskFamily;
use crate::reward::RewardConfig;

/// Every section a task file may hold, in the order the files write them.
pub const SECTIONS: [&str; 8] = [
    "task",
    "robots",
    "transport",
    "observation",
    "learner",
    "bridge",
    "reward",
    "actor",
];

/// How far two statements of the same coordinate may differ.
const SAME_M: f64 = 1e-6;

/// Why a task file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum TaskFileError {
    /// Unreadable, not TOML, or a section with a bad key or value.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// `[[robots]]` is empty or names a robot twice.
    #[error(transparent)]
    Robots(#[from] RobotsError),
    /// A top-level section no component reads.
    #[error("{path}: unknown section [{section}]; a task file has {known}")]
    UnknownSection {
        /// The file.
        path: PathBuf,
        /// The section as written.
        section: String,
        /// The sections there are.
        known: String,
    },
    /// Two sections state one fact differently.
    #[error("{path}: {first} but {second}: {why}")]
    Disagree {
        /// The file.
        path: PathBuf,
        /// The first statement, `key = value` with its section.
        first: String,
        /// The second statement.
        second: String,
        /// What must hold.
        why: &'static str,
    },
}

/// A task file, parsed once and checked.
#[derive(Debug, Clone)]
pub struct TaskFile {
    path: PathBuf,
    table: toml::Table,
    task: TaskInfo,
    robots: Robots,
    transport: TransportConfig,
    observation: ObservationConfig,
    bridge: BridgeConfig,
    reward: RewardConfig,
}

impl TaskFile {
    /// Reads, parses and checks the task file at `path`.
    pub fn load(path: &Path) -> Result<Self, TaskFileError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(path, &text)
    }

    /// Like [`Self::load`] on text already read; `path` names the file in
    /// errors.
    pub fn parse(path: &Path, text: &str) -> Result<Self, TaskFileError> {
        let table: toml::Table = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.to_owned(),
            section: "(file)".to_owned(),
            message: e.to_string(),
        })?;
        if let Some(section) = table.keys().find(|k| !SECTIONS.contains(&k.as_str())) {
            return Err(TaskFileError::UnknownSection {
                path: path.to_owned(),
                section: section.clone(),
                known: SECTIONS.map(|s| format!("[{s}]")).join(", "),
            });
        }
        let task: TaskInfo = section_of(path, &table, "task")?;
        task.validate(path)?;
        let transport: TransportConfig = section_of(path, &table, "transport")?;
        transport.validate(path)?;
        let observation: ObservationConfig = section_of(path, &table, "observation")?;
        observation.validate(path)?;
        // A section the file leaves out is checked when a component asks
        // for it: a synthetic run needs no reward model, the reward server
        // does.
        let bridge: BridgeConfig = section_of(path, &table, "bridge")?;
        if table.contains_key("bridge") {
            bridge.validate(path)?;
        }
        let reward: RewardConfig = section_of(path, &table, "reward")?;
        if table.contains_key("reward") {
            reward.validate(path)?;
        }
        // Last: a file whose sections are wrong says so before it says
        // that it names no robot.
        let robots = Robots::new(section_of::<Vec<RobotEntry>>(path, &table, "robots")?, path)?;
        let file = Self {
            path: path.to_owned(),
            table,
            task,
            robots,
            transport,
            observation,
            bridge,
            reward,
        };
        file.cross_check()?;
        Ok(file)
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Whether the file writes section `name` (a missing one is its
    /// component's defaults).
    pub fn has(&self, name: &str) -> bool {
        self.table.contains_key(name)
    }

    /// `[task]`.
    pub fn task(&self) -> &TaskInfo {
        &self.task
    }

    /// `[[robots]]`.
    pub fn robots(&self) -> &Robots {
        &self.robots
    }

    /// `[transport]`.
    pub fn transport(&self) -> &TransportConfig {
        &self.transport
    }

    /// `[observation]`.
    pub fn observation(&self) -> &ObservationConfig {
        &self.observation
    }

    /// `[bridge]`; its defaults, checked, where the file has none.
    pub fn bridge(&self) -> Result<&BridgeConfig, ConfigError> {
        // A section the file writes was checked when it was read.
        if !self.has("bridge") {
            self.bridge.validate(&self.path)?;
        }
        Ok(&self.bridge)
    }

    /// `[reward]`; its defaults, checked, where the file has none (they
    /// name no colour model, so the colour backend refuses them).
    pub fn reward(&self) -> Result<&RewardConfig, ConfigError> {
        if !self.has("reward") {
            self.reward.validate(&self.path)?;
        }
        Ok(&self.reward)
    }

    /// A section its component owns (`[learner]`, `[actor]`), checked by
    /// the component's `validate`; missing, it is `T::default()`.
    pub fn component<T: DeserializeOwned + Default>(
        &self,
        name: &str,
        validate: impl Fn(&T, &Path) -> Result<(), ConfigError>,
    ) -> Result<T, ConfigError> {
        let value: T = section_of(&self.path, &self.table, name)?;
        validate(&value, &self.path)?;
        Ok(value)
    }

    fn cross_check(&self) -> Result<(), TaskFileError> {
        let disagree = |first: String, second: String, why| TaskFileError::Disagree {
            path: self.path.clone(),
            first,
            second,
            why,
        };
        let name = &self.task.name;
        if let Some(family) = TaskFamily::of_task(name) {
            if self.has("reward") && self.reward.task != family.reward() {
                return Err(disagree(
                    format!("[task] name = {name:?}"),
                    format!("[reward] task = {:?}", self.reward.task),
                    "a task named after one family is scored by that family's reward",
                ));
            }
            if self.has("bridge") && self.bridge.scene != family.scene() {
                return Err(disagree(
                    format!("[task] name = {name:?}"),
                    format!("[bridge] scene = {:?}", self.bridge.scene.name()),
                    "the playpen builds the task's own scene",
                ));
            }
            if family == TaskFamily::Sweep
                && let (Some(goal), Some(target)) = (self.task.goals.first(), self.reward.target)
                && (0..3).any(|i| (goal[i] - target[i]).abs() > SAME_M)
            {
                return Err(disagree(
                    format!("[task] goals = [{goal:?}]"),
                    format!("[reward] target = {target:?}"),
                    "the bag's goal is the target rectangle's centre [x_m, y_m, yaw_rad]",
                ));
            }
        }
        if self.has("reward")
            && let Some(corner) = self.reward.pen.iter().find(|[x, y]| {
                !(-SAME_M..=PEN_X_M + SAME_M).contains(x)
                    || !(-SAME_M..=PEN_Y_M + SAME_M).contains(y)
            })
        {
            return Err(disagree(
                format!("[reward] pen has the corner {corner:?}"),
                format!("the playpen is {PEN_X_M} x {PEN_Y_M} m"),
                "detections are kept only inside the pen's railings",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn repo_task(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../deploy/tasks/{name}.toml"))
    }

    fn sweep_text() -> String {
        std::fs::read_to_string(repo_task("sweep")).expect("deploy/tasks/sweep.toml")
    }

    fn parse(text: &str) -> Result<TaskFile, TaskFileError> {
        TaskFile::parse(Path::new("tasks/fixture.toml"), text)
    }

    #[test]
    fn every_shipped_task_file_loads() {
        for name in [
            "chair-tablecorner",
            "chair-tablemiddle",
            "dustpan-standup",
            "sweep",
        ] {
            let file = TaskFile::load(&repo_task(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(file.task().name, name);
            assert!(!file.robots().entries().is_empty());
            assert!(file.has("learner") && file.has("actor"));
        }
    }

    #[test]
    fn an_unknown_section_is_named_with_the_file() {
        let text = sweep_text().replace("[learner]", "[lerner]");
        let msg = parse(&text).expect_err("[lerner]").to_string();
        assert!(msg.contains("tasks/fixture.toml"), "{msg}");
        assert!(msg.contains("unknown section [lerner]"), "{msg}");
        assert!(msg.contains("[learner]"), "{msg}");
    }

    #[test]
    fn a_bad_section_is_an_error_not_the_defaults() {
        let text = sweep_text().replace("speedup = 8.0", "speedup = \"fast\"");
        let msg = parse(&text).expect_err("bad [bridge]").to_string();
        assert!(msg.contains("[bridge]") && msg.contains("speedup"), "{msg}");
    }

    #[test]
    fn the_task_name_must_match_the_reward_and_the_scene() {
        let text = sweep_text().replace("task = \"sweep\"", "task = \"chair\"");
        let msg = parse(&text).expect_err("reward task").to_string();
        assert!(
            msg.contains("[task] name = \"sweep\"") && msg.contains("[reward] task = Chair"),
            "{msg}"
        );
        let text = sweep_text().replace("scene = \"sweep\"", "scene = \"dustpan\"");
        let msg = parse(&text).expect_err("scene").to_string();
        assert!(msg.contains("[bridge] scene = \"dustpan\""), "{msg}");
    }

    #[test]
    fn the_sweeping_goal_must_be_the_target_centre() {
        let text = sweep_text().replace("goals = [[4.8, 3.9, 0.0]]", "goals = [[4.5, 3.9, 0.0]]");
        let msg = parse(&text).expect_err("goal").to_string();
        assert!(
            msg.contains("[task] goals") && msg.contains("[reward] target"),
            "{msg}"
        );
    }

    #[test]
    fn the_reward_pen_must_lie_in_the_playpen() {
        let text = sweep_text().replace("[6.0, 5.0], [0.0, 5.0]]", "[6.0, 7.0], [0.0, 5.0]]");
        let msg = parse(&text).expect_err("pen").to_string();
        assert!(
            msg.contains("[6.0, 7.0]") && msg.contains("6 x 5 m"),
            "{msg}"
        );
    }

    #[test]
    fn a_component_section_is_read_from_the_same_table() {
        #[derive(Debug, Default, serde::Deserialize)]
        #[serde(default)]
        struct Horizonless {
            utd: u32,
        }
        let file = parse(&sweep_text()).expect("sweep");
        let learner: Horizonless = file.component("learner", |_, _| Ok(())).expect("learner");
        assert_eq!(learner.utd, 4);
        let refused = file.component::<Horizonless>("learner", |_, p| {
            Err(shm_schemas::config::invalid(
                p, "learner", "utd", 4, "refused",
            ))
        });
        assert!(
            refused
                .expect_err("validate")
                .to_string()
                .contains("utd = 4")
        );
    }

    #[test]
    fn missing_sections_are_their_defaults_and_skip_the_cross_checks() {
        let text =
            "[task]\nname = \"sweep\"\nhorizon = 4\n\n[[robots]]\nname = \"a\"\nrole = \"learn\"\n";
        let file = parse(text).expect("minimal");
        assert_eq!(file.task().horizon, 4);
        assert!(!file.has("reward"));
        assert_eq!(file.bridge().expect("defaults"), &BridgeConfig::default());
        let msg = file.reward().expect_err("no colour model").to_string();
        assert!(msg.contains("[reward] colours"), "{msg}");
    }
}
