//! Runs a [`Plan`]: starts its processes in order, each waited for until it
//! is ready; while the run lasts, restarts a crashed one with a doubling
//! back-off (at most its policy's restarts) and shows the progress line;
//! ends on Ctrl-C / SIGTERM (the `shutdown` query), the duration, the sample
//! budget or the evaluating actor's exit; then stops them in the plan's
//! stop order. Every child's output goes to `RUN_DIR/<name>.log`.

use std::collections::HashMap;
use std::io::BufRead;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::plan::{Arg, Plan, ProcessSpec, Readiness};
use crate::progress;

/// How long a child has to exit after SIGINT before it is killed.
const STOP_GRACE: Duration = Duration::from_secs(15);

/// Why a run could not be supervised to its end.
#[derive(Debug, thiserror::Error)]
pub enum SuperviseError {
    /// A log file could not be created.
    #[error("creating {}", path.display())]
    Log {
        /// The log.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A binary could not be started.
    #[error("starting {}", exe.display())]
    Start {
        /// The binary.
        exe: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A server did not announce its address in time.
    #[error("{name} did not start listening; see {}", log.display())]
    NotListening {
        /// The process.
        name: String,
        /// Its log.
        log: PathBuf,
    },
    /// A process did not print its readiness line in time.
    #[error("the {name} did not get ready; see {}", log.display())]
    NotReady {
        /// The process.
        name: String,
        /// Its log.
        log: PathBuf,
    },
    /// An argument refers to a process that announced no address (a plan
    /// that starts a client before its server).
    #[error("{name}: no address of {of} to pass (it must start earlier and listen)")]
    NoAddress {
        /// The process whose command line it is.
        name: String,
        /// The process named by the argument.
        of: String,
    },
    /// Reading a log or polling a child failed.
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

/// One started child of the plan.
#[derive(Debug)]
struct Proc<'p> {
    spec: &'p ProcessSpec,
    /// The resolved command line (grows `--resume` on a restart).
    args: Vec<String>,
    child: Child,
    log: PathBuf,
    /// Restarts since it last ran healthy for [`HEALTHY_AFTER`].
    restarts: u32,
    /// When it was last started.
    started: Instant,
}

/// A process that ran this long before it exited is not crash-looping:
/// its restart count starts over (a 15-hour run survives more than three
/// faults; a process that dies at once still gives up after three).
pub const HEALTHY_AFTER: Duration = Duration::from_secs(10);

/// Whether Ctrl-C / SIGTERM has asked the run to stop (in the binary,
/// `shm_schemas::signal::termination_requested`; tests pass their own).
pub type StopRequested = fn() -> bool;

/// Starts, watches and stops the children of one run.
#[derive(Debug)]
struct Supervisor<'a> {
    bin_dir: &'a Path,
    run_dir: &'a Path,
    shutdown: StopRequested,
    /// Started processes; `procs[i]` runs `plan.processes[i]`.
    procs: Vec<Proc<'a>>,
    /// What each server announced, by process name.
    addresses: HashMap<String, String>,
    /// The status line.
    progress: progress::Progress,
}

/// Runs `plan` to its end; whether every process stopped cleanly and none
/// failed (launch's exit status).
pub fn supervise(
    plan: &Plan,
    bin_dir: &Path,
    run_dir: &Path,
    shutdown: StopRequested,
) -> Result<bool, SuperviseError> {
    let mut s = Supervisor {
        bin_dir,
        run_dir,
        shutdown,
        procs: Vec::new(),
        addresses: HashMap::new(),
        progress: progress::Progress::on_stderr(),
    };
    for spec in &plan.processes {
        s.start(spec, &plan.stop_order)?;
    }
    let started = Instant::now();
    let failed = s.watch(plan, started)?;
    s.progress.end_line();
    if let Some(why) = &failed {
        eprintln!("launch: {why}");
    }
    eprintln!("launch: stopping every process");
    let clean = s.stop_all(&plan.stop_order);
    s.progress.show_last(run_dir, started.elapsed());
    s.progress.end_line();
    eprintln!(
        "launch: done; logs and metrics.csv in {}",
        run_dir.display()
    );
    Ok(clean && failed.is_none())
}

impl<'a> Supervisor<'a> {
    fn stopping(&self) -> bool {
        (self.shutdown)()
    }

