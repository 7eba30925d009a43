//! Where a run lives when nobody says: a fresh `runs/<stamp>-<task>`
//! folder for a run that starts, `runs/latest` for the newest one, and
//! what a process that joins a run reads from its folder (the task file
//! and run id from `manifest.json`, the servers' tokens from `tokens/`).
//!
//! `learner --config TASK --gpu 0` starts a run this way and
//! `actor --robot spot-2 --role reset` joins it: the card's commands need
//! no flags their user did not know were required. Launch starts its
//! default folders here too.

use std::path::{Path, PathBuf};

use crate::manifest::{MANIFEST_FILE, Manifest, ManifestError};

/// The folder of runs, relative to where the command runs.
pub const RUNS_DIR: &str = "runs";
/// `runs/latest`: a link to the newest run started in [`RUNS_DIR`].
pub const LATEST_LINK: &str = "latest";
/// The folder of a run's bearer tokens: `RUN/tokens/<server>.token`.
pub const TOKENS_DIR: &str = "tokens";
/// The robot bridge's name, for its token file.
pub const ROBOT_BRIDGE: &str = "robot-bridge";
/// The reward server's name, for its token file.
pub const REWARD_SERVER: &str = "reward-server";

/// The file holding `server`'s bearer token for the run in `run_dir`
/// (`RUN/tokens/<server>.token`): launch writes a fresh token there before
/// it starts anything, the server requires it and the actors send it.
pub fn token_file(run_dir: &Path, server: &str) -> PathBuf {
    run_dir.join(TOKENS_DIR).join(format!("{server}.token"))
}

/// Why a run could not be started or joined.
#[derive(Debug, thiserror::Error)]
pub enum RunsError {
    /// No run folder was given and there is no newest run to join.
    #[error(
        "no run to join: {} does not exist (start one with `launch TASK` or \
         `learner --config deploy/tasks/TASK.toml --cpu`, or pass --run-dir)",
        link.display()
    )]
    NoLatest {
        /// The link looked for.
        link: PathBuf,
    },
    /// The run folder given does not exist.
    #[error("run folder {}: no such folder", dir.display())]
    NoRunDir {
        /// The folder.
        dir: PathBuf,
    },
    /// No task file was given and the run's manifest names none.
    #[error(
        "{}: no task file named (no {MANIFEST_FILE}, or one that names none); pass --config \
         deploy/tasks/TASK.toml",
        dir.display()
    )]
    NoTask {
        /// The run folder.
        dir: PathBuf,
    },
    /// The manifest names a task file that is not there.
    #[error(
        "{}/{MANIFEST_FILE} names the task file {}, which is not there from {} (pass --config)",
        dir.display(),
        task_file.display(),
        cwd.display()
    )]
    TaskFileGone {
        /// The run folder.
        dir: PathBuf,
        /// The task file it names.
        task_file: PathBuf,
        /// Where the command runs.
        cwd: PathBuf,
    },
    /// The manifest could not be read.
    #[error(transparent)]
    Manifest(#[from] ManifestError),
    /// A folder or the link could not be made or read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The path.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> RunsError + '_ {
    move |source| RunsError::Io {
        path: path.to_owned(),
        source,
    }
}

/// A task's name as run folders spell it: its task file's stem.
pub fn task_name(task_file: &Path) -> String {
    task_file
        .file_stem()
        .map_or_else(|| "task".to_owned(), |s| s.to_string_lossy().into_owned())
}

/// Makes a fresh folder `runs/<unix_s>-<task>` (or, when two runs start
/// in one second, the first free `runs/<unix_s>-<task>.<i>`). The caller
/// points [`LATEST_LINK`] at it ([`point_latest`]) once its manifest and
/// tokens are written, so that a process joining the newest run never
/// finds an empty one.
pub fn start_run(runs: &Path, task: &str, unix_s: u64) -> Result<PathBuf, RunsError> {
    std::fs::create_dir_all(runs).map_err(io(runs))?;
    let name = format!("{unix_s}-{task}");
    let dir = (0u64..)
        .map(|i| match i {
            0 => runs.join(&name),
            i => runs.join(format!("{name}.{i}")),
        })
        // create_dir fails on a folder that exists: two processes never
        // take the same one.
        .find_map(|d| match std::fs::create_dir(&d) {
            Ok(()) => Some(Ok(d)),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => None,
            Err(e) => Some(Err(io(&d)(e))),
        })
        .unwrap_or_else(|| Err(io(runs)(std::io::ErrorKind::AlreadyExists.into())))?;
    Ok(dir)
}

