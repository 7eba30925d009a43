//! A run's diagnosis: figures in `RUN/diagnose/` and a summary, from the
//! actors' episode records (`episodes-<robot>.jsonl`), the learner's
//! `episodes.csv` and `metrics.csv`. Whatever a run lacks (an evaluation
//! has no learner files) is left out and said.
//!
//! Figures, per learning robot: `ends-<robot>.png` (success and each way an
//! episode ended, % of a 20-episode window), `control-<robot>.png` (the
//! share of steps the policy took part in, and how often its action
//! saturated), `distance-<robot>.png` (the object's distance to the goal
//! per step, first fifth of the episodes against the last). From the
//! learner: `q_vs_return.png` (the critics' estimate at each episode's
//! first step against the discounted return that followed),
//! `entropy.png` (policy entropy and temperature) and `critic.png` (mean Q
//! and critic loss) against samples, and the policy's mean Q set against the
//! best return any episode earned (flagged where it cannot be right). From
//! the actors' summaries
//! (`actor-<robot>.json`, written when an actor stops): the resets asked
//! for and done, how many failed, and the interventions.

use std::path::{Path, PathBuf};

use crate::metrics::Metrics;
use crate::plot::{Curve, LineChart, PlotError, draw_lines};
use crate::record::{EndReason, EpisodeRecord, RecordsError, read_records};

/// Episodes per window of the rate figures.
const WINDOW: usize = 20;

/// Why a diagnosis could not be made.
#[derive(Debug, thiserror::Error)]
pub enum DiagnoseError {
    /// The run folder has no episode records.
    #[error(
        "{dir} holds no episode records (episodes-<robot>.jsonl): not a run folder, or a run from before the records"
    )]
    NoRecords {
        /// The folder.
        dir: PathBuf,
    },
    /// A file could not be read or written.
    #[error("{0}")]
    Io(String),
    /// The records are unreadable.
    #[error(transparent)]
    Records(#[from] RecordsError),
    /// A figure could not be drawn.
    #[error(transparent)]
    Plot(#[from] PlotError),
}

/// What `diagnose` found.
#[derive(Debug, Clone, Default)]
pub struct Diagnosis {
    /// The summary, a line each.
    pub summary: Vec<String>,
    /// The figures written.
    pub figures: Vec<PathBuf>,
}

impl Diagnosis {
    /// Draws `curves` into `png` and lists it among the figures.
    fn draw(
        &mut self,
        png: PathBuf,
        chart: &LineChart<'_>,
        curves: &[Curve],
    ) -> Result<(), PlotError> {
        draw_lines(&png, chart, curves)?;
        self.figures.push(png);
        Ok(())
    }
}

/// Per 100 episodes.
fn per_100(n: usize, of: usize) -> f64 {
    if of == 0 {
        return f64::NAN;
    }
    100.0 * n as f64 / of as f64
}

/// A file at `what` that could not be read, parsed or written.
fn io(what: &Path, e: impl std::fmt::Display) -> DiagnoseError {
    DiagnoseError::Io(format!("{}: {e}", what.display()))
}

/// Diagnoses the run in `dir`.
pub fn diagnose(dir: &Path) -> Result<Diagnosis, DiagnoseError> {
    let robots = per_robot(
        dir,
        crate::EPISODE_RECORDS_PREFIX,
        crate::EPISODE_RECORDS_SUFFIX,
    )?;
    if robots.is_empty() {
        return Err(DiagnoseError::NoRecords {
            dir: dir.to_owned(),
        });
    }
    let out = dir.join(crate::DIAGNOSE_DIR);
    std::fs::create_dir_all(&out).map_err(|e| io(&out, e))?;
    let mut d = Diagnosis::default();
    for (robot, path) in &robots {
        let records = read_records(path)?;
        robot_figures(robot, &records, &out, &mut d)?;
    }
    actor_counters(dir, &mut d)?;
    learner_figures(dir, &out, &mut d)?;
    Ok(d)
}

/// The files of `dir` named `<prefix><robot><suffix>`, with their robot,
/// in the robots' order.
fn per_robot(
    dir: &Path,
    prefix: &str,
    suffix: &str,
) -> Result<Vec<(String, PathBuf)>, DiagnoseError> {
    let mut files: Vec<(String, PathBuf)> = std::fs::read_dir(dir)
        .map_err(|e| io(dir, e))?
        .filter_map(Result::ok)
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let robot = name.strip_prefix(prefix)?.strip_suffix(suffix)?.to_owned();
            Some((robot, e.path()))
        })
        .collect();
    files.sort();
    Ok(files)
}