    /// Starts `spec` and waits until it is ready; if it is not, stops what
    /// runs so far (an error while spawning or reading leaves them, as
    /// launch always has).
    fn start(&mut self, spec: &'a ProcessSpec, stop_order: &[usize]) -> Result<(), SuperviseError> {
        let args = spec
            .args
            .iter()
            .map(|a| match a {
                Arg::Text(t) => Ok(t.clone()),
                Arg::AddressOf(of) => {
                    self.addresses
                        .get(of)
                        .cloned()
                        .ok_or_else(|| SuperviseError::NoAddress {
                            name: spec.name.clone(),
                            of: of.clone(),
                        })
                }
            })
            .collect::<Result<Vec<_>, _>>()?;
        let (child, log) = self.spawn(spec, &args, false)?;
        self.procs.push(Proc {
            spec,
            args,
            child,
            log: log.clone(),
            restarts: 0,
            started: Instant::now(),
        });
        match spec.ready {
            Readiness::Started => {}
            Readiness::Listening { timeout } => {
                let Some(addr) = self.wait_for_address(&log, timeout)? else {
                    self.stop_all(stop_order);
                    return Err(SuperviseError::NotListening {
                        name: spec.name.clone(),
                        log,
                    });
                };
                eprintln!("launch: {} listening on {addr}", spec.name);
                self.addresses.insert(spec.name.clone(), addr);
            }
            Readiness::Line { needle, timeout } => {
                if !self.wait_for_line(&log, needle, timeout)? {
                    self.stop_all(stop_order);
                    return Err(SuperviseError::NotReady {
                        name: spec.name.clone(),
                        log,
                    });
                }
            }
        }
        Ok(())
    }

    /// Watches the running processes until the run ends; why it failed, if
    /// it did.
    fn watch(&mut self, plan: &Plan, started: Instant) -> Result<Option<String>, SuperviseError> {
        let stop = &plan.stop;
        let mut failed = None;
        while !self.stopping() && stop.duration.is_none_or(|d| started.elapsed() < d) {
            std::thread::sleep(Duration::from_millis(500));
            if let Some(i) = stop.when_exits
                && let Some(p) = self.procs.get_mut(i)
                && let Some(status) = p.child.try_wait()?
            {
                // The evaluation is over (or failed: its log says why).
                if !status.success() {
                    failed = Some(format!(
                        "{} exited with {status}; see {}",
                        p.spec.name,
                        p.log.display()
                    ));
                }
                break;
            }
            if let Some(n) = stop.samples
                && progress::transitions_so_far(self.run_dir) >= n
            {
                self.progress.end_line();
                eprintln!("launch: {n} samples reached");
                break;
            }
            for i in 0..self.procs.len() {
                let p = &mut self.procs[i];
                let Some(status) = p.child.try_wait()? else {
                    continue;
                };
                let max = p.spec.restart.max_restarts;
                if p.started.elapsed() >= HEALTHY_AFTER {
                    p.restarts = 0;
                }
                if p.restarts >= max || (self.shutdown)() {
                    failed = Some(format!(
                        "{} exited early ({status}) after {} restart(s); see {}",
                        p.spec.name,
                        p.restarts,
                        p.log.display()
                    ));
                    break;
                }
                let backoff = Duration::from_secs(1 << p.restarts);
                eprintln!(
                    "\nlaunch: {} exited ({status}); restarting in {} s ({} of {max}); see {}",
                    p.spec.name,
                    backoff.as_secs(),
                    p.restarts + 1,
                    p.log.display()
                );
                std::thread::sleep(backoff);
                self.restart(i)?;
            }
            if failed.is_some() {
                break;
            }
            self.progress.show(self.run_dir, started.elapsed());
        }
        Ok(failed)
    }

    /// Starts crashed process `i` again with its arguments (plus its resume
    /// flag once there is something to resume from); its log is appended to.
    /// A server comes back on the address it announced, so every process
    /// that was given that address reaches it again.
    fn restart(&mut self, i: usize) -> Result<(), SuperviseError> {
        let p = &self.procs[i];
        let mut args = p.args.clone();
        if let Some(addr) = self.addresses.get(&p.spec.name) {
            at_address(&mut args, addr);
        }
        if let Some(resume) = &p.spec.restart.resume
            && resume.when_exists.is_file()
            && !args.iter().any(|a| a == resume.flag)
        {
            args.push(resume.flag.to_owned());
        }
        let (child, _) = self.spawn(p.spec, &args, true)?;
        let p = &mut self.procs[i];
        p.child = child;
        p.args = args;
        p.restarts += 1;
        p.started = Instant::now();
        Ok(())
    }

