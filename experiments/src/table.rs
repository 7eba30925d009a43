//! Table 2 as `table2.json` and `table2.md`: one [`Row`] per evaluated
//! policy, cells averaged over seeds, the paper's numbers beside them.

use crate::{Args, TASKS};

/// The paper's Table 2 (success %, same task and method order).
const PAPER: [[u32; 4]; 4] = [
    [100, 20, 22, 10],
    [80, 50, 38, 20],
    [60, 20, 18, 60],
    [80, 0, 5, 10],
];

/// One evaluated policy.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub(crate) struct Row {
    pub(crate) task: String,
    pub(crate) mode: String,
    pub(crate) seed: u64,
    /// The run's budget: samples asked for and evaluation episodes.
    pub(crate) samples_budget: u64,
    pub(crate) eval_budget: u64,
    /// Transitions the learner received in training (0: not trained).
    pub(crate) samples: u64,
    /// Training wall time, seconds.
    pub(crate) train_s: f64,
    /// Evaluation attempts (every started episode, including those whose
    /// grasp or detection failed: they count as failures).
    pub(crate) eval_attempts: u64,
    pub(crate) eval_successes: u64,
    /// Percent of attempts that succeeded; None when the run failed.
    pub(crate) success_pct: Option<f64>,
    /// What went wrong, if anything.
    pub(crate) error: Option<String>,
    /// What produced it (from the runs' manifests).
    #[serde(default)]
    pub(crate) provenance: Option<Provenance>,
    /// The SHA-256 of the evaluation's per-step records
    /// (`eval/episodes-<robot>.jsonl`): a repeat of the evaluation matches
    /// it, step for step, or it is not a repeat.
    #[serde(default)]
    pub(crate) eval_records_sha256: Option<String>,
    /// The evaluation's videos, one per episode, as paths under OUT (the
    /// repository keeps the first of each run).
    #[serde(default)]
    pub(crate) videos: Vec<String>,
    /// Training success over the first and the last fifth of the training
    /// episodes that took a step, (successes, episodes) each (Figure 4
    /// rising: the last above the first); none without training records.
    #[serde(default)]
    pub(crate) train_fifths: Option<[(u64, u64); 2]>,
    /// Training success over all of those episodes, (successes, episodes):
    /// the mean height of Figure 4's curve.
    #[serde(default)]
    pub(crate) train_all: Option<(u64, u64)>,
}

impl Row {
    /// Whether this row is the cell of `task`, `mode` and `seed`.
    pub(crate) fn is_cell(&self, task: &str, mode: &str, seed: u64) -> bool {
        self.task == task && self.mode == mode && self.seed == seed
    }
}

/// Where a row came from: enough to repeat it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub(crate) struct Provenance {
    /// The source commit of the evaluation's binaries, and the tracked
    /// files modified from it.
    pub(crate) commit: String,
    pub(crate) modified: Vec<String>,
    /// The training run's commit, when it differs (an `--eval-only` of an
    /// older training).
    pub(crate) train_commit: Option<String>,
    /// The task file and its SHA-256.
    pub(crate) task_file: String,
    pub(crate) task_file_sha256: String,
    /// `--seed` of training and of the evaluation.
    pub(crate) train_seed: Option<u64>,
    pub(crate) eval_seed: Option<u64>,
    /// The playpen's clock.
    pub(crate) clock: String,
    /// The policy evaluated and its SHA-256 (none for the prior alone).
    pub(crate) weights_sha256: Option<String>,
    /// The machine: CPU model and cores.
    pub(crate) machine: String,
}

pub(crate) fn task_title(task: &str) -> &'static str {
    match task {
        "chair-tablecorner" => "Chair-tablecorner",
        "chair-tablemiddle" => "Chair-tablemiddle",
        "dustpan-standup" => "Dustpan Standup",
        _ => "Sweeping",
    }
}

pub(crate) fn mode_title(mode: &str) -> &'static str {
    match mode {
        "ours" => "Ours",
        "only-rl" => "Only RL",
        "only-prior" => "Only Prior",
        _ => "Offline RL",
    }
}

