//! `nbv report`: merges results files (shards) into tables shaped like the paper's and plots.

use std::collections::{BTreeMap, HashSet};
use std::fmt::Write as _;
use std::io::{BufRead, BufReader};
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;

use crate::experiment::TrialLine;
use crate::plot::{line_chart, Series};

/// Options of `nbv report`.
#[derive(Args, Debug, Clone)]
pub struct ReportArgs {
    /// Results files (JSON lines from `nbv experiment`; shards are merged, duplicates dropped).
    #[arg(required = true)]
    pub results: Vec<PathBuf>,
    /// Directory for the Markdown, CSV and PNG outputs.
    #[arg(long, default_value = "results/report")]
    pub out: PathBuf,
}

/// Mean and standard error of a sample.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Stat {
    /// Mean.
    pub mean: f64,
    /// Standard error of the mean.
    pub se: f64,
    /// Sample size.
    pub n: usize,
}

impl Stat {
    /// Mean and standard error of `v` (NaN mean when empty).
    pub fn of(v: &[f64]) -> Stat {
        let n = v.len();
        if n == 0 {
            return Stat { mean: f64::NAN, se: f64::NAN, n };
        }
        let mean = v.iter().sum::<f64>() / n as f64;
        let var = if n > 1 { v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64 } else { 0.0 };
        Stat { mean, se: (var / n as f64).sqrt(), n }
    }
}

/// A metric of the tables: name, unit label, how to read it from a trial's view, and which way
/// is better.
struct Metric {
    key: &'static str,
    title: &'static str,
    higher_is_better: bool,
    decimals: usize,
}

const METRICS: [Metric; 6] = [
    Metric { key: "roi_coverage", title: "ROI coverage (%) ↑", higher_is_better: true, decimals: 1 },
    Metric { key: "f1", title: "F1-score of 3D node reconstruction (%) ↑", higher_is_better: true, decimals: 1 },
    Metric {
        key: "utility_calls",
        title: "Number of utility (ray-tracing) calls ↓",
        higher_is_better: false,
        decimals: 0,
    },
    Metric { key: "trajectory_m", title: "Trajectory distance (m) ↓", higher_is_better: false, decimals: 2 },
    Metric { key: "recall", title: "Recall of occluded node detection (%) ↑", higher_is_better: true, decimals: 1 },
    Metric { key: "sigma", title: "σ of 3D node position (m × 10⁻²) ↓", higher_is_better: false, decimals: 2 },
];

/// Per-view statistic of `metric` over the trials of one planner.
fn metric_stat(trials: &[&TrialLine], metric: &str, view: usize) -> Stat {
    match metric {
        "recall" => {
            // Among trials whose target was undetected at view 0: detected by view `view`.
            let hits: Vec<f64> = trials
                .iter()
                .filter(|t| t.initially_undetected)
                .filter_map(|t| t.views.get(view))
                .map(|v| if v.target_detected { 100.0 } else { 0.0 })
                .collect();
            Stat::of(&hits)
        }
        "sigma" => {
            let s: Vec<f64> =
                trials.iter().filter_map(|t| t.views.get(view)?.target_sigma_m).map(|s| s * 100.0).collect();
            Stat::of(&s)
        }
        _ => {
            let v: Vec<f64> = trials
                .iter()
                .filter_map(|t| t.views.get(view))
                .map(|v| match metric {
                    "roi_coverage" => v.roi_coverage,
                    "f1" => v.f1,
                    "utility_calls" => v.utility_calls as f64,
                    "trajectory_m" => v.trajectory_m,
                    _ => f64::NAN,
                })
                .collect();
            Stat::of(&v)
        }
    }
}

/// Reads and de-duplicates trial lines from all files.
fn load(paths: &[PathBuf]) -> Result<Vec<TrialLine>> {
    let mut seen = HashSet::new();
    let mut out = Vec::new();
    for p in paths {
        let f = std::fs::File::open(p).with_context(|| format!("cannot read {}", p.display()))?;
        for (i, line) in BufReader::new(f).lines().enumerate() {
            let line = line?;
            if line.trim().is_empty() {
                continue;
            }
            match serde_json::from_str::<TrialLine>(&line) {
                Ok(t) => {
                    if seen.insert(t.key()) {
                        out.push(t);
                    }
                }
                Err(e) => eprintln!("warning: {}:{}: skipping an unreadable line ({e})", p.display(), i + 1),
            }
        }
    }
    if out.is_empty() {
        bail!("no trials in the given results files");
    }
    Ok(out)
}

