//! Starts, supervises and stops every process of one run on this host:
//! the simulated playpen (`robot-bridge sim`), the reward server, the
//! learner and one actor per robot of the task, each on its own port and
//! run id (so two launches share a host). `--synthetic` runs synthetic
//! actors (no playpen, no reward server); `--eval-episodes` runs the
//! learning robot alone with fixed weights (no learner).
//!
//! Map:
//! - [`cli`]: the command line (clap), with typed `--mode` / `--profile`.
//! - [`plan`]: a pure function from the command line and the task's robots
//!   to the process graph (binaries, arguments, readiness, restart policy,
//!   start and stop order); every refusal of a bad flag is made here.
//! - [`supervise`]: runs a plan: start in order and wait for readiness,
//!   restart with back-off, stop actors first and servers last.
//! - [`progress`]: the learner's metrics.csv as launch reads it and the
//!   progress line.
//! - [`run()`]: resolves paths and ids on the host, plans, supervises.
//!
//! Launch starts binaries and never links them: it depends on none of the
//! crates that bring libtorch.

pub mod cli;
pub mod plan;
pub mod progress;
mod run;
pub mod supervise;

pub use cli::Args;
pub use run::run;