/// The seeds the rows span: 0 to the highest seed of any row (a table
/// made a seed at a time, `--first-seed`, may hold other seeds in other
/// cells); 0 without rows.
pub(crate) fn seed_span(rows: &[Row]) -> u64 {
    rows.iter().map(|r| r.seed + 1).max().unwrap_or(0)
}

/// `table2.json`: the budget and every row. `seeds` is [`seed_span`]:
/// `--eval-only --seeds` with it evaluates every row again.
pub(crate) fn table2_json(args: &Args, rows: &[Row]) -> serde_json::Value {
    serde_json::json!({
        "experiment": "table2",
        "samples_per_run": args.samples,
        "seeds": seed_span(rows),
        "eval_episodes": args.eval_episodes,
        "max_minutes_per_run": args.max_minutes,
        "profile": args.profile(),
        "rows": rows,
    })
}

/// `table2.md`: success per task and method, the samples reached, the
/// paper's table, the runs that failed and links to the figures.
pub(crate) fn table2_md(args: &Args, tasks: &[String], modes: &[String], rows: &[Row]) -> String {
    let mut md = String::new();
    md.push_str("# Table 2 in the simulated playpen\n\n");
    md.push_str(&format!(
        "Written by `deploy/experiments table2 --samples {} --seeds {} --eval-episodes {} \
         --max-minutes {}{}{}`. Success rate of the final policy over {} deterministic \
         evaluation episodes per seed, each from the scene's initial state with the object \
         moved near the opposite goal (sweeping: the bag dropped at a random point of the \
         reset region; the dustpan lying where the scene puts it); every started episode \
         counts, a failed grasp or a lost detection is a failure. Training used the \
         `{}` observation profile on this machine's CPU with at most {} samples per run \
         (the Samples row gives what each run reached); Only Prior is evaluated without \
         training. Cells: mean success over seeds (successes / attempts; the 95 % Wilson \
         interval of the pooled episodes, in percent).\n\n",
        args.samples,
        seed_span(rows),
        args.eval_episodes,
        args.max_minutes,
        if tasks.len() < TASKS.len() {
            format!(" --tasks {}", tasks.join(","))
        } else {
            String::new()
        },
        match args.profile() {
            "state" => String::new(),
            p => format!(" --profile {p}"),
        },
        args.eval_episodes,
        args.profile(),
        args.samples,
    ));
    let per_task = |md: &mut String, cell_of: &dyn Fn(&str, &str) -> String| {
        md.push_str("| |");
        for m in modes {
            md.push_str(&format!(" {} |", mode_title(m)));
        }
        md.push_str("\n|---|");
        for _ in modes {
            md.push_str("---:|");
        }
        md.push('\n');
        for task in tasks {
            md.push_str(&format!("| {} |", task_title(task)));
            for mode in modes {
                md.push_str(&format!(" {} |", cell_of(task, mode)));
            }
            md.push('\n');
        }
    };
    let rows_of = |task: &str, mode: &str| -> Vec<&Row> {
        rows.iter()
            .filter(|r| r.task == task && r.mode == mode)
            .collect()
    };
    per_task(&mut md, &|task, mode| cell(&rows_of(task, mode)));
    if tasks.len() > 1 {
        md.push_str(&mean_row(tasks, modes, &rows_of));
    }
    md.push_str(&against_ours_md(tasks, modes, &rows_of));
    let seeds_of = |task: &str, mode: &str| {
        let mut seeds: Vec<u64> = rows_of(task, mode).iter().map(|r| r.seed).collect();
        seeds.sort_unstable();
        seeds
    };
    let mut seed_sets: Vec<Vec<u64>> = tasks
        .iter()
        .flat_map(|t| modes.iter().map(move |m| (t, m)))
        .map(|(t, m)| seeds_of(t, m))
        .filter(|s| !s.is_empty())
        .collect();
    seed_sets.sort();
    seed_sets.dedup();
    if seed_sets.len() > 1 {
        md.push_str("\nSeeds in each cell (the table is still being made a seed at a time):\n\n");
        per_task(&mut md, &|task, mode| {
            let seeds = seeds_of(task, mode);
            if seeds.is_empty() {
                "-".to_owned()
            } else {
                seeds
                    .iter()
                    .map(u64::to_string)
                    .collect::<Vec<_>>()
                    .join(", ")
            }
        });
    }
    md.push_str("\nSamples reached in training (mean over seeds; - : not trained):\n\n");
    per_task(&mut md, &|task, mode| {
        let trained: Vec<&Row> = rows_of(task, mode)
            .into_iter()
            .filter(|r| r.samples > 0)
            .collect();
        if trained.is_empty() {
            return "-".to_owned();
        }
        let n = trained.len() as f64;
        let mean = trained.iter().map(|r| r.samples as f64).sum::<f64>() / n;
        let minutes = trained.iter().map(|r| r.train_s).sum::<f64>() / 60.0 / n;
        format!("{mean:.0} ({minutes:.1} min)")
    });
    md.push_str(
        "\nTraining success, first fifth -> last fifth of each run's training episodes \
         (the episodes that took a step; pooled over seeds; Figure 4 rises where the \
         last fifth is above the first; offline RL's are the prior's, collecting its \
         data):\n\n",
    );
    per_task(&mut md, &|task, mode| fifths_cell(&rows_of(task, mode)));
    md.push_str(
        "\nTraining success over the whole run (the mean height of Figure 4's curve: at \
         the same samples, the method that learned faster stands higher; pooled over \
         seeds; no interval, as a run's episodes follow from one another; offline RL's \
         are the prior's):\n\n",
    );
    per_task(&mut md, &|task, mode| whole_run_cell(&rows_of(task, mode)));
    md.push_str("\nThe paper's Table 2 (real robots, hours of practice):\n\n| | Ours | Only RL | Only Prior | Offline RL |\n|---|---:|---:|---:|---:|\n");
    for (task, paper) in TASKS.iter().zip(PAPER) {
        md.push_str(&format!(
            "| {} | {}% | {}% | {}% | {}% |\n",
            task_title(task),
            paper[0],
            paper[1],
            paper[2],
            paper[3]
        ));
    }
    let failures: Vec<&Row> = rows.iter().filter(|r| r.error.is_some()).collect();
    if !failures.is_empty() {
        md.push_str("\nRuns that failed:\n\n");
        for r in failures {
            md.push_str(&format!(
                "- {} {} seed {}: {}\n",
                r.task,
                r.mode,
                r.seed,
                r.error.as_deref().unwrap_or("")
            ));
        }
    }
    md.push_str(&provenance_md(rows));
    md.push_str(&videos_md(tasks, modes, rows));
    md.push_str("\nFigures: ");
    md.push_str(
        &tasks
            .iter()
            .map(|t| format!("[{t}](figure4-{t}.png)"))
            .collect::<Vec<_>>()
            .join(", "),
    );
    md.push('\n');
    md
}

