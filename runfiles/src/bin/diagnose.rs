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