/// The resets, interventions, walks and prior stalls each actor's summary
/// counts: a sweeping run whose resetting robot fails to put the bag back
/// leaves it where the last episode did, near the target, and practises
/// from there; a walk that does not arrive at a pre-grasp pose is a
/// grasp failure, and three in an episode skip it.
fn actor_counters(dir: &Path, d: &mut Diagnosis) -> Result<(), DiagnoseError> {
    // An evaluation's actors write eval-<robot>.json instead.
    let mut files = per_robot(dir, crate::ACTOR_SUMMARY_PREFIX, crate::SUMMARY_SUFFIX)?;
    if files.is_empty() {
        files = per_robot(dir, crate::EVAL_SUMMARY_PREFIX, crate::SUMMARY_SUFFIX)?;
    }
    if files.is_empty() {
        d.summary.push(
            "actors: no actor-<robot>.json or eval-<robot>.json (the actors had not stopped)"
                .into(),
        );
    }
    for (robot, path) in files {
        let text = std::fs::read_to_string(&path).map_err(|e| io(&path, e))?;
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| io(&path, e))?;
        let count = |key: &str| v.get(key).and_then(serde_json::Value::as_u64).unwrap_or(0);
        let role = v.get("role").and_then(|r| r.as_str()).unwrap_or("learn");
        let (resets, failed) = (count("resets"), count("reset_failures"));
        // A learning robot counts every request (failed ones included),
        // the resetting robot the bags it put back and, apart, its failures.
        let tries = if role == "reset" {
            resets + failed
        } else {
            resets
        };
        let mut parts = Vec::new();
        if tries > 0 {
            parts.push(format!(
                "resets {tries}, failed {failed} ({:.1} per 100)",
                per_100(failed as usize, tries as usize)
            ));
        }
        if role != "reset" {
            parts.push(format!("interventions {}", count("interventions")));
        }
        // How its walks ended (summaries before this counter have none).
        if let Some(w) = v.get("walks") {
            let walk = |key: &str| w.get(key).and_then(serde_json::Value::as_u64).unwrap_or(0);
            let keys = ["arrived", "no_path", "blocked", "timed_out", "other"];
            let total: u64 = keys.iter().map(|k| walk(k)).sum();
            let failed = total - walk("arrived");
            if total > 0 {
                parts.push(format!(
                    "walks {total}, not arrived {failed} ({:.1} per 100: no path {}, blocked {}, \
                 timed out {}, other {})",
                    per_100(failed as usize, total as usize),
                    walk("no_path"),
                    walk("blocked"),
                    walk("timed_out"),
                    walk("other")
                ));
            }
        }
        if let Some(k) = v.get("prior_stalls").and_then(serde_json::Value::as_u64)
            && k > 0
        {
            parts.push(format!("prior stalls {k}"));
        }
        d.summary
            .push(format!("{robot} ({role}): {}", parts.join("; ")));
    }
    Ok(())
}

