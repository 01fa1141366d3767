//! `nbv report`: merges results files (shards) into tables shaped like the paper's, set beside
//! the paper's numbers, and figures.

pub mod ablation;
pub mod anytime;
pub mod figures;
pub mod palette;
pub mod paper;
pub mod plant_scans;
pub mod table;

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;

use nalgebra::Vector3;

use crate::planners::{PlannerRegistry, PlannerRegistryExt};
pub(crate) use crate::report::palette::Palette;
use nbv_sim::registry::Reference;

use crate::experiments::{ExperimentKind, TrialLine};
use crate::report::figures::{
    metric_figure, trajectory_figure, CameraPath, Curve, MetricFigure, SceneSketch, TrajectoryFigure,
};

/// Options of `nbv report`.
#[derive(Args, Debug, Clone)]
pub struct ReportArgs {
    /// Results files (JSON lines from `nbv experiment`; shards are merged, duplicates dropped).
    #[arg(required = true)]
    pub results: Vec<PathBuf>,
    /// Directory for the Markdown tables, the CSV and the figures (SVG and PNG).
    #[arg(long, default_value = "results/report")]
    pub out: PathBuf,
    /// Also rewrite the generated result tables in this Markdown file (the blocks between
    /// `<!-- nbv report: <experiment> begin -->` and `<!-- nbv report: <experiment> end -->`,
    /// e.g. the README's), leaving everything else as it is.
    #[arg(long, value_name = "FILE")]
    pub readme: Option<PathBuf>,
    /// Trial whose camera paths the trajectory figure shows (default: the first trial every
    /// planner ran whose target was hidden in view 0).
    #[arg(long, value_name = "N")]
    pub trajectory_trial: Option<usize>,
}

/// Mean and standard error of a sample.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Stat {
    /// Mean.
    pub mean: f64,
    /// Standard error of the mean (NaN below two samples: one value says nothing of its spread).
    pub se: f64,
    /// Sample size.
    pub n: usize,
}

impl Stat {
    /// Mean and standard error of `v` (NaN mean when empty, NaN standard error below two values).
    pub fn of(v: &[f64]) -> Stat {
        let n = v.len();
        if n == 0 {
            return Stat { mean: f64::NAN, se: f64::NAN, n };
        }
        let mean = v.iter().sum::<f64>() / n as f64;
        if n == 1 {
            return Stat { mean, se: f64::NAN, n };
        }
        let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        Stat { mean, se: (var / n as f64).sqrt(), n }
    }

    /// Mean and standard error multiplied by `k` (a change of unit).
    pub fn scaled(self, k: f64) -> Stat {
        Stat { mean: k * self.mean, se: k * self.se, ..self }
    }

    /// "mean ± SE" to `decimals` places, "mean ± –" when the standard error is undefined.
    pub fn pm(&self, decimals: usize) -> String {
        format!("{:.decimals$} ± {}", self.mean, se_text(self.se, decimals))
    }

    /// As [`Stat::pm`] with the mean's sign always shown (for differences).
    pub fn pm_signed(&self, decimals: usize) -> String {
        format!("{:+.decimals$} ± {}", self.mean, se_text(self.se, decimals))
    }

    /// Half-width of the mean's 95 % confidence interval: Student's t for n − 1 degrees of
    /// freedom times the standard error (NaN below two samples).
    pub fn ci95_half_width(&self) -> f64 {
        if self.n < 2 {
            return f64::NAN;
        }
        student_t_975(self.n - 1) * self.se
    }
}

/// A standard error to `decimals` places, "–" when it is undefined (NaN).
fn se_text(se: f64, decimals: usize) -> String {
    if se.is_nan() {
        "–".to_string()
    } else {
        format!("{se:.decimals$}")
    }
}

/// The 0.975 quantile of Student's t with `df` degrees of freedom (`df` ≥ 1).
///
/// Tabulated to four significant digits up to 30 degrees of freedom; above, the Cornish–Fisher
/// expansion around the normal quantile, whose error there is below 1e-4.
pub fn student_t_975(df: usize) -> f64 {
    const TABLE: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
        2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
    ];
    assert!(df >= 1, "Student's t needs at least one degree of freedom");
    if df <= TABLE.len() {
        return TABLE[df - 1];
    }
    let (z, v) = (1.959_963_985_f64, df as f64);
    let (z3, z5, z7) = (z * z * z, z.powi(5), z.powi(7));
    z + (z3 + z) / (4.0 * v)
        + (5.0 * z5 + 16.0 * z3 + 3.0 * z) / (96.0 * v * v)
        + (3.0 * z7 + 19.0 * z5 + 17.0 * z3 - 15.0 * z) / (384.0 * v * v * v)
}

