//! `diagnose RUN`: a run's diagnosis (`runfiles::diagnose`): figures in
//! `RUN/diagnose/` and a summary on stdout.

use std::process::ExitCode;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [run] = args.as_slice() else {
        eprintln!("usage: diagnose RUN (a run folder of launch or experiments)");
        return ExitCode::from(2);
    };
    match runfiles::diagnose::diagnose(std::path::Path::new(run)) {
        Ok(d) => {
            for line in &d.summary {
                println!("{line}");
            }
            for f in &d.figures {
                println!("wrote {}", f.display());
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("diagnose: error: {e}");
            ExitCode::from(2)
        }
    }
}