fn robot_figures(
    robot: &str,
    records: &[EpisodeRecord],
    out: &Path,
    d: &mut Diagnosis,
) -> Result<(), DiagnoseError> {
    let n = records.len();
    let count = |r: EndReason| records.iter().filter(|e| e.end == Some(r)).count();
    let failures: u64 = records.iter().map(|e| e.grasp_failures).sum();
    d.summary.push(format!("{robot}: {n} episode records"));
    for r in EndReason::ALL {
        d.summary.push(format!(
            "  {:>15}: {:>5} ({:.1} per 100 episodes)",
            r.name(),
            count(r),
            per_100(count(r), n)
        ));
    }
    d.summary.push(format!(
        "  grasp failures: {failures} ({:.1} per 100 episodes)",
        per_100(failures as usize, n)
    ));
    // Why detections were lost, by the reason's words (numbers dropped).
    let mut lost: std::collections::BTreeMap<String, usize> = Default::default();
    for e in records
        .iter()
        .filter(|e| e.end == Some(EndReason::LostDetection))
    {
        if e.lost_because.is_empty() {
            *lost.entry("nothing was detected".into()).or_default() += 1;
        }
        for why in &e.lost_because {
            let words: String = why
                .chars()
                .map(|c| {
                    if c.is_ascii_digit() || c == '.' || c == '-' {
                        '#'
                    } else {
                        c
                    }
                })
                .collect();
            *lost.entry(words).or_default() += 1;
        }
    }
    for (why, k) in &lost {
        d.summary.push(format!("  lost detection: {k} x {why}"));
    }
    let stepped = crate::record::stepped(records);
    let steps: usize = stepped.iter().map(|e| e.controllers.len()).sum();
    let policy_steps: usize = stepped.iter().map(|e| e.policy_steps()).sum();
    let (sat, comps) = stepped.iter().fold((0u64, 0u64), |(s, c), e| {
        (
            s + u64::from(e.saturated),
            c + u64::from(e.policy_components),
        )
    });
    d.summary.push(format!(
        "  steps: {steps}, the policy took part in {:.1} %, its action saturated in {:.1} % of components",
        per_100(policy_steps, steps),
        per_100(sat as usize, comps as usize)
    ));
    // Rates over windows of episodes.
    let windows: Vec<&[EpisodeRecord]> = records.chunks(WINDOW).collect();
    let x = |k: usize| ((k + 1) * WINDOW).min(n) as f64;
    let rate = |pick: &dyn Fn(&EpisodeRecord) -> bool| -> Vec<(f64, f64)> {
        windows
            .iter()
            .enumerate()
            .map(|(k, w)| (x(k), per_100(w.iter().filter(|e| pick(e)).count(), w.len())))
            .collect()
    };
    let mut ends = vec![Curve {
        name: "success".into(),
        points: rate(&|e| e.success),
    }];
    for r in EndReason::ALL
        .into_iter()
        .filter(|r| *r != EndReason::Success)
    {
        ends.push(Curve {
            name: r.name().into(),
            points: rate(&|e| e.end == Some(r)),
        });
    }
    d.draw(
        out.join(format!("ends-{robot}.png")),
        &LineChart {
            title: &format!("{robot}: how episodes ended ({WINDOW}-episode windows)"),
            x_desc: "episodes",
            y_desc: "% of the window",
            y_range: Some((0.0, 100.0)),
        },
        &ends,
    )?;
    // Per window: a count over a total, in %, where the total is not zero.
    let share = |num: &dyn Fn(&EpisodeRecord) -> u64, den: &dyn Fn(&EpisodeRecord) -> u64| {
        windows
            .iter()
            .enumerate()
            .map(|(k, w)| {
                let v = per_100(
                    w.iter().map(num).sum::<u64>() as usize,
                    w.iter().map(den).sum::<u64>() as usize,
                );
                (x(k), v)
            })
            .filter(|p| p.1.is_finite())
            .collect()
    };
    let control = vec![
        Curve {
            name: "steps the policy took part in".into(),
            points: share(&|e| e.policy_steps() as u64, &|e| {
                e.controllers.len() as u64
            }),
        },
        Curve {
            name: "policy action components saturated".into(),
            points: share(&|e| u64::from(e.saturated), &|e| {
                u64::from(e.policy_components)
            }),
        },
    ];
    d.draw(
        out.join(format!("control-{robot}.png")),
        &LineChart {
            title: &format!("{robot}: who acted ({WINDOW}-episode windows)"),
            x_desc: "episodes",
            y_desc: "%",
            y_range: Some((0.0, 100.0)),
        },
        &control,
    )?;
    // Distance to the goal by step: the first fifth against the last.
    let mean_by_step = |eps: &[&EpisodeRecord]| -> Vec<(f64, f64)> {
        let longest = eps.iter().map(|e| e.distance_m.len()).max().unwrap_or(0);
        (0..longest)
            .filter_map(|t| {
                let v: Vec<f64> = eps
                    .iter()
                    .filter_map(|e| e.distance_m.get(t).copied())
                    .collect();
                (!v.is_empty()).then(|| ((t + 1) as f64, v.iter().sum::<f64>() / v.len() as f64))
            })
            .collect()
    };
    if !stepped.is_empty() {
        let [first, last] = crate::record::first_and_last_fifth(records);
        let (first, last) = (first.as_slice(), last.as_slice());
        d.draw(
            out.join(format!("distance-{robot}.png")),
            &LineChart {
                title: &format!("{robot}: the object's distance to its goal"),
                x_desc: "step",
                y_desc: "metres (mean over episodes)",
                y_range: None,
            },
            &[
                Curve {
                    name: format!("first fifth ({} episodes)", first.len()),
                    points: mean_by_step(first),
                },
                Curve {
                    name: format!("last fifth ({} episodes)", last.len()),
                    points: mean_by_step(last),
                },
            ],
        )?;
        let final_distance = |eps: &[&EpisodeRecord]| {
            let v: Vec<f64> = eps
                .iter()
                .filter_map(|e| e.distance_m.last().copied())
                .collect();
            v.iter().sum::<f64>() / v.len().max(1) as f64
        };
        d.summary.push(format!(
            "  final distance to the goal: first fifth {:.2} m, last fifth {:.2} m; success first fifth {:.0} %, last fifth {:.0} %",
            final_distance(first),
            final_distance(last),
            per_100(first.iter().filter(|e| e.success).count(), first.len()),
            per_100(last.iter().filter(|e| e.success).count(), last.len()),
        ));
        by_goal(&stepped, d);
    }
    Ok(())
}

