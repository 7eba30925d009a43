//! `manifest.json`: what produced a run folder, so that a result can be
//! traced and repeated: the source commit (and any files modified from
//! it), the task file and its SHA-256, the seeds, the clock, the method,
//! the budget, the weights evaluated (with their SHA-256) and the machine.
//! Launch writes it when a run starts; `experiments` copies it into
//! `table2.json` beside each row.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// The manifest's file name in a run folder.
pub const MANIFEST_FILE: &str = "manifest.json";

/// What produced a run.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Manifest {
    /// The source the binaries were built from.
    pub source: Source,
    /// The run id every process of the run shares (it names the run's
    /// shared memory; empty in manifests written before it was kept).
    pub run_id: String,
    /// The task's name.
    pub task: String,
    /// The task file, as given.
    pub task_file: String,
    /// Its SHA-256, hex.
    pub task_file_sha256: String,
    /// `ours`, `only-rl`, `only-prior` or `offline-rl`.
    pub mode: String,
    /// `--seed`, when given (it overrides every seed of the task file).
    pub seed: Option<u64>,
    /// The task file's own seeds, per section (`[bridge] seed`, ...).
    pub task_file_seeds: Vec<(String, u64)>,
    /// How the playpen keeps time: `fast`, `realtime` or `lockstep`.
    pub clock: String,
    /// The observation profile.
    pub profile: String,
    /// Training: the transitions budget (`--samples`).
    pub samples: Option<u64>,
    /// Evaluation: the episodes (`--eval-episodes`).
    pub eval_episodes: Option<u64>,
    /// Evaluation: the policy file acted with, and its SHA-256.
    pub weights: Option<(String, String)>,
    /// The whole command line.
    pub command: Vec<String>,
    /// When the run started, seconds since the Unix epoch.
    pub started_unix_s: u64,
    /// The machine.
    pub machine: Machine,
}

/// The source tree the binaries were built from.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Source {
    /// The package version.
    pub version: String,
    /// The git commit of the repository holding the binaries (`unknown`
    /// outside one).
    pub commit: String,
    /// Tracked files that differ from that commit (empty: a clean tree),
    /// the checked-in results aside (`results/`: what runs write).
    pub modified: Vec<String>,
}

/// The machine a run ran on.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Machine {
    /// Host name.
    pub host: String,
    /// CPU model (`/proc/cpuinfo`).
    pub cpu: String,
    /// Logical cores available to the process.
    pub cores: usize,
    /// Memory, GiB (`/proc/meminfo`).
    pub memory_gib: f64,
    /// Whether the CPU has AVX-512.
    pub avx512: bool,
    /// Whether the CPU has AMX tiles (bf16 matrix units).
    pub amx: bool,
    /// Kernel release.
    pub kernel: String,
}

impl Machine {
    /// This machine, from `/proc` and `/etc` (what cannot be read is left
    /// empty).
    pub fn this() -> Self {
        let read = |p: &str| std::fs::read_to_string(p).unwrap_or_default();
        let cpuinfo = read("/proc/cpuinfo");
        let field = |text: &str, key: &str| {
            text.lines()
                .find(|l| l.starts_with(key))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_owned())
                .unwrap_or_default()
        };
        let flags = flags_of(&cpuinfo);
        let has = |f: &str| flags.iter().any(|x| x == f);
        let mem_kib: f64 = field(&read("/proc/meminfo"), "MemTotal")
            .trim_end_matches("kB")
            .trim()
            .parse()
            .unwrap_or(0.0);
        Self {
            host: read("/proc/sys/kernel/hostname").trim().to_owned(),
            cpu: field(&cpuinfo, "model name"),
            cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
            memory_gib: (mem_kib / (1024.0 * 1024.0) * 10.0).round() / 10.0,
            avx512: has("avx512f"),
            amx: has("amx_tile"),
            kernel: read("/proc/sys/kernel/osrelease").trim().to_owned(),
        }
    }
}

/// The feature flags of `/proc/cpuinfo`'s first CPU (`avx512f`,
/// `amx_bf16`, ...); none where it cannot be read.
pub fn cpu_flags() -> Vec<String> {
    flags_of(&std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default())
}

