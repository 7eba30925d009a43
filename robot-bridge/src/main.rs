//! `robot-bridge sim|spot --config TASK`: not built yet.

use std::process::ExitCode;

fn main() -> ExitCode {
    eprintln!(
        "robot-bridge: not built yet: the simulated playpen and the Spot backend are still to \
         come; `deploy/launch` runs synthetic actors meanwhile"
    );
    ExitCode::from(2)
}