/// Success per goal, where the object started for it and where it ended: a
/// policy that succeeds for one goal and never for the other, practises
/// from starts unlike the evaluation's, or leaves the object turned away
/// from the goal's yaw (the next goal's start in a goal-cycle) shows here.
fn by_goal(stepped: &[&EpisodeRecord], d: &mut Diagnosis) {
    let mut goals: Vec<[f64; 3]> = Vec::new();
    for e in stepped {
        if !goals.contains(&e.goal) {
            goals.push(e.goal);
        }
    }
    for g in goals {
        let eps: Vec<&EpisodeRecord> = stepped.iter().copied().filter(|e| e.goal == g).collect();
        let successes = eps.iter().filter(|e| e.success).count();
        let at = |v: &dyn Fn(&EpisodeRecord) -> Option<f64>| {
            median(eps.iter().filter_map(|e| v(e)).collect())
        };
        d.summary.push(format!(
            "  goal [{:.2}, {:.2}, {:.2}]: {successes} of {} succeeded ({:.0} %); the object started {:.2} m and {:.2} rad from it and ended {:.2} m and {:.2} rad from it (medians)",
            g[0],
            g[1],
            g[2],
            eps.len(),
            per_100(successes, eps.len()),
            at(&|e| e.distance_m.first().copied()),
            at(&|e| e.yaw_error_rad.first().copied()),
            at(&|e| e.distance_m.last().copied()),
            at(&|e| e.yaw_error_rad.last().copied()),
        ));
    }
}

/// The last ceil(n / 5) of `v` (all of it when it has fewer than 5).
fn last_fifth<T>(v: &[T]) -> &[T] {
    &v[v.len() - v.len().div_ceil(5)..]
}

/// The median of `v` (NaN when empty).
fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        f64::midpoint(v[m - 1], v[m])
    }
}