/// A per-view metric of the reports: what tables, figures and the paper's tables are keyed by.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, strum::EnumIter, strum::IntoStaticStr)]
#[strum(serialize_all = "snake_case")]
pub enum MetricKey {
    /// ROI coverage (%).
    RoiCoverage,
    /// F1-score of the 3D node reconstruction (%).
    F1,
    /// Utility calls so far.
    UtilityCalls,
    /// The camera's path so far (m).
    TrajectoryM,
    /// For a trial whose target was hidden at view 0: detected by this view (100 or 0).
    Recall,
    /// σ of the target's position estimate (cm), where it has a track.
    Sigma,
    /// Ticks in which the arm touched the plant so far, where counted.
    SceneContactTicks,
    /// Plant parts the arm has touched so far, each once, where counted.
    ScenePartsTouched,
}

impl MetricKey {
    /// The key in results tables, figure file names and the paper's tables (`roi_coverage`).
    pub fn key(self) -> &'static str {
        self.into()
    }

    /// The title its table carries: name, unit and which way is better.
    pub fn title(self) -> &'static str {
        match self {
            MetricKey::RoiCoverage => "ROI coverage (%) ↑",
            MetricKey::F1 => "F1-score of 3D node reconstruction (%) ↑",
            MetricKey::UtilityCalls => "Number of utility (ray-tracing) calls ↓",
            MetricKey::TrajectoryM => "Trajectory distance (m) ↓",
            MetricKey::Recall => "Recall of occluded node detection (%) ↑",
            MetricKey::Sigma => "σ of 3D node position (m × 10⁻²) ↓",
            MetricKey::SceneContactTicks => {
                "Ticks in which the arm touches the plant, 50 ms each (results since it is counted) ↓"
            }
            MetricKey::ScenePartsTouched => {
                "Plant parts the arm has touched, each once (results since it is counted) ↓"
            }
        }
    }

    /// True when a larger value is better (the table's bold marks the largest mean).
    pub fn higher_is_better(self) -> bool {
        matches!(self, MetricKey::RoiCoverage | MetricKey::F1 | MetricKey::Recall)
    }

    /// Decimals the tables print it with.
    pub fn decimals(self) -> usize {
        match self {
            MetricKey::UtilityCalls => 0,
            MetricKey::RoiCoverage | MetricKey::F1 | MetricKey::Recall => 1,
            MetricKey::SceneContactTicks | MetricKey::ScenePartsTouched => 1,
            MetricKey::TrajectoryM | MetricKey::Sigma => 2,
        }
    }

    /// Trial `t`'s value at `view`, in the unit the tables print; `None` where the trial has
    /// none (no such view, a target seen from view 0 for recall, no track for σ, a count
    /// older results lack).
    pub fn of(self, t: &TrialLine, view: usize) -> Option<f64> {
        let v = t.views.get(view)?;
        match self {
            MetricKey::RoiCoverage => Some(v.roi_coverage),
            MetricKey::F1 => Some(v.f1),
            MetricKey::UtilityCalls => Some(v.utility_calls as f64),
            MetricKey::TrajectoryM => Some(v.trajectory_m),
            MetricKey::Recall => t.initially_undetected.then_some(if v.target_detected { 100.0 } else { 0.0 }),
            MetricKey::Sigma => v.target_sigma_m.map(|s| s * 100.0),
            MetricKey::SceneContactTicks => v.scene_contact_ticks.map(f64::from),
            MetricKey::ScenePartsTouched => v.scene_parts_touched.map(f64::from),
        }
    }
}

/// Per-view statistic of `metric` over the trials of one planner (those that have a value).
pub(crate) fn metric_stat(trials: &[&TrialLine], metric: MetricKey, view: usize) -> Stat {
    let values: Vec<f64> = trials.iter().filter_map(|t| metric.of(t, view)).collect();
    Stat::of(&values)
}

/// Reads and de-duplicates trial lines from all files.
pub(crate) fn load(paths: &[PathBuf]) -> Result<Vec<TrialLine>> {
    load_keyed(paths, TrialLine::key)
}