const PLANNER_ORDER: [&str; 4] = ["gradient", "sampling", "random", "scripted"];
const COLORS: [[u8; 3]; 4] = [[31, 119, 180], [255, 127, 14], [120, 120, 120], [44, 160, 44]];

fn display_name(p: &str) -> &str {
    match p {
        "gradient" => "GradientNBV",
        "sampling" => "SamplingNBV",
        "random" => "Random",
        other => other,
    }
}

/// Everything `nbv report` computes for one experiment.
pub struct ExperimentReport {
    /// Markdown tables.
    pub markdown: String,
    /// CSV rows.
    pub csv: String,
}

/// Builds the tables of one experiment.
pub fn tables(experiment: &str, trials: &[TrialLine]) -> ExperimentReport {
    let mut by_planner: BTreeMap<usize, (&str, Vec<&TrialLine>)> = BTreeMap::new();
    for t in trials.iter().filter(|t| t.experiment == experiment) {
        let order = PLANNER_ORDER.iter().position(|p| *p == t.planner).unwrap_or(PLANNER_ORDER.len());
        by_planner.entry(order).or_insert((t.planner.as_str(), Vec::new())).1.push(t);
    }
    let max_view = trials.iter().filter(|t| t.experiment == experiment).map(|t| t.views.len()).max().unwrap_or(1) - 1;
    let views: Vec<usize> = if experiment == "occlusion" {
        let mut v: Vec<usize> = (0..=4).map(|i| i * max_view / 4).collect();
        v.dedup();
        v
    } else {
        (0..=max_view).collect()
    };
    let metrics: Vec<&Metric> = if experiment == "occlusion" {
        METRICS.iter().filter(|m| ["roi_coverage", "utility_calls", "trajectory_m"].contains(&m.key)).collect()
    } else {
        METRICS.iter().collect()
    };
    let mut md = String::new();
    let counts: Vec<String> = by_planner.values().map(|(p, t)| format!("{} {}", display_name(p), t.len())).collect();
    let _ = writeln!(md, "### Experiment `{experiment}` — trials per planner: {}\n", counts.join(", "));
    if let Some((_, ts)) = by_planner.values().next() {
        let occluded = ts.iter().filter(|t| t.initially_undetected).count();
        let _ = writeln!(md, "Target occluded and undetected in view 0: {occluded} of {} trials.\n", ts.len());
    }
    let mut csv = String::from("experiment,planner,metric,view,mean,se,n\n");
    for m in metrics {
        let _ = writeln!(md, "**{}** (mean ± standard error; best in bold)\n", m.title);
        let _ = writeln!(md, "| # views | {} |", views.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(" | "));
        let _ = writeln!(md, "|---|{}", "---|".repeat(views.len()));
        let stats: Vec<(&str, Vec<Stat>)> = by_planner
            .values()
            .map(|(p, ts)| (*p, views.iter().map(|&v| metric_stat(ts, m.key, v)).collect()))
            .collect();
        for (p, row) in &stats {
            let cells: Vec<String> = row
                .iter()
                .enumerate()
                .map(|(c, s)| {
                    if !s.mean.is_finite() {
                        return "–".into();
                    }
                    let col: Vec<f64> = stats.iter().map(|(_, r)| r[c].mean).filter(|x| x.is_finite()).collect();
                    let best = if m.higher_is_better {
                        col.iter().cloned().fold(f64::MIN, f64::max)
                    } else {
                        col.iter().cloned().fold(f64::MAX, f64::min)
                    };
                    let text = format!("{:.*} ± {:.*}", m.decimals, s.mean, m.decimals, s.se);
                    if (s.mean - best).abs() < 1e-12 && col.len() > 1 {
                        format!("**{text}**")
                    } else {
                        text
                    }
                })
                .collect();
            let _ = writeln!(md, "| {} | {} |", display_name(p), cells.join(" | "));
            for (v, s) in views.iter().zip(row) {
                let _ = writeln!(csv, "{experiment},{p},{},{v},{},{},{}", m.key, s.mean, s.se, s.n);
            }
        }
        md.push('\n');
    }
    ExperimentReport { markdown: md, csv }
}