fn learner_figures(dir: &Path, out: &Path, d: &mut Diagnosis) -> Result<(), DiagnoseError> {
    let metrics = Metrics::read(&dir.join(crate::METRICS_FILE)).ok();
    let episodes = dir.join(crate::EPISODES_FILE);
    if let Ok(m) = Metrics::read(&episodes) {
        let q = finite(&m, "transitions", "q_first");
        let ret = finite(&m, "transitions", "discounted_return");
        d.draw(
            out.join("q_vs_return.png"),
            &LineChart {
                title: "the critics' Q at each episode's first step, and the return that followed",
                x_desc: "samples (transitions)",
                y_desc: "discounted return",
                y_range: None,
            },
            &[
                Curve {
                    name: "Q estimate (first step)".into(),
                    points: q.clone(),
                },
                Curve {
                    name: "realised discounted return".into(),
                    points: ret.clone(),
                },
            ],
        )?;
        if let (Ok(qs), Ok(rs), Ok(terminal)) = (
            m.series("q_first"),
            m.series("discounted_return"),
            m.series("terminal"),
        ) {
            let pairs: Vec<(f64, f64)> = qs
                .iter()
                .zip(rs)
                .filter(|(q, _)| q.is_finite())
                .map(|(q, r)| (*q, *r))
                .collect();
            let tail = last_fifth(&pairs);
            let bias = tail.iter().map(|(q, r)| q - r).sum::<f64>() / tail.len().max(1) as f64;
            let terminal_share = per_100(
                terminal.iter().filter(|t| **t > 0.5).count(),
                terminal.len(),
            );
            d.summary.push(format!(
                "learner: {} episodes; Q minus realised return over the last fifth: {bias:.2}; {terminal_share:.0} % ended terminal (no bootstrap)",
                terminal.len()
            ));
            let best = rs
                .iter()
                .copied()
                .filter(|r| r.is_finite())
                .fold(f64::NAN, f64::max);
            if let Some(line) = metrics
                .as_ref()
                .and_then(|m| policy_q_against_data(m, best, terminal_share))
            {
                d.summary.push(line);
            }
        }
    } else {
        d.summary.push(format!(
            "no {} (an evaluation, or a run from before it)",
            crate::EPISODES_FILE
        ));
    }
    if let Some(m) = &metrics {
        for (file, title, cols) in [
            (
                "entropy.png",
                "policy entropy and temperature",
                ["entropy", "temperature"],
            ),
            (
                "critic.png",
                "mean Q of the policy's actions and critic loss",
                ["q_mean", "critic_loss"],
            ),
        ] {
            let curves: Vec<Curve> = cols
                .iter()
                .filter(|c| m.series(c).is_ok())
                .map(|c| Curve {
                    name: (*c).into(),
                    points: finite(m, "transitions", c),
                })
                .collect();
            if curves.is_empty() {
                continue;
            }
            d.draw(
                out.join(file),
                &LineChart {
                    title,
                    x_desc: "samples (transitions)",
                    y_desc: "",
                    y_range: None,
                },
                &curves,
            )?;
        }
    }
    Ok(())
}

/// The critics' mean Q of the policy's own actions over the last fifth of
/// `metrics`, against `best`, the highest discounted return any episode of
/// the run earned. When every episode ended terminal (`terminal_share`
/// 100 %), no state's value can exceed what its best episode earned, so a
/// Q above it is overestimation on actions the data do not hold: what an
/// offline learner's policy shows once it drifts off its data. `None`
/// without a finite `q_mean` or return.
fn policy_q_against_data(metrics: &Metrics, best: f64, terminal_share: f64) -> Option<String> {
    let q: Vec<f64> = metrics
        .series("q_mean")
        .ok()?
        .iter()
        .copied()
        .filter(|q| q.is_finite())
        .collect();
    if q.is_empty() || !best.is_finite() {
        return None;
    }
    let tail = last_fifth(&q);
    let q_tail = tail.iter().sum::<f64>() / tail.len() as f64;
    let mut line = format!(
        "learner: mean Q of the policy's actions over the last fifth {q_tail:.2}; the best discounted return of any episode {best:.2}"
    );
    if terminal_share >= 100.0 && q_tail > best {
        line.push_str(
            ": OVERESTIMATED (every episode ended terminal, so no value can exceed the best return; \
             the critics rate actions the data do not hold)",
        );
    }
    Some(line)
}

