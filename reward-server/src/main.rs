//! `reward-server --config TASK`: not built yet.

use std::process::ExitCode;

fn main() -> ExitCode {
    eprintln!(
        "reward-server: the gRPC service is not built yet (the task rewards, the colour segmenter \
         and the object-state estimate exist as the reward_server library); `deploy/launch` runs \
         synthetic actors meanwhile"
    );
    ExitCode::from(2)
}