/// The first evaluation video of each method's seed 0, by task (each run's
/// `eval/videos/` has one per episode, the recording beside it).
fn videos_md(tasks: &[String], modes: &[String], rows: &[Row]) -> String {
    let link = |task: &str, mode: &str| {
        rows.iter()
            .find(|r| r.is_cell(task, mode, 0))
            .and_then(|r| r.videos.first())
            .map_or_else(|| "-".to_owned(), |v| format!("[first episode]({v})"))
    };
    if !rows.iter().any(|r| !r.videos.is_empty()) {
        return String::new();
    }
    let mut md = String::from(
        "\nEvaluation videos (seed 0, the fixed camera; blue: the goal, green: the reward \
         server's estimate, red: the last estimate while the object is not detected):\n\n| |",
    );
    for m in modes {
        md.push_str(&format!(" {} |", mode_title(m)));
    }
    md.push_str("\n|---|");
    md.push_str(&"---|".repeat(modes.len()));
    md.push('\n');
    for task in tasks {
        md.push_str(&format!("| {} |", task_title(task)));
        for mode in modes {
            md.push_str(&format!(" {} |", link(task, mode)));
        }
        md.push('\n');
    }
    md
}

/// The table's provenance in a few lines: the distinct commits (of the
/// evaluations, and of the trainings of the trained methods), clocks,
/// machines and task files of its rows.
fn provenance_md(rows: &[Row]) -> String {
    let distinct_of = |rows: &[&Row], f: &dyn Fn(&Provenance) -> String| {
        let mut v: Vec<String> = rows
            .iter()
            .filter_map(|r| r.provenance.as_ref())
            .map(f)
            .collect();
        v.sort();
        v.dedup();
        if v.is_empty() {
            "unknown".to_owned()
        } else {
            v.join("; ")
        }
    };
    let all: Vec<&Row> = rows.iter().collect();
    let trained: Vec<&Row> = rows.iter().filter(|r| r.mode != "only-prior").collect();
    let distinct = |f: &dyn Fn(&Provenance) -> String| distinct_of(&all, f);
    format!(
        "\nProvenance (every row's in `table2.json`, every run's `manifest.json` in its \
         folder under `runs/`): evaluated at commit {}; trained at commit {}; modified files: \
         {}; clock: {}; machine: {}; task files: {}.\n",
        distinct(&|p| p.commit.clone()),
        distinct_of(&trained, &|p| {
            p.train_commit.clone().unwrap_or_else(|| p.commit.clone())
        }),
        distinct(&|p| {
            if p.modified.is_empty() {
                "none".to_owned()
            } else {
                p.modified.join(", ")
            }
        }),
        distinct(&|p| p.clock.clone()),
        distinct(&|p| p.machine.clone()),
        distinct(&|p| format!(
            "{} {}",
            p.task_file,
            p.task_file_sha256.get(..12).unwrap_or(&p.task_file_sha256)
        )),
    )
}