/// Points `runs/latest` at `run_dir` (relative when it lies in `runs`),
/// replacing the link at once: a process that reads it sees the old run
/// or the new one, never none.
pub fn point_latest(runs: &Path, run_dir: &Path) -> Result<(), RunsError> {
    let link = runs.join(LATEST_LINK);
    let target = match run_dir.strip_prefix(runs) {
        Ok(inside) if inside.components().count() == 1 => inside.to_owned(),
        _ => std::path::absolute(run_dir).map_err(io(run_dir))?,
    };
    let tmp = runs.join(format!(".{LATEST_LINK}.{}", std::process::id()));
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(&target, &tmp).map_err(io(&tmp))?;
    std::fs::rename(&tmp, &link).map_err(io(&link))
}

/// The run `runs/latest` points at, as the folder it names (so that its
/// name, not `latest`, gives the run id).
pub fn latest(runs: &Path) -> Result<PathBuf, RunsError> {
    let link = runs.join(LATEST_LINK);
    if std::fs::symlink_metadata(&link).is_err() {
        return Err(RunsError::NoLatest { link });
    }
    match std::fs::canonicalize(&link) {
        Ok(dir) if dir.is_dir() => Ok(dir),
        Ok(dir) => Err(RunsError::NoRunDir { dir }),
        Err(_) => Err(RunsError::NoRunDir {
            dir: std::fs::read_link(&link).unwrap_or(link),
        }),
    }
}

/// The run id of the folder `run_dir` when neither the command line nor
/// the manifest gives one: the folder's name, with anything a run id may
/// not hold made `_` (every process of the run derives the same one).
pub fn folder_run_id(run_dir: &Path) -> String {
    // The folder a link names, so that `runs/latest` gives its run's id.
    let name = std::fs::canonicalize(run_dir)
        .or_else(|_| std::path::absolute(run_dir))
        .ok()
        .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
        .unwrap_or_default();
    let clean: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') {
                c
            } else {
                '_'
            }
        })
        .collect();
    let clean = clean.trim_start_matches(|c: char| !c.is_ascii_alphanumeric());
    // A run id holds at most 64 characters: the end (the task) is kept.
    let start = clean.len().saturating_sub(64);
    let id = clean[start..].trim_start_matches(|c: char| !c.is_ascii_alphanumeric());
    if id.is_empty() {
        "local".to_owned()
    } else {
        id.to_owned()
    }
}

/// A run joined: its folder, its task file and its run id.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Joined {
    /// The run folder.
    pub run_dir: PathBuf,
    /// The task file.
    pub task_file: PathBuf,
    /// The run id.
    pub run_id: String,
}

/// The run a process joins: `run_dir` or else `runs/latest`; `task_file`
/// or else the one its manifest names; `run_id` or else the manifest's or
/// else [`folder_run_id`].
pub fn join(
    runs: &Path,
    run_dir: Option<PathBuf>,
    task_file: Option<PathBuf>,
    run_id: Option<String>,
) -> Result<Joined, RunsError> {
    let run_dir = match run_dir {
        Some(dir) => dir,
        None => latest(runs)?,
    };
    let manifest = if run_dir.join(MANIFEST_FILE).is_file() {
        Some(Manifest::read(&run_dir)?)
    } else {
        None
    };
    let task_file = match (task_file, &manifest) {
        (Some(f), _) => f,
        (None, Some(m)) if !m.task_file.is_empty() => {
            let f = PathBuf::from(&m.task_file);
            if !f.is_file() {
                return Err(RunsError::TaskFileGone {
                    dir: run_dir,
                    task_file: f,
                    cwd: std::env::current_dir().unwrap_or_default(),
                });
            }
            f
        }
        (None, _) if !run_dir.is_dir() => return Err(RunsError::NoRunDir { dir: run_dir }),
        (None, _) => return Err(RunsError::NoTask { dir: run_dir }),
    };
    let run_id = run_id
        .or_else(|| manifest.map(|m| m.run_id).filter(|id| !id.is_empty()))
        .unwrap_or_else(|| folder_run_id(&run_dir));
    Ok(Joined {
        run_dir,
        task_file,
        run_id,
    })
}