fn flags_of(cpuinfo: &str) -> Vec<String> {
    cpuinfo
        .lines()
        .find(|l| l.starts_with("flags"))
        .and_then(|l| l.split_once(':'))
        .map(|(_, v)| v.split_whitespace().map(str::to_owned).collect())
        .unwrap_or_default()
}

impl Source {
    /// The git state of the repository that holds `dir` (the binaries'
    /// folder): its commit and the tracked files modified from it.
    pub fn of(dir: &Path) -> Self {
        let git = |args: &[&str]| {
            std::process::Command::new("git")
                .arg("-C")
                .arg(dir)
                .args(args)
                // Reading the state must not rewrite the index.
                .env("GIT_OPTIONAL_LOCKS", "0")
                .output()
                .ok()
                .filter(|o| o.status.success())
                .map(|o| String::from_utf8_lossy(&o.stdout).into_owned())
        };
        let commit = git(&["rev-parse", "HEAD"]).map(|s| s.trim().to_owned());
        let modified = git(&["status", "--porcelain", "--untracked-files=no"])
            .map(|s| {
                s.lines()
                    .filter_map(|l| l.get(3..))
                    .filter(|path| !path.starts_with("results/"))
                    .map(str::to_owned)
                    .collect()
            })
            .unwrap_or_default();
        Self {
            version: env!("CARGO_PKG_VERSION").to_owned(),
            commit: commit.unwrap_or_else(|| "unknown".to_owned()),
            modified,
        }
    }
}

/// Why a manifest could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum ManifestError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// It is not a manifest.
    #[error("{path}: not a run manifest: {why}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        why: String,
    },
}

/// The SHA-256 of a file's bytes, hex.
pub fn sha256_file(path: &Path) -> Result<String, ManifestError> {
    let bytes = std::fs::read(path).map_err(|source| ManifestError::Io {
        path: path.to_owned(),
        source,
    })?;
    Ok(Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect())
}

impl Manifest {
    /// Writes `DIR/manifest.json` (at once: written beside, then renamed).
    pub fn write(&self, dir: &Path) -> Result<(), ManifestError> {
        let path = dir.join(MANIFEST_FILE);
        let text = serde_json::to_string_pretty(self).map_err(|e| ManifestError::Parse {
            path: path.clone(),
            why: e.to_string(),
        })?;
        // Written beside and renamed into place: a process joining the run
        // reads the whole manifest or none.
        let tmp = dir.join(format!(".{MANIFEST_FILE}.{}", std::process::id()));
        std::fs::write(&tmp, text + "\n")
            .and_then(|()| std::fs::rename(&tmp, &path))
            .map_err(|source| ManifestError::Io { path, source })
    }

    /// Reads `DIR/manifest.json`.
    pub fn read(dir: &Path) -> Result<Self, ManifestError> {
        let path = dir.join(MANIFEST_FILE);
        let text = std::fs::read_to_string(&path).map_err(|source| ManifestError::Io {
            path: path.clone(),
            source,
        })?;
        serde_json::from_str(&text).map_err(|e| ManifestError::Parse {
            path,
            why: e.to_string(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_manifest_round_trips_and_hashes_its_files() {
        let dir = std::env::temp_dir().join(format!("runfiles-manifest-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let task = dir.join("t.toml");
        std::fs::write(&task, "abc").expect("write");
        // SHA-256("abc"), FIPS 180-2's first example.
        let sha = sha256_file(&task).expect("hash");
        assert_eq!(
            sha,
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        let m = Manifest {
            task: "sweep".to_owned(),
            task_file_sha256: sha,
            seed: Some(3),
            task_file_seeds: vec![("bridge".to_owned(), 0)],
            clock: "fast".to_owned(),
            machine: Machine::this(),
            source: Source::of(&dir),
            ..Manifest::default()
        };
        assert!(m.machine.cores >= 1);
        assert_eq!(m.source.commit, "unknown", "a temp folder is no repository");
        m.write(&dir).expect("write");
        assert_eq!(Manifest::read(&dir).expect("read"), m);
        std::fs::write(dir.join(MANIFEST_FILE), "{").expect("write");
        let err = Manifest::read(&dir).expect_err("torn");
        assert!(err.to_string().contains(MANIFEST_FILE), "{err}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