    /// Spawns `spec`'s binary with `args`, its stdout and stderr into its
    /// log (truncated, or appended to on a restart).
    fn spawn(
        &self,
        spec: &ProcessSpec,
        args: &[String],
        append: bool,
    ) -> Result<(Child, PathBuf), SuperviseError> {
        let log = self.run_dir.join(format!("{}.log", spec.name));
        let out = std::fs::OpenOptions::new()
            .create(true)
            .append(append)
            .write(true)
            .truncate(!append)
            .open(&log)
            .map_err(|source| SuperviseError::Log {
                path: log.clone(),
                source,
            })?;
        let err = out.try_clone()?;
        let exe = self.bin_dir.join(spec.binary);
        // A process group of its own: Ctrl-C in a terminal reaches launch
        // alone, which then stops the children in order (actors first). A
        // stop sent while the child starts waits for its handlers.
        let mut command = Command::new(&exe);
        shm_schemas::signal::hold_until_installed(&mut command);
        let child = command
            .process_group(0)
            .args(args)
            .envs(spec.env.iter().map(|(k, v)| (k, v)))
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .map_err(|source| SuperviseError::Start {
                exe: exe.clone(),
                source,
            })?;
        eprintln!(
            "launch: started {} (pid {}), log {}",
            spec.name,
            child.id(),
            log.display()
        );
        Ok((child, log))
    }

    /// Waits for the `... listening on ADDR` line of a server's log.
    fn wait_for_address(
        &self,
        log: &Path,
        timeout: Duration,
    ) -> Result<Option<String>, SuperviseError> {
        let started = Instant::now();
        while started.elapsed() < timeout && !self.stopping() {
            let file = std::fs::File::open(log)?;
            let found = std::io::BufReader::new(file)
                .lines()
                .map_while(Result::ok)
                .find_map(|l| {
                    l.split_once("listening on ")
                        .map(|(_, a)| a.trim().to_owned())
                });
            if found.is_some() {
                return Ok(found);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        Ok(None)
    }

    /// Waits until the log holds a line containing `needle`.
    fn wait_for_line(
        &self,
        log: &Path,
        needle: &str,
        timeout: Duration,
    ) -> Result<bool, SuperviseError> {
        let started = Instant::now();
        while started.elapsed() < timeout && !self.stopping() {
            let file = std::fs::File::open(log)?;
            if std::io::BufReader::new(file)
                .lines()
                .map_while(Result::ok)
                .any(|l| l.contains(needle))
            {
                return Ok(true);
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        Ok(false)
    }

    /// SIGINT to each started child in `order`, each waited for before the
    /// next (so an actor's last transitions reach a learner that still
    /// runs); SIGKILL whoever is still there after `STOP_GRACE`. Whether
    /// every child exited 0.
    fn stop_all(&mut self, order: &[usize]) -> bool {
        let mut clean = true;
        for &i in order {
            let Some(p) = self.procs.get_mut(i) else {
                continue; // never started
            };
            shm_schemas::signal::send(&p.child, libc::SIGINT);
            let started = Instant::now();
            let status = loop {
                match p.child.try_wait() {
                    Ok(Some(status)) => break Some(status),
                    Ok(None) if started.elapsed() < STOP_GRACE => {
                        std::thread::sleep(Duration::from_millis(20));
                    }
                    Ok(None) | Err(_) => break None,
                }
            };
            let name = &p.spec.name;
            match status {
                Some(s) if s.success() => eprintln!("launch: {name} stopped cleanly"),
                Some(s) => {
                    clean = false;
                    eprintln!("launch: {name} exited with {s}; see {}", p.log.display());
                }
                None => {
                    clean = false;
                    let _ = p.child.kill();
                    let _ = p.child.wait();
                    eprintln!("launch: {name} did not stop within 15 s and was killed");
                }
            }
        }
        clean
    }
}

/// Points a server's `--listen` at `addr` (its first start used port 0).
fn at_address(args: &mut [String], addr: &str) {
    if let Some(i) = args.iter().position(|a| a == "--listen")
        && let Some(value) = args.get_mut(i + 1)
    {
        *value = addr.to_owned();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_restarted_server_listens_where_it_did() {
        let mut args: Vec<String> = [
            "--config",
            "t.toml",
            "--listen",
            "127.0.0.1:0",
            "--seed",
            "1",
        ]
        .map(String::from)
        .to_vec();
        at_address(&mut args, "127.0.0.1:41234");
        assert_eq!(args[3], "127.0.0.1:41234");
        assert_eq!(args[5], "1", "nothing else changes");
        let mut no_listen: Vec<String> = vec!["--cpu".into()];
        at_address(&mut no_listen, "127.0.0.1:41234");
        assert_eq!(no_listen, ["--cpu"]);
    }
}