fn cell(rows: &[&Row]) -> String {
    let Some((successes, attempts)) = pooled(rows) else {
        return if rows.is_empty() { "-" } else { "failed" }.to_owned();
    };
    let pcts: Vec<f64> = rows.iter().filter_map(|r| r.success_pct).collect();
    let mean = pcts.iter().sum::<f64>() / pcts.len() as f64;
    let (lo, hi) = wilson(successes, attempts);
    format!(
        "{mean:.0}% ({successes}/{attempts}; {:.0}-{:.0})",
        100.0 * lo,
        100.0 * hi
    )
}

/// Successes and attempts pooled over the rows that have a result; None
/// without one.
fn pooled(rows: &[&Row]) -> Option<(u64, u64)> {
    let done = rows.iter().filter(|r| r.success_pct.is_some());
    let (s, n) = done.fold((0, 0), |(s, n), r| {
        (s + r.eval_successes, n + r.eval_attempts)
    });
    (n > 0).then_some((s, n))
}

/// A weighted sum of success rates, `sum c * successes / attempts` over
/// `terms` (c, successes, attempts), with its 95 % interval by the method
/// of variance estimates recovery from each rate's Wilson interval (Zou
/// and Donner 2008; for a difference of two rates it is Newcombe's
/// square-and-add interval, Newcombe 1998, method 10).
pub(crate) fn combined(terms: &[(f64, u64, u64)]) -> (f64, f64, f64) {
    let (mut est, mut below, mut above) = (0.0, 0.0, 0.0);
    for &(c, s, n) in terms {
        let p = if n == 0 { 0.0 } else { s as f64 / n as f64 };
        let (lo, hi) = wilson(s, n);
        let (a, b) = (c * lo, c * hi);
        est += c * p;
        below += (c * p - a.min(b)).powi(2);
        above += (a.max(b) - c * p).powi(2);
    }
    (est, est - below.sqrt(), est + above.sqrt())
}

/// The mean over tasks of one weighted sum of rates per task
/// ([`combined`], each task's coefficients divided by the task count).
fn task_mean(per_task: &[Vec<(f64, u64, u64)>]) -> (f64, f64, f64) {
    let k = per_task.len() as f64;
    let terms: Vec<(f64, u64, u64)> = per_task
        .iter()
        .flatten()
        .map(|&(c, s, n)| (c / k, s, n))
        .collect();
    combined(&terms)
}