/// `(x, y)` of the rows where both are finite; empty when a column is missing.
fn finite(m: &Metrics, x: &str, y: &str) -> Vec<(f64, f64)> {
    m.points(x, y).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::TdEnd;

    #[test]
    fn a_run_folder_is_diagnosed_into_figures_and_a_summary() {
        let dir = std::env::temp_dir().join(format!("runfiles-diagnose-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        assert!(matches!(
            diagnose(&dir),
            Err(DiagnoseError::NoRecords { .. })
        ));
        let mut lines = String::new();
        for k in 0..50u64 {
            // Two goals, alternating; the second is never reached.
            let mut r = EpisodeRecord {
                episode: k,
                goal: if k % 2 == 0 {
                    [1.0, 1.0, 0.0]
                } else {
                    [4.0, 1.0, 3.0]
                },
                ..EpisodeRecord::default()
            };
            if k % 10 == 3 {
                r.end = Some(EndReason::Skipped);
                r.grasp_failures = 3;
            } else {
                for t in 0..8 {
                    let c = if k < 10 { "prior" } else { "policy" };
                    r.step(
                        c,
                        &[1.0, 0.2],
                        &[1.0, 0.2],
                        [2.0 - 0.1 * t as f64, 1.0, 0.0],
                        -1.0,
                    );
                }
                r.success = k % 2 == 0;
                r.end = Some(if r.success {
                    EndReason::Success
                } else {
                    EndReason::TimeLimit
                });
                r.td_end = Some(TdEnd::Terminal);
            }
            lines.push_str(&serde_json::to_string(&r).expect("json"));
            lines.push('\n');
        }
        std::fs::write(dir.join(crate::episode_records_file("spot-1")), lines).expect("write");
        std::fs::write(
            dir.join(crate::EPISODES_FILE),
            "transitions,updates,actor,episode,steps,return,discounted_return,q_first,terminal,success,prior_data\n\
             16,0,1,0,16,-5,-4.5,NaN,1,0,0\n32,10,1,1,16,-4,-3.8,-3.0,1,1,0\n",
        )
        .expect("episodes.csv");
        // The policy's actions valued above the best return of a run whose
        // every episode ended terminal.
        std::fs::write(
            dir.join(crate::METRICS_FILE),
            "transitions,q_mean,entropy\n16,NaN,NaN\n32,-1.0,-0.5\n",
        )
        .expect("metrics.csv");
        let d = diagnose(&dir).expect("diagnosis");
        let text = d.summary.join("\n");
        assert!(text.contains("actors: no actor-<robot>.json"), "{text}");
        assert!(
            text.contains(
                "mean Q of the policy's actions over the last fifth -1.00; the best discounted return of any episode -3.80: OVERESTIMATED"
            ),
            "{text}"
        );
        // An evaluation's summary stands in for the actors'.
        std::fs::write(
            dir.join(crate::eval_summary_file("spot-1")),
            r#"{"role":"learn","interventions":0,
                "walks":{"arrived":19,"no_path":1,"blocked":3,"timed_out":0,"other":0}}"#,
        )
        .expect("eval summary");
        let text = diagnose(&dir).expect("diagnosis").summary.join("\n");
        assert!(
            text.contains("spot-1 (learn): interventions 0; walks 23, not arrived 4 (17.4 per 100"),
            "{text}"
        );
        // The learning robot counts every request; the resetting robot
        // what it put back and, apart, what it failed to.
        std::fs::write(
            dir.join(crate::actor_summary_file("spot-1")),
            r#"{"role":"learn","resets":40,"reset_failures":10,"interventions":2,
                "prior_stalls":3,
                "walks":{"arrived":45,"no_path":1,"blocked":3,"timed_out":1,"other":0}}"#,
        )
        .expect("actor summary");
        std::fs::write(
            dir.join(crate::actor_summary_file("spot-2")),
            r#"{"role":"reset","resets":30,"reset_failures":10,"interventions":0}"#,
        )
        .expect("actor summary");
        let d = diagnose(&dir).expect("diagnosis");
        let text = d.summary.join("\n");
        assert!(
            text.contains(
                "spot-1 (learn): resets 40, failed 10 (25.0 per 100); interventions 2; walks 50, \
                 not arrived 5 (10.0 per 100: no path 1, blocked 3, timed out 1, other 0); \
                 prior stalls 3"
            ),
            "{text}"
        );
        assert!(
            text.contains("spot-2 (reset): resets 40, failed 10 (25.0 per 100)\n"),
            "{text}"
        );
        // A summary that is not JSON is an error that names it, and the
        // file is left as it was.
        let broken = dir.join(crate::actor_summary_file("spot-3"));
        std::fs::write(&broken, "{\"role\":").expect("broken summary");
        let err = diagnose(&dir).expect_err("a broken summary").to_string();
        assert!(err.contains("actor-spot-3.json"), "{err}");
        assert_eq!(std::fs::read(&broken).expect("kept"), b"{\"role\":");
        std::fs::remove_file(&broken).expect("remove");
        assert!(
            text.contains("skipped:     5 (10.0 per 100 episodes)"),
            "{text}"
        );
        assert!(text.contains("grasp failures: 15"), "{text}");
        // 50 episodes, 5 skipped (k = 3, 13, ..., all odd); of the 45
        // stepped, 25 to the first goal (all succeed), 20 to the second.
        assert!(
            text.contains(
                "goal [1.00, 1.00, 0.00]: 25 of 25 succeeded (100 %); the object started 1.00 m and 0.00 rad from it and ended 0.30 m"
            ),
            "{text}"
        );
        assert!(
            text.contains(
                "goal [4.00, 1.00, 3.00]: 0 of 20 succeeded (0 %); the object started 2.00 m and 3.00 rad from it and ended 2.70 m and 3.00 rad from it"
            ),
            "{text}"
        );
        assert!(
            text.contains("Q minus realised return over the last fifth: 0.80"),
            "{text}"
        );
        for f in [
            "ends-spot-1.png",
            "control-spot-1.png",
            "distance-spot-1.png",
            "q_vs_return.png",
        ] {
            let png = dir.join(crate::DIAGNOSE_DIR).join(f);
            assert!(d.figures.contains(&png), "{f} missing from {:?}", d.figures);
            let bytes = std::fs::read(&png).expect("png");
            assert_eq!(bytes.get(1..4), Some(b"PNG".as_slice()), "{f}");
        }
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn the_policys_q_is_flagged_only_above_what_terminal_episodes_earned() {
        let csv = |q: &str| {
            Metrics::parse(
                Path::new("metrics.csv"),
                &format!("transitions,q_mean\n1,NaN\n2,{q}\n3,{q}\n4,{q}\n5,{q}\n6,{q}\n"),
            )
            .expect("metrics")
        };
        let flagged = |m: &Metrics, best: f64, terminal: f64| {
            policy_q_against_data(m, best, terminal).map(|l| l.contains("OVERESTIMATED"))
        };
        // Over the last fifth (one of five finite rows), 20 against a best of 9.8.
        assert_eq!(flagged(&csv("20.0"), 9.8, 100.0), Some(true));
        let line = policy_q_against_data(&csv("20.0"), 9.8, 100.0).expect("line");
        assert!(
            line.contains("last fifth 20.00; the best discounted return of any episode 9.80"),
            "{line}"
        );
        // Below the best, or with bootstrapped ends (a value may then exceed
        // any one episode's return): reported, not flagged.
        assert_eq!(flagged(&csv("7.0"), 9.8, 100.0), Some(false));
        assert_eq!(flagged(&csv("20.0"), 9.8, 60.0), Some(false));
        // Nothing to compare: no line.
        assert_eq!(flagged(&csv("NaN"), 9.8, 100.0), None);
        assert_eq!(flagged(&csv("20.0"), f64::NAN, 100.0), None);
    }
}
