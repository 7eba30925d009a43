//! `reward-server --config TASK`: not built yet.

use std::process::ExitCode;

fn main() -> ExitCode {
    eprintln!(
        "reward-server: not built yet: segmentation, object state and the task rewards are still \
         to come; `deploy/launch` runs synthetic actors meanwhile"
    );
    ExitCode::from(2)
}
