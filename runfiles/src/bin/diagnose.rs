//! `diagnose [RUN]`: a run's diagnosis (`runfiles::diagnose`): figures in
//! `RUN/diagnose/` and a summary on stdout; RUN defaults to `runs/latest`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

const USAGE: &str = "usage: diagnose [RUN]   (a run folder of launch, the learner or experiments; \
default: runs/latest)\n\nExamples:\n  diagnose\n  diagnose results/runs/chair-tablecorner/ours-seed0";

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let run: PathBuf = match args.as_slice() {
        [h] if h == "-h" || h == "--help" => {
            println!("{USAGE}");
            return ExitCode::SUCCESS;
        }
        [run] => PathBuf::from(run),
        [] => match runfiles::runs::latest(Path::new(runfiles::runs::RUNS_DIR)) {
            Ok(run) => run,
            Err(e) => {
                let e = match e {
                    runfiles::runs::RunsError::NoLatest { link } => {
                        format!("no run to look at: {} does not exist", link.display())
                    }
                    e => e.to_string(),
                };
                eprintln!("diagnose: error: {e}\n{USAGE}");
                return ExitCode::from(2);
            }
        },
        _ => {
            eprintln!("{USAGE}");
            return ExitCode::from(2);
        }
    };
    match runfiles::diagnose::diagnose(&run) {
        Ok(d) => {
            // A reader that stops early (`| head`) is no error.
            use std::io::Write;
            let mut out = std::io::stdout().lock();
            let figures = d.figures.iter().map(|f| format!("wrote {}", f.display()));
            for line in d.summary.iter().cloned().chain(figures) {
                if writeln!(out, "{line}").is_err() {
                    break;
                }
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("diagnose: error: {e}");
            ExitCode::from(2)
        }
    }
}
