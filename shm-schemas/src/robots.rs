//! The robots of a run (`[[robots]]` of a task file) and their actor ids
//! (a robot's index in the file is its id on every service), plus the
//! `[task]` section's name and episode length.

use std::path::Path;

use crate::config::{ConfigError, invalid};
use serde::Deserialize;

/// The `[task]` section: the task's name, episode length and the goals
/// its goal-cycles alternate between.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskInfo {
    /// Task name, e.g. `sweep`.
    pub name: String,
    /// Steps per episode (the paper's H).
    pub horizon: u32,
    /// The object's goal poses `[x_m, y_m, yaw_rad]` in the playpen frame,
    /// one per goal of the goal-cycle (empty where the goal is fixed, as
    /// in dustpan stand-up and sweeping).
    #[serde(default)]
    pub goals: Vec<[f64; 3]>,
    /// A folder of third-person photographs of the goals, one per goal of
    /// `goals` in order (`goal-0`, `goal-1`, ... in the recorded-frames
    /// format: `camera.json`, `goal-K-color.png`, `goal-K-depth.png`),
    /// relative to the working directory. The actor takes the goal
    /// states and the pixel profile's goal frames from them instead of
    /// rendering the goals (the chair tasks, whose goals come from goal
    /// images).
    #[serde(default)]
    pub goal_photos: Option<std::path::PathBuf>,
}

impl Default for TaskInfo {
    fn default() -> Self {
        Self {
            name: String::new(),
            horizon: 16,
            goals: Vec::new(),
            goal_photos: None,
        }
    }
}

impl TaskInfo {
    /// Checks ranges; `path` names the file in errors.
    pub fn validate(&self, path: &Path) -> Result<(), ConfigError> {
        let task = self;
        if task.horizon == 0 || task.horizon > 1000 {
            return Err(invalid(
                path,
                "task",
                "horizon",
                task.horizon,
                "must be within 1..=1000",
            ));
        }
        if let Some(goal) = task.goals.iter().find(|g| g.iter().any(|v| !v.is_finite())) {
            return Err(invalid(
                path,
                "task",
                "goals",
                format!("{goal:?}"),
                "every goal must be three finite numbers [x_m, y_m, yaw_rad]",
            ));
        }
        if let Some(photos) = &task.goal_photos {
            if !task.name.starts_with("chair") {
                return Err(invalid(
                    path,
                    "task",
                    "goal_photos",
                    photos.display(),
                    "only the chair tasks take their goals from images",
                ));
            }
            if task.goals.is_empty() {
                return Err(invalid(
                    path,
                    "task",
                    "goal_photos",
                    photos.display(),
                    "one photograph per goal of `goals`, which is empty",
                ));
            }
        }
        Ok(())
    }
}

/// What a robot does in a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Practices the task; its transitions train the policy.
    Learn,
    /// Resets the scene for the learning robot (the sweeping task's bag).
    Reset,
}

impl Role {
    /// The role as the command line spells it.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Learn => "learn",
            Self::Reset => "reset",
        }
    }
}

/// One robot of the task.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotEntry {
    /// Robot name, e.g. `spot-1`.
    pub name: String,
    /// Its role.
    pub role: Role,
}

/// Every robot of a task, in file order; a robot's index is its actor id.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Robots {
    entries: Vec<RobotEntry>,
}

/// Why a robot could not be found or the list is unusable.
#[derive(Debug, thiserror::Error)]
pub enum RobotsError {
    /// The file's `[[robots]]` could not be read.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// No `[[robots]]` entries.
    #[error("{path}: no [[robots]] entries")]
    Empty {
        /// The task file.
        path: String,
    },
    /// Two entries share a name.
    #[error("{path}: robot name {name:?} appears twice in [[robots]]")]
    Duplicate {
        /// The task file.
        path: String,
        /// The name.
        name: String,
    },
    /// `--robot` names no robot of the task.
    #[error("unknown robot {name:?}; {path} knows: {known}")]
    Unknown {
        /// The requested name.
        name: String,
        /// The task file.
        path: String,
        /// The known names, comma separated.
        known: String,
    },
}