/// `path` when given, else the run's `RUN/tokens/<server>.token` when it
/// exists (a run launch started), else none.
pub fn token_or_run_token(path: Option<PathBuf>, run_dir: &Path, server: &str) -> Option<PathBuf> {
    path.or_else(|| Some(token_file(run_dir, server)).filter(|f| f.is_file()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("runfiles-runs-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn a_started_run_is_fresh_and_latest_follows_it() {
        let runs = scratch("start").join("runs");
        let err = latest(&runs).unwrap_err().to_string();
        assert!(
            err.contains("no run to join") && err.contains("latest"),
            "{err}"
        );
        let first = start_run(&runs, "sweep", 7).unwrap();
        assert_eq!(first, runs.join("7-sweep"));
        assert!(latest(&runs).is_err(), "latest waits for the caller");
        point_latest(&runs, &first).unwrap();
        let second = start_run(&runs, "sweep", 7).unwrap();
        point_latest(&runs, &second).unwrap();
        assert_eq!(
            second,
            runs.join("7-sweep.1"),
            "the same second: a folder of its own"
        );
        assert_eq!(
            latest(&runs).unwrap(),
            std::fs::canonicalize(&second).unwrap()
        );
        assert_eq!(
            std::fs::read_link(runs.join(LATEST_LINK)).unwrap(),
            PathBuf::from("7-sweep.1"),
            "a run inside runs/ is linked relatively"
        );
        std::fs::remove_dir_all(runs.parent().unwrap()).unwrap();
    }

    #[test]
    fn joining_takes_the_manifests_task_and_run_id_and_names_what_is_missing() {
        let root = scratch("join");
        let runs = root.join("runs");
        let dir = start_run(&runs, "chair", 9).unwrap();
        point_latest(&runs, &dir).unwrap();
        let err = join(&runs, None, None, None).unwrap_err().to_string();
        assert!(err.contains("pass --config"), "{err}");
        // With a task file given the run id is the folder's name, the
        // same for every process.
        let task = root.join("chair.toml");
        std::fs::write(&task, "").unwrap();
        let j = join(&runs, None, Some(task.clone()), None).unwrap();
        assert_eq!(j.run_id, "9-chair");
        Manifest {
            task_file: task.display().to_string(),
            run_id: "R1".to_owned(),
            ..Manifest::default()
        }
        .write(&dir)
        .unwrap();
        let j = join(&runs, None, None, None).unwrap();
        assert_eq!(
            (j.task_file.clone(), j.run_id.as_str()),
            (task.clone(), "R1")
        );
        let j = join(&runs, Some(dir.clone()), None, Some("X".into())).unwrap();
        assert_eq!(j.run_id, "X", "the command line wins");
        std::fs::remove_file(&task).unwrap();
        let err = join(&runs, None, None, None).unwrap_err().to_string();
        assert!(
            err.contains("chair.toml") && err.contains("not there"),
            "{err}"
        );
        let err = join(&runs, Some(root.join("nope")), None, None)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("nope") && err.contains("no such folder"),
            "{err}"
        );
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn a_folder_name_becomes_a_valid_run_id() {
        assert_eq!(folder_run_id(Path::new("runs/17-sweep")), "17-sweep");
        assert_eq!(task_name(Path::new("deploy/tasks/sweep.toml")), "sweep");
        let root = scratch("run-id");
        std::fs::create_dir_all(root.join("99-chair")).unwrap();
        point_latest(&root, &root.join("99-chair")).unwrap();
        assert_eq!(
            folder_run_id(&root.join(LATEST_LINK)),
            "99-chair",
            "a link gives its run's id"
        );
        std::fs::remove_dir_all(&root).unwrap();
        assert_eq!(folder_run_id(Path::new("/tmp/a b+c")), "a_b_c");
        assert_eq!(folder_run_id(Path::new("/tmp/__x")), "x");
        let long = "y".repeat(80);
        assert_eq!(folder_run_id(Path::new(&long)).len(), 64);
    }

    #[test]
    fn a_run_token_is_found_in_its_folder() {
        let dir = scratch("token");
        assert_eq!(token_or_run_token(None, &dir, ROBOT_BRIDGE), None);
        let f = token_file(&dir, ROBOT_BRIDGE);
        std::fs::create_dir_all(f.parent().unwrap()).unwrap();
        std::fs::write(&f, "t").unwrap();
        assert_eq!(token_or_run_token(None, &dir, ROBOT_BRIDGE), Some(f));
        let given = PathBuf::from("/given");
        assert_eq!(
            token_or_run_token(Some(given.clone()), &dir, ROBOT_BRIDGE),
            Some(given)
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