/// Ours minus another method on one task, as terms of [`combined`].
fn difference((s0, n0): (u64, u64), (s1, n1): (u64, u64)) -> Vec<(f64, u64, u64)> {
    vec![(1.0, s0, n0), (-1.0, s1, n1)]
}

/// The task count a mean covers, said when it is not every task.
fn of_tasks(k: usize, all: usize) -> String {
    if k < all {
        format!(", of {k} task{}", if k == 1 { "" } else { "s" })
    } else {
        String::new()
    }
}

/// The main table's last row: each method's success rate averaged over
/// the tasks it has a result on (each task's episodes pooled over seeds).
fn mean_row<'r>(
    tasks: &[String],
    modes: &[String],
    rows_of: &dyn Fn(&str, &str) -> Vec<&'r Row>,
) -> String {
    let mut md = String::from("| Mean over the tasks |");
    for mode in modes {
        let per_task: Vec<Vec<(f64, u64, u64)>> = tasks
            .iter()
            .filter_map(|t| pooled(&rows_of(t, mode)))
            .map(|(s, n)| vec![(1.0, s, n)])
            .collect();
        if per_task.is_empty() {
            md.push_str(" - |");
            continue;
        }
        let (m, lo, hi) = task_mean(&per_task);
        md.push_str(&format!(
            " {:.0}% ({:.0}-{:.0}{}) |",
            100.0 * m,
            100.0 * lo.max(0.0),
            100.0 * hi.min(1.0),
            of_tasks(per_task.len(), tasks.len())
        ));
    }
    md.push('\n');
    md
}

/// Ours minus each other method, in percentage points, per task and
/// averaged over the tasks both have, each with its 95 % interval
/// ([`combined`]); empty without ours or another method.
fn against_ours_md<'r>(
    tasks: &[String],
    modes: &[String],
    rows_of: &dyn Fn(&str, &str) -> Vec<&'r Row>,
) -> String {
    let others: Vec<&String> = modes.iter().filter(|m| *m != "ours").collect();
    if !modes.iter().any(|m| m == "ours") || others.is_empty() {
        return String::new();
    }
    let mut md = String::from(
        "\nOurs minus each other method, in percentage points (95 % interval of the \
         difference: Newcombe's square-and-add method from the two Wilson intervals; the \
         mean over the tasks both have, by the same method):\n\n| |",
    );
    for m in &others {
        md.push_str(&format!(" {} |", mode_title(m)));
    }
    md.push_str("\n|---|");
    md.push_str(&"---:|".repeat(others.len()));
    md.push('\n');
    let points = |(d, lo, hi): (f64, f64, f64)| {
        format!(
            "{:+.0} ({:+.0} to {:+.0})",
            100.0 * d,
            100.0 * lo,
            100.0 * hi
        )
    };
    let pair = |task: &str, other: &str| {
        Some((
            pooled(&rows_of(task, "ours"))?,
            pooled(&rows_of(task, other))?,
        ))
    };
    for task in tasks {
        md.push_str(&format!("| {} |", task_title(task)));
        for other in &others {
            let text = pair(task, other).map_or_else(
                || "-".to_owned(),
                |(ours, theirs)| points(combined(&difference(ours, theirs))),
            );
            md.push_str(&format!(" {text} |"));
        }
        md.push('\n');
    }
    if tasks.len() > 1 {
        md.push_str("| Mean over the tasks |");
        for other in &others {
            let both: Vec<Vec<(f64, u64, u64)>> = tasks
                .iter()
                .filter_map(|t| pair(t, other))
                .map(|(ours, theirs)| difference(ours, theirs))
                .collect();
            if both.is_empty() {
                md.push_str(" - |");
                continue;
            }
            md.push_str(&format!(
                " {}{} |",
                points(task_mean(&both)),
                of_tasks(both.len(), tasks.len())
            ));
        }
        md.push('\n');
    }
    md
}

/// Training success by fifths, pooled over the rows that have it:
/// "a/b -> c/d", or "-".
fn fifths_cell(rows: &[&Row]) -> String {
    let with: Vec<[(u64, u64); 2]> = rows.iter().filter_map(|r| r.train_fifths).collect();
    if with.is_empty() {
        return "-".to_owned();
    }
    let pooled = |i: usize| {
        with.iter()
            .fold((0, 0), |(s, n), f| (s + f[i].0, n + f[i].1))
    };
    let ((s0, n0), (s1, n1)) = (pooled(0), pooled(1));
    format!("{s0}/{n0} -> {s1}/{n1}")
}