/// Reads trial lines from all files, keeping the first of those with the same `key`, in trial
/// order (experiment, seed, subset, trial, planner): whatever order shards finished and files
/// were given in, every mean is summed in the same order, so merged shards report the same
/// bits as one file.
pub(crate) fn load_keyed<K: std::hash::Hash + Eq>(
    paths: &[PathBuf],
    key: impl Fn(&TrialLine) -> K,
) -> Result<Vec<TrialLine>> {
    let mut out = crate::experiments::batch::read_lines(paths, TrialLine::parse, key)?;
    if out.is_empty() {
        bail!("no trials in the given results files");
    }
    // A planner's mean over two fidelities would be neither's: the numbers do not compare.
    let fidelities: std::collections::BTreeSet<&str> = out.iter().map(|t| t.fidelity.name()).collect();
    if fidelities.len() > 1 {
        return Err(crate::error::invalid_input(format!(
            "the results mix fidelities ({}): report one fidelity at a time",
            fidelities.into_iter().collect::<Vec<_>>().join(", ")
        )));
    }
    // Stable, so lines with equal positions (variants of one planner) keep their file order.
    out.sort_by(|a, b| {
        (a.experiment.name(), a.seed, a.quick, a.trial, a.planner.as_str()).cmp(&(
            b.experiment.name(),
            b.seed,
            b.quick,
            b.trial,
            b.planner.as_str(),
        ))
    });
    Ok(out)
}

/// One experiment's trials grouped by planner, in report order.
fn by_planner<'t>(
    registry: &PlannerRegistry,
    experiment: ExperimentKind,
    trials: &'t [TrialLine],
) -> Vec<(&'t str, Vec<&'t TrialLine>)> {
    let mut groups: BTreeMap<(usize, &str), Vec<&TrialLine>> = BTreeMap::new();
    for t in trials.iter().filter(|t| t.experiment == experiment) {
        groups.entry((registry.table_order(t.planner.as_str()), t.planner.as_str())).or_default().push(t);
    }
    groups.into_iter().map(|((_, p), ts)| (p, ts)).collect()
}

/// The last view index any trial of the groups reached.
fn last_view(groups: &[(&str, Vec<&TrialLine>)]) -> usize {
    groups.iter().flat_map(|(_, ts)| ts.iter().map(|t| t.views.len())).max().unwrap_or(1) - 1
}

/// Everything `nbv report` computes for one experiment.
pub struct ExperimentReport {
    /// Markdown tables (mean ± standard error, the paper's value beside ours).
    pub markdown: String,
    /// The compact table beside the paper's, for the README.
    pub summary: String,
    /// The tables against the floors and the ceiling (empty when none of them ran), for the
    /// results page's `references-<experiment>` block.
    pub references: String,
    /// CSV rows (experiment, planner, metric, view, mean, se, n, paper).
    pub csv: String,
}

/// The metrics and views a table of `experiment` shows.
fn table_layout(experiment: ExperimentKind, max_view: usize) -> (Vec<MetricKey>, Vec<usize>) {
    use strum::IntoEnumIterator;
    if experiment == ExperimentKind::Occlusion {
        let mut v: Vec<usize> = (0..=4).map(|i| i * max_view / 4).collect();
        v.dedup();
        (vec![MetricKey::RoiCoverage, MetricKey::UtilityCalls, MetricKey::TrajectoryM], v)
    } else {
        (MetricKey::iter().collect(), (0..=max_view).collect())
    }
}

/// A number with the metric's decimals.
fn fmt(m: MetricKey, x: f64) -> String {
    format!("{:.*}", m.decimals(), x)
}

