//! Which of the paper's tasks a task file is, from its `[task] name`: the
//! one place a name is mapped to a task, and from the task to the reward
//! it is scored by and the scene the playpen builds for it.

use crate::bridge::SceneKind;
use crate::reward::RewardTask;

/// The paper's tasks; both chair variants are one family.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TaskFamily {
    /// Chair moving (`chair-tablecorner`, `chair-tablemiddle`).
    Chair,
    /// Dustpan stand-up (`dustpan-standup`).
    Dustpan,
    /// Two-robot sweeping (`sweep`).
    Sweep,
}

impl TaskFamily {
    /// Every family, in the paper's order.
    pub const ALL: [Self; 3] = [Self::Chair, Self::Dustpan, Self::Sweep];

    /// The prefix of the task names of this family.
    pub const fn prefix(self) -> &'static str {
        match self {
            Self::Chair => "chair",
            Self::Dustpan => "dustpan",
            Self::Sweep => "sweep",
        }
    }

    /// The family of a `[task] name` (`chair-*`, `dustpan-*`, `sweep*`).
    pub fn of_task(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|f| name.starts_with(f.prefix()))
    }

    /// The reward that scores it (`[reward] task`).
    pub const fn reward(self) -> RewardTask {
        match self {
            Self::Chair => RewardTask::Chair,
            Self::Dustpan => RewardTask::Dustpan,
            Self::Sweep => RewardTask::Sweep,
        }
    }

    /// The scene the playpen builds for it (`[bridge] scene`).
    pub const fn scene(self) -> SceneKind {
        match self {
            Self::Chair => SceneKind::Chair,
            Self::Dustpan => SceneKind::Dustpan,
            Self::Sweep => SceneKind::Sweep,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn task_names_map_to_their_family() {
        assert_eq!(
            TaskFamily::of_task("chair-tablecorner"),
            Some(TaskFamily::Chair)
        );
        assert_eq!(
            TaskFamily::of_task("chair-tablemiddle"),
            Some(TaskFamily::Chair)
        );
        assert_eq!(
            TaskFamily::of_task("dustpan-standup"),
            Some(TaskFamily::Dustpan)
        );
        assert_eq!(TaskFamily::of_task("sweep"), Some(TaskFamily::Sweep));
        assert_eq!(TaskFamily::of_task("juggling"), None);
        assert_eq!(TaskFamily::Sweep.reward(), RewardTask::Sweep);
        assert_eq!(TaskFamily::Dustpan.scene(), SceneKind::Dustpan);
    }
}