impl Robots {
    /// Checks a list of robots; `path` names the file in errors.
    pub fn new(entries: Vec<RobotEntry>, path: &Path) -> Result<Self, RobotsError> {
        let shown = path.display().to_string();
        if entries.is_empty() {
            return Err(RobotsError::Empty { path: shown });
        }
        for (i, e) in entries.iter().enumerate() {
            if entries[..i].iter().any(|other| other.name == e.name) {
                return Err(RobotsError::Duplicate {
                    path: shown,
                    name: e.name.clone(),
                });
            }
        }
        Ok(Self { entries })
    }

    /// All robots in file order.
    pub fn entries(&self) -> &[RobotEntry] {
        &self.entries
    }

    /// The actor id (index) and entry of robot `name`.
    pub fn find(&self, name: &str, path: &Path) -> Result<(u32, &RobotEntry), RobotsError> {
        self.entries
            .iter()
            .enumerate()
            .find(|(_, e)| e.name == name)
            .map(|(i, e)| (i as u32, e))
            .ok_or_else(|| RobotsError::Unknown {
                name: name.to_owned(),
                path: path.display().to_string(),
                known: self
                    .entries
                    .iter()
                    .map(|e| e.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }

    /// Whether any robot resets for the others.
    pub fn has_resetter(&self) -> bool {
        self.entries.iter().any(|e| e.role == Role::Reset)
    }
}

#[cfg(test)]
mod tests {

    #[test]
    fn goal_photos_need_a_chair_task_and_its_goals() {
        let path = Path::new("task.toml");
        let chair = TaskInfo {
            name: "chair-tablecorner".into(),
            goals: vec![[4.4, 2.4, 0.0]],
            goal_photos: Some("goals".into()),
            ..TaskInfo::default()
        };
        assert!(chair.validate(path).is_ok());
        let sweep = TaskInfo {
            name: "sweep".into(),
            ..chair.clone()
        };
        let err = sweep.validate(path).unwrap_err().to_string();
        assert!(
            err.contains("goal_photos") && err.contains("chair"),
            "{err}"
        );
        let none = TaskInfo {
            goals: vec![],
            ..chair
        };
        let err = none.validate(path).unwrap_err().to_string();
        assert!(err.contains("one photograph per goal"), "{err}");
    }
    use super::*;
    use crate::config::parse_section;

    fn robots(text: &str) -> Result<Robots, RobotsError> {
        let path = Path::new("sweep.toml");
        let entries: Vec<RobotEntry> = parse_section(path, text, "robots")?;
        Robots::new(entries, path)
    }

    const SWEEP: &str = r#"
[[robots]]
name = "spot-1"
role = "learn"

[[robots]]
name = "spot-2"
role = "reset"
"#;

    #[test]
    fn robots_get_ids_in_file_order() {
        let r = robots(SWEEP).expect("valid");
        let path = Path::new("sweep.toml");
        assert_eq!(r.find("spot-1", path).expect("known").0, 0);
        let (id, entry) = r.find("spot-2", path).expect("known");
        assert_eq!((id, entry.role), (1, Role::Reset));
        assert!(r.has_resetter());
    }

    #[test]
    fn an_unknown_robot_lists_the_known_ones() {
        let r = robots(SWEEP).expect("valid");
        let msg = r
            .find("spot-9", Path::new("sweep.toml"))
            .expect_err("unknown")
            .to_string();
        assert!(msg.contains("\"spot-9\""), "{msg}");
        assert!(msg.contains("spot-1, spot-2"), "{msg}");
    }

    #[test]
    fn bad_lists_are_refused() {
        assert!(matches!(robots(""), Err(RobotsError::Empty { .. })));
        let dup = "[[robots]]\nname = \"a\"\nrole = \"learn\"\n[[robots]]\nname = \"a\"\nrole = \"reset\"\n";
        assert!(matches!(robots(dup), Err(RobotsError::Duplicate { .. })));
        let msg = robots("[[robots]]\nname = \"a\"\nrole = \"sweep\"\n")
            .expect_err("bad role")
            .to_string();
        assert!(msg.contains("sweep"), "{msg}");
        let msg = robots("[[robots]]\nname = \"a\"\nrole = \"learn\"\nspeed = 2\n")
            .expect_err("unknown key")
            .to_string();
        assert!(msg.contains("speed"), "{msg}");
    }
}