/// Builds the tables of one experiment, its planners named and ordered by `registry`.
pub fn tables(
    registry: &PlannerRegistry,
    experiment: ExperimentKind,
    trials: &[TrialLine],
) -> Result<ExperimentReport> {
    let groups = by_planner(registry, experiment, trials);
    let max_view = last_view(&groups);
    let (metrics, views) = table_layout(experiment, max_view);
    let mut md = String::new();
    let counts: Vec<String> = groups.iter().map(|(p, t)| format!("{} {}", registry.display_name(p), t.len())).collect();
    let _ = writeln!(md, "### Experiment `{experiment}` — trials per planner: {}\n", counts.join(", "));
    if let Some((_, ts)) = groups.first() {
        let occluded = ts.iter().filter(|t| t.initially_undetected).count();
        let _ = writeln!(md, "Target occluded and undetected in view 0: {occluded} of {} trials.\n", ts.len());
    }
    if !crate::report::paper::table(experiment).is_empty() {
        let _ = writeln!(md, "The paper's value (Burusa et al., ICRA 2024) in parentheses where it reports one.\n");
    }
    let marks: Vec<String> = groups
        .iter()
        .filter_map(|(p, _)| {
            let info = registry.get(p)?;
            let role = if info.reads_ground_truth {
                "reads the ground truth: a ceiling, not a planner"
            } else if info.reference_for.iter().any(|r| matches!(r, Reference::Floor | Reference::LocalFloor)) {
                "reads no map: a floor"
            } else {
                return None;
            };
            Some(format!("{} {role}", info.display_name))
        })
        .collect();
    if !marks.is_empty() {
        let _ = writeln!(md, "References: {}.\n", marks.join("; "));
    }
    let mut csv = csv::Writer::from_writer(Vec::new());
    csv.write_record(["experiment", "planner", "metric", "view", "mean", "se", "n", "paper"])?;
    for &m in &metrics {
        let _ = writeln!(md, "**{}** (mean ± standard error; best in bold)\n", m.title());
        let _ = writeln!(md, "| # views | {} |", views.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(" | "));
        let _ = writeln!(md, "|---|{}", "---|".repeat(views.len()));
        let stats: Vec<(&str, Vec<Stat>)> =
            groups.iter().map(|(p, ts)| (*p, views.iter().map(|&v| metric_stat(ts, m, v)).collect())).collect();
        for (p, row) in &stats {
            let cells: Vec<String> = row
                .iter()
                .enumerate()
                .map(|(c, s)| {
                    let paper = crate::report::paper::value(experiment, m, p, views[c]);
                    let paper = paper.map(|x| format!(" ({})", fmt(m, x))).unwrap_or_default();
                    if !s.mean.is_finite() {
                        return format!("–{paper}");
                    }
                    let col: Vec<f64> = stats.iter().map(|(_, r)| r[c].mean).filter(|x| x.is_finite()).collect();
                    let best = if m.higher_is_better() {
                        col.iter().cloned().fold(f64::MIN, f64::max)
                    } else {
                        col.iter().cloned().fold(f64::MAX, f64::min)
                    };
                    let text = s.pm(m.decimals());
                    if (s.mean - best).abs() < 1e-12 && col.len() > 1 {
                        format!("**{text}**{paper}")
                    } else {
                        format!("{text}{paper}")
                    }
                })
                .collect();
            let _ = writeln!(md, "| {} | {} |", registry.display_name(p), cells.join(" | "));
            for (v, s) in views.iter().zip(row) {
                let paper =
                    crate::report::paper::value(experiment, m, p, *v).map(|x| x.to_string()).unwrap_or_default();
                csv.write_record([
                    experiment.name(),
                    p,
                    m.key(),
                    &v.to_string(),
                    &s.mean.to_string(),
                    // Empty where undefined (one trial), as CSV readers take a missing value.
                    &if s.se.is_nan() { String::new() } else { s.se.to_string() },
                    &s.n.to_string(),
                    &paper,
                ])?;
            }
        }
        md.push('\n');
    }
    let references = anytime::tables(registry, experiment, &groups);
    md.push_str(&references);
    let csv = String::from_utf8(csv.into_inner().map_err(|e| anyhow::anyhow!("{e}"))?)?;
    Ok(ExperimentReport { markdown: md, summary: summary(registry, experiment, &groups, max_view), references, csv })
}

/// The README's compact table: selected views of each metric, ours with the paper's value in
/// parentheses.
fn summary(
    registry: &PlannerRegistry,
    experiment: ExperimentKind,
    groups: &[(&str, Vec<&TrialLine>)],
    max_view: usize,
) -> String {
    let columns: Vec<(MetricKey, usize)> = if experiment == ExperimentKind::Occlusion {
        let q = |k: usize| k * max_view / 4;
        vec![
            (MetricKey::RoiCoverage, 0),
            (MetricKey::RoiCoverage, q(1)),
            (MetricKey::RoiCoverage, q(2)),
            (MetricKey::RoiCoverage, max_view),
            (MetricKey::UtilityCalls, max_view),
            (MetricKey::TrajectoryM, q(1)),
            (MetricKey::TrajectoryM, max_view),
        ]
    } else {
        let last = max_view;
        let mut c = vec![
            (MetricKey::RoiCoverage, 0),
            (MetricKey::RoiCoverage, 1.min(last)),
            (MetricKey::RoiCoverage, 3.min(last)),
        ];
        c.extend([
            (MetricKey::RoiCoverage, last),
            (MetricKey::F1, 0),
            (MetricKey::F1, 1.min(last)),
            (MetricKey::F1, last),
            (MetricKey::UtilityCalls, last),
        ]);
        c.extend([
            (MetricKey::TrajectoryM, 1.min(last)),
            (MetricKey::TrajectoryM, last),
            (MetricKey::Recall, 1.min(last)),
            (MetricKey::Recall, 2.min(last)),
        ]);
        c.extend([(MetricKey::Recall, last), (MetricKey::Sigma, 0), (MetricKey::Sigma, last)]);
        c
    };
    let short = |key: MetricKey| match key {
        MetricKey::RoiCoverage => "coverage %",
        MetricKey::F1 => "F1 %",
        MetricKey::UtilityCalls => "calls",
        MetricKey::TrajectoryM => "trajectory m",
        MetricKey::Recall => "occl. recall %",
        MetricKey::Sigma => "σ cm",
        MetricKey::SceneContactTicks => "contact ticks",
        MetricKey::ScenePartsTouched => "parts touched",
    };
    let mut md = String::new();
    let mut last_key = None;
    let heads: Vec<String> = columns
        .iter()
        .map(|&(k, v)| {
            let h = if Some(k) == last_key { format!("@{v}") } else { format!("{} @{v}", short(k)) };
            last_key = Some(k);
            h
        })
        .collect();
    let n = groups.first().map_or(0, |(_, t)| t.len());
    let _ = writeln!(md, "{n} trials per planner, {max_view} views; ours, the paper's in parentheses.\n");
    let _ = writeln!(md, "| | {} |", heads.join(" | "));
    let _ = writeln!(md, "|---|{}", "---|".repeat(columns.len()));
    for (p, ts) in groups {
        let cells: Vec<String> = columns
            .iter()
            .map(|&(k, v)| {
                let m = k;
                let s = metric_stat(ts, k, v);
                let ours = if s.mean.is_finite() { fmt(m, s.mean) } else { "–".into() };
                let paper = crate::report::paper::value(experiment, k, p, v).map_or_else(
                    || if crate::report::paper::has_planner(experiment, p) { " (–)".into() } else { String::new() },
                    |x| format!(" ({})", fmt(m, x)),
                );
                format!("{ours}{paper}")
            })
            .collect();
        let _ = writeln!(md, "| {} | {} |", registry.display_name(p), cells.join(" | "));
    }
    md
}