/// Training success over the whole run, pooled over the rows that have
/// it: "62% (411/663)", or "-".
fn whole_run_cell(rows: &[&Row]) -> String {
    let (s, n) = rows
        .iter()
        .filter_map(|r| r.train_all)
        .fold((0, 0), |(s, n), (rs, rn)| (s + rs, n + rn));
    if n == 0 {
        return "-".to_owned();
    }
    format!("{:.0}% ({s}/{n})", 100.0 * s as f64 / n as f64)
}

/// The 95 % Wilson score interval of a success rate.
pub(crate) fn wilson(successes: u64, attempts: u64) -> (f64, f64) {
    if attempts == 0 {
        return (0.0, 1.0);
    }
    let (n, z) = (attempts as f64, 1.959_963_984_540_054);
    let p = successes as f64 / n;
    let centre = p + z * z / (2.0 * n);
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt();
    let denom = 1.0 + z * z / n;
    (
        ((centre - half) / denom).max(0.0),
        ((centre + half) / denom).min(1.0),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(mode: &str, seed: u64, result: Option<(u64, u64)>) -> Row {
        Row {
            task: "sweep".to_owned(),
            mode: mode.to_owned(),
            seed,
            samples_budget: 100,
            eval_budget: 10,
            samples: 100,
            train_s: 60.0,
            eval_attempts: result.map_or(0, |r| r.0),
            eval_successes: result.map_or(0, |r| r.1),
            success_pct: result.map(|(a, s)| 100.0 * s as f64 / a as f64),
            error: result.is_none().then(|| "boom".to_owned()),
            provenance: None,
            eval_records_sha256: None,
            videos: Vec::new(),
            train_fifths: None,
            train_all: None,
        }
    }

    #[test]
    fn the_training_fifths_pool_over_seeds() {
        let mut a = row("ours", 0, Some((10, 8)));
        let mut b = row("ours", 1, Some((10, 6)));
        assert_eq!(fifths_cell(&[&a, &b]), "-");
        a.train_fifths = Some([(1, 10), (6, 10)]);
        assert_eq!(fifths_cell(&[&a, &b]), "1/10 -> 6/10");
        b.train_fifths = Some([(2, 12), (3, 11)]);
        assert_eq!(fifths_cell(&[&a, &b]), "3/22 -> 9/21");
        assert_eq!(whole_run_cell(&[&a, &b]), "-");
        a.train_all = Some((20, 50));
        b.train_all = Some((11, 57));
        assert_eq!(whole_run_cell(&[&a, &b]), "29% (31/107)");
    }

    #[test]
    fn a_cell_averages_seeds_and_says_when_runs_failed() {
        let a = row("ours", 0, Some((10, 8)));
        let b = row("ours", 1, Some((10, 6)));
        assert_eq!(cell(&[&a, &b]), "70% (14/20; 48-85)");
        let failed = row("ours", 2, None);
        assert_eq!(cell(&[&a, &failed]), "80% (8/10; 49-94)");
        assert_eq!(cell(&[&failed]), "failed");
        assert_eq!(cell(&[]), "-");
    }

    #[test]
    fn a_table_made_a_seed_at_a_time_says_which_seeds_each_cell_holds() {
        use clap::Parser;
        let args = Args::parse_from(["experiments", "table2", "--samples", "100"]);
        let tasks = ["sweep".to_owned()];
        let modes = ["ours".to_owned(), "only-rl".to_owned()];
        let even = [
            row("ours", 0, Some((10, 8))),
            row("only-rl", 0, Some((10, 6))),
        ];
        let md = table2_md(&args, &tasks, &modes, &even);
        assert!(!md.contains("Seeds in each cell"), "{md}");
        assert_eq!(table2_json(&args, &even)["seeds"], 1);
        // Seed 2 added for ours only (`--first-seed 2`): the span is 0-2.
        let grown = [
            even[0].clone(),
            even[1].clone(),
            row("ours", 2, Some((10, 9))),
        ];
        let md = table2_md(&args, &tasks, &modes, &grown);
        assert!(md.contains("Seeds in each cell"), "{md}");
        assert!(md.contains("| Sweeping | 0, 2 | 0 |"), "{md}");
        assert!(md.contains("| Sweeping | 85% (17/20;"), "{md}");
        assert_eq!(table2_json(&args, &grown)["seeds"], 3);
        assert_eq!(seed_span(&[]), 0);
    }

    #[test]
    fn a_difference_of_rates_has_newcombes_interval() {
        // Newcombe 1998, example (a): 56/70 - 48/80 = 0.2, method 10
        // gives 0.0524 to 0.3339.
        let (d, lo, hi) = combined(&[(1.0, 56, 70), (-1.0, 48, 80)]);
        assert!((d - 0.2).abs() < 1e-12, "{d}");
        assert!(
            (lo - 0.0524).abs() < 1e-4 && (hi - 0.3339).abs() < 1e-4,
            "{lo} {hi}"
        );
        // One rate alone: its Wilson interval.
        let (p, lo, hi) = combined(&[(1.0, 8, 10)]);
        let (wl, wh) = wilson(8, 10);
        assert!((p - 0.8).abs() < 1e-12 && (lo - wl).abs() < 1e-12 && (hi - wh).abs() < 1e-12);
    }

    #[test]
    fn the_table_gives_each_methods_mean_and_ours_against_the_others() {
        use clap::Parser;
        let args = Args::parse_from(["experiments", "table2", "--samples", "100"]);
        let tasks = ["chair-tablecorner".to_owned(), "sweep".to_owned()];
        let modes = ["ours".to_owned(), "only-rl".to_owned()];
        let on = |task: &str, mut r: Row| {
            r.task = task.to_owned();
            r
        };
        let rows = [
            on("chair-tablecorner", row("ours", 0, Some((10, 10)))),
            on("chair-tablecorner", row("only-rl", 0, Some((10, 4)))),
            on("sweep", row("ours", 0, Some((10, 6)))),
            on("sweep", row("ours", 1, Some((10, 8)))),
            // Only RL's sweeping run failed: its mean covers one task.
            on("sweep", row("only-rl", 0, None)),
        ];
        let md = table2_md(&args, &tasks, &modes, &rows);
        // Ours: (100 + 70) / 2; only RL: 40 on its one task.
        assert!(md.contains("| Mean over the tasks | 85% ("), "{md}");
        assert!(md.contains(", of 1 task) |"), "{md}");
        // Ours minus only RL: +60 on the corner, nothing on sweeping, and
        // the mean over the one task both have.
        let (d, lo, hi) = combined(&[(1.0, 10, 10), (-1.0, 4, 10)]);
        let corner = format!(
            "| Chair-tablecorner | {:+.0} ({:+.0} to {:+.0}) |",
            100.0 * d,
            100.0 * lo,
            100.0 * hi
        );
        assert!(md.contains(&corner), "{corner}\n{md}");
        assert!(md.contains("| Sweeping | - |"), "{md}");
        assert!(md.contains("| Mean over the tasks | +60 ("), "{md}");
        // Without ours there is nothing to compare.
        let alone = table2_md(&args, &tasks, &modes[1..], &rows[1..2]);
        assert!(!alone.contains("Ours minus"), "{alone}");
    }

    #[test]
    fn the_wilson_interval_matches_its_textbook_values() {
        // 8 of 10: 0.490 to 0.943 (Wilson 1927, as tabulated by Newcombe 1998).
        let (lo, hi) = wilson(8, 10);
        assert!(
            (lo - 0.4902).abs() < 1e-3 && (hi - 0.9433).abs() < 1e-3,
            "{lo} {hi}"
        );
        let (lo, hi) = wilson(0, 20);
        assert!(lo == 0.0 && (hi - 0.1611).abs() < 1e-3, "{hi}");
        assert_eq!(wilson(0, 0), (0.0, 1.0));
    }
}