/// Runs `nbv report`.
pub fn run(args: ReportArgs) -> Result<()> {
    let trials = load(&args.results)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let mut experiments: Vec<&str> = trials.iter().map(|t| t.experiment.as_str()).collect();
    experiments.sort();
    experiments.dedup();
    for exp in experiments {
        let r = tables(exp, &trials);
        println!("{}", r.markdown);
        std::fs::write(args.out.join(format!("{exp}.md")), &r.markdown)?;
        std::fs::write(args.out.join(format!("{exp}.csv")), &r.csv)?;
        plots(exp, &trials, &args.out)?;
        println!("wrote {}/{exp}.md, .csv and PNG plots", args.out.display());
    }
    Ok(())
}

/// Coverage, F1 and recall against views with 95 % bands, and one trajectory per planner.
fn plots(experiment: &str, trials: &[TrialLine], out: &std::path::Path) -> Result<()> {
    let mut by_planner: BTreeMap<usize, (&str, Vec<&TrialLine>)> = BTreeMap::new();
    for t in trials.iter().filter(|t| t.experiment == experiment) {
        let order = PLANNER_ORDER.iter().position(|p| *p == t.planner).unwrap_or(PLANNER_ORDER.len());
        by_planner.entry(order).or_insert((t.planner.as_str(), Vec::new())).1.push(t);
    }
    let max_view = by_planner.values().flat_map(|(_, ts)| ts.iter().map(|t| t.views.len())).max().unwrap_or(1) - 1;
    for (key, title, ylabel) in [
        ("roi_coverage", "ROI COVERAGE", "%"),
        ("f1", "F1 OF NODE RECONSTRUCTION", "%"),
        ("recall", "OCCLUDED NODE RECALL", "%"),
    ] {
        let series: Vec<Series> = by_planner
            .iter()
            .map(|(order, (p, ts))| {
                let stats: Vec<Stat> = (0..=max_view).map(|v| metric_stat(ts, key, v)).collect();
                let y: Vec<f64> = stats.iter().map(|s| if s.mean.is_finite() { s.mean } else { 0.0 }).collect();
                let se: Vec<f64> = stats.iter().map(|s| if s.se.is_finite() { s.se } else { 0.0 }).collect();
                Series {
                    label: display_name(p).to_string(),
                    color: COLORS[(*order).min(3)],
                    x: (0..=max_view).map(|v| v as f64).collect(),
                    // 95 % normal-approximation band, clipped to the 0–100 % a percentage can take.
                    band: Some((
                        y.iter().zip(&se).map(|(m, s)| (m - 1.96 * s).max(0.0)).collect(),
                        y.iter().zip(&se).map(|(m, s)| (m + 1.96 * s).min(100.0)).collect(),
                    )),
                    y,
                }
            })
            .collect();
        line_chart(
            &out.join(format!("{experiment}-{key}.png")),
            &format!("{title} ({experiment})"),
            "VIEWS",
            ylabel,
            &series,
            true,
        )?;
    }
    // Camera trajectories (y–z, as seen from the robot) of the lowest-numbered trial.
    let series: Vec<Series> = by_planner
        .iter()
        .filter_map(|(order, (p, ts))| {
            let t = ts.iter().min_by_key(|t| t.trial)?;
            Some(Series {
                label: format!("{} (TRIAL {})", display_name(p), t.trial),
                color: COLORS[(*order).min(3)],
                x: t.views.iter().map(|v| v.camera_m[1]).collect(),
                y: t.views.iter().map(|v| v.camera_m[2]).collect(),
                band: None,
            })
        })
        .collect();
    line_chart(
        &out.join(format!("{experiment}-trajectories.png")),
        &format!("CAMERA TRAJECTORIES ({experiment})"),
        "Y (M)",
        "Z (M)",
        &series,
        true,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn standard_error_of_a_known_sample() {
        let s = Stat::of(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(s.mean, 2.5);
        assert!((s.se - (1.6666666666666667f64 / 4.0).sqrt()).abs() < 1e-12);
        assert!(Stat::of(&[]).mean.is_nan());
    }
}