/// The README's headline block (`<!-- nbv report: headline begin -->`): every planner at the
/// last view of both experiments, mean ± standard error; `None` unless both are in `trials`.
pub fn headline(registry: &PlannerRegistry, trials: &[TrialLine]) -> Option<String> {
    let occlusion = by_planner(registry, ExperimentKind::Occlusion, trials);
    let nodes = by_planner(registry, ExperimentKind::Nodes, trials);
    if occlusion.is_empty() || nodes.is_empty() {
        return None;
    }
    let (vo, vn) = (last_view(&occlusion), last_view(&nodes));
    let cell = |s: Stat| if s.n == 0 { "–".to_string() } else { format!("{:.1} ± {:.1}", s.mean, s.se) };
    let mut md = String::new();
    let budget = anytime::PATH_BUDGETS_M[0];
    let _ = writeln!(
        md,
        "| planner | occlusion: coverage % @{vo} | nodes: coverage % @{vn} | mean 1–{vn} | @{budget} m path | F1 % @{vn} | occluded-node recall % @{vn} | path m @{vn} |"
    );
    let _ = writeln!(md, "|---|---:|---:|---:|---:|---:|---:|---:|");
    let anytime = |ts: &[&TrialLine], f: fn(&anytime::Anytime) -> f64| {
        Stat::of(&ts.iter().filter_map(|t| anytime::Anytime::of(t)).map(|a| f(&a)).collect::<Vec<_>>())
    };
    for (p, ts) in &nodes {
        let occ = occlusion.iter().find(|(q, _)| q == p).map(|(_, ts)| metric_stat(ts, MetricKey::RoiCoverage, vo));
        let path = metric_stat(ts, MetricKey::TrajectoryM, vn);
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | {} | {:.2} |",
            registry.display_name(p),
            occ.map_or_else(|| "–".to_string(), cell),
            cell(metric_stat(ts, MetricKey::RoiCoverage, vn)),
            cell(anytime(ts, |a| a.coverage_mean)),
            cell(anytime(ts, |a| a.coverage_at_path[0])),
            cell(metric_stat(ts, MetricKey::F1, vn)),
            cell(metric_stat(ts, MetricKey::Recall, vn)),
            path.mean,
        );
    }
    let n_occ = occlusion.iter().map(|(_, ts)| ts.len()).max().unwrap_or(0);
    let n_nodes = nodes.iter().map(|(_, ts)| ts.len()).max().unwrap_or(0);
    let _ = writeln!(md, "\n{n_occ} occlusion and {n_nodes} node trials per planner; mean ± standard error.");
    Some(md)
}

/// Replaces the generated block of `experiment` in a Markdown text; an error names the missing
/// marker.
pub fn replace_block(text: &str, experiment: &str, block: &str) -> Result<String> {
    let begin = format!("<!-- nbv report: {experiment} begin -->");
    let end = format!("<!-- nbv report: {experiment} end -->");
    let b = text.find(&begin).with_context(|| format!("no `{begin}` marker"))?;
    let e = text[b..].find(&end).map(|i| b + i).with_context(|| format!("no `{end}` marker after `{begin}`"))?;
    Ok(format!("{}{begin}\n{block}{}", &text[..b], &text[e..]))
}

/// Rewrites the generated block `name` of the Markdown file at `path` with `block` (the
/// `--readme` of the commands that write one block).
pub fn rewrite_readme_block(path: &std::path::Path, name: &str, block: &str) -> Result<()> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let text = replace_block(&text, name, block)
        .with_context(|| format!("{} has no generated block named {name:?}", path.display()))?;
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))?;
    println!("rewrote the {name} block in {}", path.display());
    Ok(())
}

/// Runs `nbv report`, its planners named, ordered and coloured by `registry`.
pub fn run(registry: &PlannerRegistry, args: ReportArgs) -> Result<()> {
    // Plant scan files have their own table and figure.
    let (scans, results): (Vec<PathBuf>, Vec<PathBuf>) =
        args.results.iter().cloned().partition(|p| crate::report::plant_scans::is_scan_file(p));
    if !scans.is_empty() {
        for (name, markdown) in crate::report::plant_scans::report(registry, &scans, &args.out)? {
            println!("{markdown}");
            println!("wrote {}/{name}.md and the {name}-found figure (SVG and PNG)", args.out.display());
            if let Some(path) = &args.readme {
                rewrite_readme_block(path, &name, &markdown)?;
            }
        }
        if results.is_empty() {
            return Ok(());
        }
    }
    let args = ReportArgs { results, ..args };
    let trials = load(&args.results)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let mut experiments: Vec<ExperimentKind> = trials.iter().map(|t| t.experiment).collect();
    experiments.sort_by_key(|e| e.name());
    experiments.dedup();
    let mut readme = match &args.readme {
        Some(p) => Some(std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?),
        None => None,
    };
    // `--readme` rewrites every block of these results that the file has (the results page has
    // the experiments' tables, the README the headline); a file with none of them is an error.
    let mut rewritten = Vec::new();
    let has_block = |text: &str, name: &str| text.contains(&format!("<!-- nbv report: {name} begin -->"));
    for &exp in &experiments {
        let r = tables(registry, exp, &trials)?;
        println!("{}", r.markdown);
        std::fs::write(args.out.join(format!("{exp}.md")), &r.markdown)?;
        std::fs::write(args.out.join(format!("{exp}.csv")), &r.csv)?;
        let figures = figures(registry, exp, &trials, &args.out, args.trajectory_trial)?;
        println!("wrote {}/{exp}.md, {exp}.csv and {} figures (SVG and PNG)", args.out.display(), figures);
        if let Some(text) = readme.as_mut().filter(|t| has_block(t, exp.name())) {
            *text = replace_block(text, exp.name(), &r.summary)?;
            rewritten.push(exp.to_string());
        }
        let block = format!("references-{exp}");
        if let Some(text) = readme.as_mut().filter(|t| has_block(t, &block) && !r.references.is_empty()) {
            *text = replace_block(text, &block, &r.references)?;
            rewritten.push(block);
        }
    }
    if let Some(text) = readme.as_mut().filter(|t| has_block(t, "headline")) {
        if let Some(block) = headline(registry, &trials) {
            *text = replace_block(text, "headline", &block)?;
            rewritten.push("headline".into());
        }
    }
    if let (Some(path), true) = (&args.readme, rewritten.is_empty()) {
        bail!(
            "{} has no generated block for these results (`<!-- nbv report: NAME begin -->` with NAME one of {}, or headline with both experiments)",
            path.display(),
            experiments.iter().map(|e| e.name()).collect::<Vec<_>>().join(", ")
        );
    }
    if let (Some(path), Some(text)) = (&args.readme, readme) {
        std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))?;
        println!("rewrote the generated tables in {}", path.display());
    }
    Ok(())
}

/// The metric figures of an experiment: key, title, value axis label, clamp to 0–100.
fn figure_metrics(experiment: ExperimentKind) -> Vec<(MetricKey, &'static str, &'static str, bool)> {
    let mut m = vec![(MetricKey::RoiCoverage, "ROI coverage", "ROI coverage (%)", true)];
    if experiment != ExperimentKind::Occlusion {
        m.extend([
            (MetricKey::F1, "F1-score of 3D node reconstruction", "F1-score (%)", true),
            (MetricKey::Recall, "Occluded-node recall", "Recall (%)", true),
            (MetricKey::Sigma, "σ of the 3D node position", "σ (cm)", false),
        ]);
    }
    m.push((MetricKey::TrajectoryM, "Trajectory distance", "Distance (m)", false));
    m
}

/// Draws every figure of one experiment; returns how many it wrote.
fn figures(
    registry: &PlannerRegistry,
    experiment: ExperimentKind,
    trials: &[TrialLine],
    out: &std::path::Path,
    trial: Option<usize>,
) -> Result<usize> {
    let groups = by_planner(registry, experiment, trials);
    let palette = Palette::of(registry, trials.iter().map(|t| t.planner.as_str()));
    let max_view = last_view(&groups);
    let mut written = 0;
    for (key, title, y_label, percent) in figure_metrics(experiment) {
        let curves: Vec<Curve> = groups
            .iter()
            .map(|(p, ts)| {
                let stats: Vec<(f64, Stat)> = (0..=max_view)
                    .map(|v| (v as f64, metric_stat(ts, key, v)))
                    .filter(|(_, s)| s.mean.is_finite())
                    .collect();
                Curve {
                    label: registry.display_name(p).to_string(),
                    color: palette.colour(p),
                    x: stats.iter().map(|(x, _)| *x).collect(),
                    mean: stats.iter().map(|(_, s)| s.mean).collect(),
                    // 95 % confidence band of the mean (Student's t).
                    band: stats
                        .iter()
                        .map(|(_, s)| (s.mean - s.ci95_half_width(), s.mean + s.ci95_half_width()))
                        .collect(),
                }
            })
            .collect();
        let n = groups.first().map_or(0, |(_, t)| t.len());
        let sample = match key {
            MetricKey::Recall => {
                let hidden = groups.first().map_or(0, |(_, t)| t.iter().filter(|t| t.initially_undetected).count());
                // Short enough for the caption to fit above the plot.
                format!("{hidden} of {n} trials hidden at view 0")
            }
            MetricKey::Sigma => format!("{n} trials, those with a track"),
            _ => format!("{n} trials"),
        };
        let fig = MetricFigure {
            title: format!("{title} ({experiment}, {sample})"),
            y_label: y_label.to_string(),
            curves,
            clamp: percent.then_some((0.0, 100.0)),
            x_axis: Default::default(),
        };
        metric_figure(&out.join(format!("{experiment}-{}", key.key())), &fig)?;
        written += 1;
    }
    // Coverage against the camera path: each planner's mean at each view, placed at its mean
    // path so far.
    let curves: Vec<Curve> = groups
        .iter()
        .map(|(p, ts)| {
            let views: Vec<(Stat, Stat)> = (0..=max_view)
                .map(|v| (metric_stat(ts, MetricKey::TrajectoryM, v), metric_stat(ts, MetricKey::RoiCoverage, v)))
                .filter(|(x, y)| x.mean.is_finite() && y.mean.is_finite())
                .collect();
            Curve {
                label: registry.display_name(p).to_string(),
                color: palette.colour(p),
                x: views.iter().map(|(x, _)| x.mean).collect(),
                mean: views.iter().map(|(_, y)| y.mean).collect(),
                band: views.iter().map(|(_, y)| (y.mean - y.ci95_half_width(), y.mean + y.ci95_half_width())).collect(),
            }
        })
        .collect();
    let n = groups.first().map_or(0, |(_, t)| t.len());
    let fig = MetricFigure {
        title: format!("ROI coverage against path ({experiment}, {n} trials)"),
        y_label: "ROI coverage (%)".into(),
        curves,
        clamp: Some((0.0, 100.0)),
        x_axis: figures::XAxis::PathM,
    };
    metric_figure(&out.join(format!("{experiment}-coverage_vs_path")), &fig)?;
    written += 1;
    // The chosen trial: the same scene for every planner.
    let ran_by_all = |i: usize| groups.iter().all(|(_, ts)| ts.iter().any(|t| t.trial == i));
    let first = groups.first().map(|(_, ts)| ts.as_slice()).unwrap_or(&[]);
    let chosen = match trial {
        Some(i) if ran_by_all(i) => Some(i),
        Some(i) => bail!("trial {i} of `{experiment}` was not run by every planner in these results"),
        None => {
            let mut ids: Vec<&TrialLine> = first.iter().copied().filter(|t| ran_by_all(t.trial)).collect();
            ids.sort_by_key(|t| (!t.initially_undetected, t.trial));
            ids.first().map(|t| t.trial)
        }
    };
    let Some(chosen) = chosen else { return Ok(written) };
    let lines: Vec<&TrialLine> =
        groups.iter().filter_map(|(_, ts)| ts.iter().copied().find(|t| t.trial == chosen)).collect();
    let config = &lines[0].config;
    let scene = match nbv_sim::scene::SceneTruth::build(config) {
        Ok(truth) => SceneSketch {
            triangles: truth
                .parts
                .iter()
                .flat_map(|p| p.mesh.triangles.iter().map(|t| t.map(|i| p.mesh.vertices[i as usize])))
                .collect(),
            roi_centre_m: truth.roi.centre_m,
            roi_edge_m: truth.roi.edge_m,
            target_m: truth.target.position_m,
        },
        Err(e) => bail!("cannot rebuild the scene of trial {chosen} for the trajectory figure: {e}"),
    };
    let fig = TrajectoryFigure {
        title: format!("Camera trajectories, {experiment} trial {chosen} ({})", config.scene.short_name()),
        scene,
        paths: lines
            .iter()
            .map(|t| CameraPath {
                label: registry.display_name(t.planner.as_str()).to_string(),
                color: palette.colour(t.planner.as_str()),
                points: t.views.iter().map(|v| Vector3::from(v.camera_m)).collect(),
            })
            .collect(),
    };
    trajectory_figure(&out.join(format!("{experiment}-trajectories")), &fig)?;
    Ok(written + 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_metric_has_its_documented_key_and_its_title_points_the_better_way() {
        use strum::IntoEnumIterator;
        for k in MetricKey::iter() {
            let arrow = if k.higher_is_better() { '↑' } else { '↓' };
            assert!(k.title().ends_with(arrow), "{k:?}: {}", k.title());
        }
        let keys: Vec<&str> = MetricKey::iter().map(MetricKey::key).collect();
        assert_eq!(
            keys,
            [
                "roi_coverage",
                "f1",
                "utility_calls",
                "trajectory_m",
                "recall",
                "sigma",
                "scene_contact_ticks",
                "scene_parts_touched"
            ],
            "the keys results tables and figure names use"
        );
    }

    #[test]
    fn standard_error_of_a_known_sample() {
        let s = Stat::of(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(s.mean, 2.5);
        assert!((s.se - (1.6666666666666667f64 / 4.0).sqrt()).abs() < 1e-12);
        assert!(Stat::of(&[]).mean.is_nan());
        assert_eq!(s.pm(2), "2.50 ± 0.65");
        assert_eq!(Stat::of(&[-1.0, -3.0]).pm_signed(1), "-2.0 ± 1.0");
        assert_eq!(Stat::of(&[1.0, 3.0]).scaled(10.0).pm_signed(0), "+20 ± 10");
    }

    #[test]
    fn one_value_has_a_mean_but_no_standard_error() {
        let s = Stat::of(&[0.3]);
        assert_eq!((s.mean, s.n), (0.3, 1));
        assert!(s.se.is_nan() && s.ci95_half_width().is_nan());
        assert_eq!(s.pm(1), "0.3 ± –");
        assert_eq!(s.pm_signed(2), "+0.30 ± –");
    }

    #[test]
    fn confidence_bands_use_students_t() {
        // Published quantiles t(0.975; df): 16 trials give 2.131, not the normal 1.96.
        for (df, t) in [(1, 12.706), (15, 2.131), (31, 2.0395), (60, 2.0003), (120, 1.9799)] {
            assert!((student_t_975(df) - t).abs() < 2e-4, "df {df}: {} against {t}", student_t_975(df));
        }
        // The expansion takes over from the table without a step, and tends to the normal.
        assert!((student_t_975(31) - student_t_975(30)).abs() < 4e-3);
        assert!((1..500).all(|df| student_t_975(df + 1) < student_t_975(df)));
        assert!((student_t_975(100_000) - 1.959_964).abs() < 1e-4);
        let s = Stat { mean: 0.0, se: 1.0, n: 16 };
        assert_eq!(s.ci95_half_width(), 2.131);
        assert!(Stat { mean: 0.0, se: 0.0, n: 1 }.ci95_half_width().is_nan());
    }

    #[test]
    fn a_generated_block_is_replaced_and_the_rest_kept() {
        let text = "a\n<!-- nbv report: nodes begin -->\nold\n<!-- nbv report: nodes end -->\nb\n";
        let new = replace_block(text, "nodes", "| new |\n").unwrap();
        assert_eq!(new, "a\n<!-- nbv report: nodes begin -->\n| new |\n<!-- nbv report: nodes end -->\nb\n");
        assert_eq!(replace_block(&new, "nodes", "| new |\n").unwrap(), new, "idempotent");
        let missing = replace_block(text, "occlusion", "x").unwrap_err().to_string();
        assert!(missing.contains("<!-- nbv report: occlusion begin -->"), "{missing}");
    }
}
