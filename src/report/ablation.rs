//! `nbv ablation`: one row per planner variant (a planner with the parameters its trials ran
//! with) from results files of both experiments, each set beside the registry's references on
//! the same trials ([`Reference`]: SamplingNBV for coverage, GradientNBV for the path), and the
//! figure of coverage against path length that the variants trace.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

use nbv_sim::config::PlannerSpec;
use nbv_sim::registry::{PlannerInfo, PlannerRegistry, Reference};

use crate::experiments::{ExperimentKind, TrialLine};
use crate::planners::PlannerRegistryExt;
use crate::report::figures::{tradeoff_figure, TradeoffFigure, TradeoffPoint};
use crate::report::palette::PlannerColours;
use crate::report::{load_keyed, metric_stat, MetricKey, Stat};

/// Options of `nbv ablation`.
#[derive(Args, Debug, Clone)]
pub struct AblationArgs {
    /// Results files of `nbv experiment nodes` and `occlusion`, any mix: every planner with every
    /// set of parameters found is one row (shards are merged, duplicates dropped). The
    /// references (SamplingNBV and GradientNBV) with their defaults must be among the node
    /// trials for the comparison columns and the target region.
    #[arg(required = true)]
    pub results: Vec<PathBuf>,
    /// Directory for `ablation.md` and the figure `nodes-tradeoff.svg` / `.png`.
    #[arg(long, default_value = "results/report")]
    pub out: PathBuf,
    /// Also rewrite the table between `<!-- nbv report: ablation begin -->` and
    /// `<!-- nbv report: ablation end -->` in this Markdown file.
    #[arg(long, value_name = "FILE")]
    pub readme: Option<PathBuf>,
    /// The name of the generated block `--readme` rewrites (`<!-- nbv report: NAME begin -->`),
    /// so one README can hold several ablations.
    #[arg(long, value_name = "NAME", default_value = "ablation")]
    pub block: String,
}

/// A planner with the parameters it ran with: its name and the parameters that differ from its
/// defaults, with where the registry places it and the name it prints (both follow from the
/// name).
#[derive(Clone, Debug, PartialEq, Eq)]
struct Variant {
    planner: crate::planners::PlannerName,
    changed: ChangedParams,
    table_order: usize,
    display_name: String,
}

/// The parameters of a run that differ from its planner's defaults, in field order (none for
/// the defaults); written `field: value, …`.
#[derive(Clone, Debug, Default, PartialEq, Eq, Hash)]
struct ChangedParams(Vec<(String, String)>);

impl ChangedParams {
    fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

impl std::fmt::Display for ChangedParams {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let fields: Vec<String> = self.0.iter().map(|(k, v)| format!("{k}: {v}")).collect();
        f.write_str(&fields.join(", "))
    }
}

impl Variant {
    fn of(registry: &PlannerRegistry, t: &TrialLine) -> Variant {
        let name = t.planner.as_str();
        Variant {
            planner: t.planner.clone(),
            changed: changed_params(registry, &t.config.planner),
            table_order: registry.table_order(name),
            display_name: registry.display_name(name).to_string(),
        }
    }

    fn label(&self) -> String {
        if self.changed.is_empty() {
            self.display_name.clone()
        } else {
            format!("{} `{}`", self.display_name, self.changed)
        }
    }
}

/// The parameters of `spec` that differ from its planner's defaults, `field: value, …` in
/// field order; empty when there are none (or the planner is not registered). The spec is read
/// through the registry first, so an older file's parameters are upgraded as a run reads them.
fn changed_params(registry: &PlannerRegistry, spec: &PlannerSpec) -> ChangedParams {
    let (Ok(ran), Ok(default)) = (registry.resolve(spec), registry.defaults(&spec.name)) else {
        return ChangedParams::default();
    };
    let (serde_json::Value::Object(ran), serde_json::Value::Object(default)) =
        (ran.spec().params, default.spec().params)
    else {
        return ChangedParams::default();
    };
    // The values as JSON writes them (a variant is told apart by what its results file says).
    ChangedParams(
        ran.iter().filter(|(k, v)| default.get(*k) != Some(*v)).map(|(k, v)| (k.clone(), v.to_string())).collect(),
    )
}

/// The trials of one experiment, grouped by variant, in row order: by planner, each planner's
/// defaults first, then its variants in the order the results files first name them.
fn by_variant<'t>(
    registry: &PlannerRegistry,
    trials: &'t [TrialLine],
    experiment: ExperimentKind,
) -> Vec<(Variant, Vec<&'t TrialLine>)> {
    // Each variant with the index of the first trial that ran it, and its trials.
    let mut groups: Vec<(Variant, usize, Vec<&TrialLine>)> = Vec::new();
    for (i, t) in trials.iter().enumerate().filter(|(_, t)| t.experiment == experiment) {
        let v = Variant::of(registry, t);
        match groups.iter_mut().find(|(g, ..)| *g == v) {
            Some((.., ts)) => ts.push(t),
            None => groups.push((v, i, vec![t])),
        }
    }
    groups.sort_by_key(|(v, first, _)| (v.table_order, !v.changed.is_empty(), *first));
    groups.into_iter().map(|(v, _, ts)| (v, ts)).collect()
}

/// The paired difference of `metric` at `view`, `trials` minus `reference`, over the trials
/// both ran (the same experiment seed and trial index: the same scene and start).
fn paired(trials: &[&TrialLine], reference: &[&TrialLine], metric: MetricKey, view: usize) -> Option<Stat> {
    paired_against(trials, reference, metric, view, 1.0)
}

/// The paired difference of `metric` at `view`, `trials` minus `factor` × `reference`: what a
/// target "at most `factor` × the reference's" reads (≤ 0 holds).
fn paired_against(
    trials: &[&TrialLine],
    reference: &[&TrialLine],
    metric: MetricKey,
    view: usize,
    factor: f64,
) -> Option<Stat> {
    let reference: BTreeMap<(u64, usize), &TrialLine> = reference.iter().map(|t| ((t.seed, t.trial), *t)).collect();
    let d: Vec<f64> = trials
        .iter()
        .filter_map(|t| {
            let r = reference.get(&(t.seed, t.trial))?;
            Some(metric.of(t, view)? - factor * metric.of(r, view)?)
        })
        .collect();
    (!d.is_empty()).then(|| Stat::of(&d))
}

/// The planners every variant is paired with: the registry's [`Reference`]s.
#[derive(Clone, Copy, Debug)]
struct References {
    /// Coverage, F1 and recall are paired against its trials ([`Reference::Coverage`]).
    coverage: PlannerInfo,
    /// The path is bounded by its trials' ([`Reference::Path`]).
    path: PlannerInfo,
}

impl References {
    /// The references `registry` names; an error names a role no planner holds.
    fn of(registry: &PlannerRegistry) -> Result<Self> {
        let get = |role: Reference| {
            registry.reference(role).with_context(|| {
                format!(
                    "no registered planner is the {} reference (Planner::REFERENCE_FOR), so nothing to pair the variants with",
                    <&str>::from(role)
                )
            })
        };
        Ok(Self { coverage: get(Reference::Coverage)?, path: get(Reference::Path)? })
    }

    /// Whether `v` is the coverage reference with its defaults (the row every other is paired with).
    fn is_coverage_reference(&self, v: &Variant) -> bool {
        v.planner == self.coverage.name && v.changed.is_empty()
    }
}

/// Node path target: at most this many times GradientNBV's.
const NODE_PATH_FACTOR: f64 = 1.1;
/// Occlusion path target: at most this many times GradientNBV's.
const OCCLUSION_PATH_FACTOR: f64 = 1.5;

/// The paired difference of ROI coverage from `reference` at its lowest over views 1…`last`:
/// (view, mean difference in points with its standard error).
fn worst_paired_coverage(trials: &[&TrialLine], reference: &[&TrialLine], last: usize) -> Option<(usize, Stat)> {
    (1..=last)
        .filter_map(|k| paired(trials, reference, MetricKey::RoiCoverage, k).map(|d| (k, d)))
        .min_by(|a, b| a.1.mean.total_cmp(&b.1.mean))
}

/// The paired differences every node-experiment target reads, one row per variant: coverage
/// and F1 from the coverage reference at every view, occluded-node recall from the better
/// reference at that view (views 2…), the calls per view and the path against the path
/// reference's.
fn paired_table(
    nodes: &[(Variant, Vec<&TrialLine>)],
    refs: &References,
    coverage_ref: &[&TrialLine],
    path_ref: &[&TrialLine],
    last: usize,
) -> String {
    let (c, p) = (refs.coverage.display_name, refs.path.display_name);
    let mut md = String::new();
    let seeds: std::collections::BTreeSet<u64> = coverage_ref.iter().map(|t| t.seed).collect();
    let seeds: Vec<String> = seeds.iter().map(u64::to_string).collect();
    let _ = writeln!(
        md,
        "Paired per-trial differences on the node experiment (experiment {} {}; mean ± standard \
         error in points): coverage and F1 from {c}, occluded-node recall from the better \
         baseline at that view ({p} or {c}, whichever has the higher mean); path: \
         mean trajectory after view {last} over {p}'s, and the paired path minus \
         {NODE_PATH_FACTOR} × {p}'s in mm (at most one standard error above 0: a path within \
         {NODE_PATH_FACTOR} × {p}'s).\n",
        if seeds.len() == 1 { "seed" } else { "seeds" },
        seeds.join(" and ")
    );
    let views: Vec<usize> = (1..=last).collect();
    let head: Vec<String> = views
        .iter()
        .map(|k| format!("Δ coverage @{k}"))
        .chain(views.iter().map(|k| format!("Δ F1 @{k}")))
        .chain(views.iter().skip(1).map(|k| format!("Δ recall @{k}")))
        .collect();
    let _ = writeln!(
        md,
        "| variant | trials | {} | calls / view | path / {p}'s | path − {NODE_PATH_FACTOR} × {p}'s, mm |",
        head.join(" | ")
    );
    let _ = writeln!(md, "|---|---|{}---|---|---|", "---|".repeat(head.len()));
    let mm = |d: Option<Stat>| d.map_or("–".to_string(), |d| d.scaled(1e3).pm_signed(1));
    // Two decimals: the one-SE rule is decided in the second.
    let fmt = |d: Option<Stat>| d.map_or("–".to_string(), |d| d.pm_signed(2));
    let reference_path = metric_stat(path_ref, MetricKey::TrajectoryM, last).mean;
    for (v, ts) in nodes {
        if refs.is_coverage_reference(v) {
            continue;
        }
        let mut cells: Vec<String> = Vec::new();
        for metric in [MetricKey::RoiCoverage, MetricKey::F1] {
            cells.extend(views.iter().map(|&k| fmt(paired(ts, coverage_ref, metric, k))));
        }
        for &k in views.iter().skip(1) {
            let path_ref_better =
                metric_stat(path_ref, MetricKey::Recall, k).mean > metric_stat(coverage_ref, MetricKey::Recall, k).mean;
            let (better, name) =
                if path_ref_better { (path_ref, refs.path.name) } else { (coverage_ref, refs.coverage.name) };
            cells.push(if v.planner == name && v.changed.is_empty() {
                "(the better)".to_string()
            } else {
                fmt(paired(ts, better, MetricKey::Recall, k))
            });
        }
        let calls = metric_stat(ts, MetricKey::UtilityCalls, last).mean / last.max(1) as f64;
        let path = metric_stat(ts, MetricKey::TrajectoryM, last).mean / reference_path;
        let against = mm(paired_against(ts, path_ref, MetricKey::TrajectoryM, last, NODE_PATH_FACTOR));
        let _ = writeln!(
            md,
            "| {} | {} | {} | {calls:.1} | {path:.3} | {against} |",
            v.label(),
            ts.len(),
            cells.join(" | ")
        );
    }
    md
}

/// The occlusion experiment's paired figures, one row per variant: ROI coverage from the
/// coverage reference at a few views and the path after the last view over the path reference's.
fn occlusion_paired_table(
    occlusion: &[(Variant, Vec<&TrialLine>)],
    refs: &References,
    coverage_ref: &[&TrialLine],
    path_ref: &[&TrialLine],
    last: usize,
) -> String {
    let (c, p) = (refs.coverage.display_name, refs.path.display_name);
    let mut md = String::new();
    let views: Vec<usize> = [5, 10, 20].into_iter().filter(|k| *k < last).chain([last]).collect();
    let _ = writeln!(
        md,
        "Occlusion experiment, paired per-trial differences of ROI coverage from {c} (mean ± \
         standard error in points), the mean path after view {last} over {p}'s and the \
         paired path minus {OCCLUSION_PATH_FACTOR} × {p}'s in m:\n"
    );
    let head: Vec<String> = views.iter().map(|k| format!("Δ coverage @{k}")).collect();
    let _ = writeln!(
        md,
        "| variant | trials | {} | path / {p}'s | path − {OCCLUSION_PATH_FACTOR} × {p}'s, m |",
        head.join(" | ")
    );
    let _ = writeln!(md, "|---|---|{}---|---|", "---|".repeat(head.len()));
    let reference_path = metric_stat(path_ref, MetricKey::TrajectoryM, last).mean;
    for (v, ts) in occlusion {
        if refs.is_coverage_reference(v) {
            continue;
        }
        let cells: Vec<String> = views
            .iter()
            .map(|&k| paired(ts, coverage_ref, MetricKey::RoiCoverage, k).map_or("–".into(), |d| d.pm_signed(1)))
            .collect();
        let path = metric_stat(ts, MetricKey::TrajectoryM, last).mean / reference_path;
        let against = paired_against(ts, path_ref, MetricKey::TrajectoryM, last, OCCLUSION_PATH_FACTOR)
            .map_or("–".to_string(), |d| d.pm_signed(2));
        let _ = writeln!(md, "| {} | {} | {} | {path:.2} | {against} |", v.label(), ts.len(), cells.join(" | "));
    }
    md
}

/// The trials of `planner` with its default parameters.
fn defaults_of<'a>(rows: &[(Variant, Vec<&'a TrialLine>)], planner: &str) -> Option<Vec<&'a TrialLine>> {
    rows.iter().find(|(v, _)| v.planner == planner && v.changed.is_empty()).map(|(_, t)| t.clone())
}

/// The last view index any of the trials reached.
fn last_view(trials: &[&TrialLine]) -> usize {
    trials.iter().map(|t| t.views.len()).max().unwrap_or(1).saturating_sub(1)
}

/// The ablation table (Markdown) and the trade-off figure's points, each variant paired with
/// the references `refs`.
fn ablation(registry: &PlannerRegistry, trials: &[TrialLine], refs: &References) -> (String, Option<TradeoffFigure>) {
    let (c, p) = (refs.coverage.display_name, refs.path.display_name);
    let nodes = by_variant(registry, trials, ExperimentKind::Nodes);
    let occlusion = by_variant(registry, trials, ExperimentKind::Occlusion);
    let coverage_ref = defaults_of(&nodes, refs.coverage.name);
    let path_ref = defaults_of(&nodes, refs.path.name);
    let mut variants: Vec<Variant> = nodes.iter().map(|(v, _)| v.clone()).collect();
    for (v, _) in &occlusion {
        if !variants.contains(v) {
            variants.push(v.clone());
        }
    }
    // A variant run in one experiment only keeps its place among its planner's rows.
    let first_seen = |v: &Variant| trials.iter().position(|t| Variant::of(registry, t) == *v).unwrap_or(usize::MAX);
    variants.sort_by_cached_key(|v| (v.table_order, !v.changed.is_empty(), first_seen(v)));
    let all_nodes: Vec<&TrialLine> = nodes.iter().flat_map(|(_, t)| t.iter().copied()).collect();
    let all_occlusion: Vec<&TrialLine> = occlusion.iter().flat_map(|(_, t)| t.iter().copied()).collect();
    let (ln, lo) = (last_view(&all_nodes), last_view(&all_occlusion));
    let mut md = String::new();
    let _ = writeln!(
        md,
        "Node experiment: {ln} views; occlusion experiment: {} trials per row, {lo} views. \
         Δ: the lowest over views 1–{ln} of the mean paired difference in ROI coverage from {c} \
         on the same node trials (± its standard error).\n",
        occlusion.first().map_or(0, |(_, t)| t.len()),
    );
    let _ = writeln!(
        md,
        "| variant | trials | coverage % @1 | @3 | @{ln} | F1 % @{ln} | occl. recall % @2 | @{ln} | calls / view | trajectory m @{ln} | Δ coverage vs {c} (view) | occlusion: coverage % @{lo} | trajectory m @{lo} |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    let cell = |ts: Option<&Vec<&TrialLine>>, metric: MetricKey, view: usize, decimals: usize| -> String {
        ts.map(|ts| metric_stat(ts, metric, view))
            .filter(|s| s.mean.is_finite())
            .map_or(String::new(), |s| format!("{:.*}", decimals, s.mean))
    };
    let mut points = Vec::new();
    for v in &variants {
        let n = nodes.iter().find(|(w, _)| w == v).map(|(_, t)| t);
        let o = occlusion.iter().find(|(w, _)| w == v).map(|(_, t)| t);
        let calls = n.map(|ts| metric_stat(ts, MetricKey::UtilityCalls, ln)).filter(|s| s.mean.is_finite());
        let delta = match (n, &coverage_ref) {
            (Some(ts), Some(s)) if !refs.is_coverage_reference(v) => {
                worst_paired_coverage(ts, s, ln).map_or(String::new(), |(k, d)| format!("{} (@{k})", d.pm_signed(1)))
            }
            _ => String::new(),
        };
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            v.label(),
            n.map_or(String::new(), |ts| ts.len().to_string()),
            cell(n, MetricKey::RoiCoverage, 1, 1),
            cell(n, MetricKey::RoiCoverage, 3.min(ln), 1),
            cell(n, MetricKey::RoiCoverage, ln, 1),
            cell(n, MetricKey::F1, ln, 1),
            cell(n, MetricKey::Recall, 2.min(ln), 1),
            cell(n, MetricKey::Recall, ln, 1),
            calls.map_or(String::new(), |s| format!("{:.1}", s.mean / ln.max(1) as f64)),
            cell(n, MetricKey::TrajectoryM, ln, 3),
            delta,
            cell(o, MetricKey::RoiCoverage, lo, 1),
            cell(o, MetricKey::TrajectoryM, lo, 2),
        );
        if let Some(ts) = n {
            let (path, coverage) =
                (metric_stat(ts, MetricKey::TrajectoryM, ln), metric_stat(ts, MetricKey::RoiCoverage, ln));
            if path.mean.is_finite() && coverage.mean.is_finite() {
                points.push(TradeoffPoint {
                    mark: (points.len() + 1).to_string(),
                    label: v.label().replace('`', ""),
                    color: registry.colour(v.planner.as_str()),
                    x: path.mean,
                    y: coverage.mean,
                    y_half_width: coverage.ci95_half_width(),
                });
            }
        }
    }
    if let (Some(s), Some(g)) = (&coverage_ref, &path_ref) {
        let _ = writeln!(md);
        md.push_str(&paired_table(&nodes, refs, s, g, ln));
    }
    if let (Some(s), Some(g)) = (defaults_of(&occlusion, refs.coverage.name), defaults_of(&occlusion, refs.path.name)) {
        let _ = writeln!(md);
        md.push_str(&occlusion_paired_table(&occlusion, refs, &s, &g, lo));
    }
    let target = match (&path_ref, &coverage_ref) {
        (Some(g), Some(s)) => Some((
            NODE_PATH_FACTOR * metric_stat(g, MetricKey::TrajectoryM, ln).mean,
            metric_stat(s, MetricKey::RoiCoverage, ln).mean - 0.5,
        )),
        _ => None,
    };
    let sizes: Vec<usize> = nodes.iter().map(|(_, t)| t.len()).collect();
    let (fewest, most) = (sizes.iter().min().copied().unwrap_or(0), sizes.iter().max().copied().unwrap_or(0));
    let per_point = if fewest == most { fewest.to_string() } else { format!("{fewest}–{most}") };
    let figure = (!points.is_empty()).then(|| TradeoffFigure {
        title: format!("After {ln} node views, {per_point} trials per point"),
        points,
        target,
        note: format!(
            "Bars: 95 % confidence interval of the mean.\nShaded: path ≤ {NODE_PATH_FACTOR} × {p}'s and\ncoverage ≥ {c}'s − 0.5 points."
        ),
    });
    (md, figure)
}

/// Runs `nbv ablation`, each variant read by its planner of `registry` and paired with the
/// registry's references.
pub fn run(registry: &PlannerRegistry, args: AblationArgs) -> Result<()> {
    // A trial is one row's when its planner ran with that row's parameters, so two variants of
    // one planner on the same trial are both kept.
    let trials = load_keyed(&args.results, |t| (t.key(), changed_params(registry, &t.config.planner)))?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let (md, figure) = ablation(registry, &trials, &References::of(registry)?);
    println!("{md}");
    std::fs::write(args.out.join("ablation.md"), &md)?;
    if let Some(fig) = figure {
        tradeoff_figure(&args.out.join("nodes-tradeoff"), &fig)?;
        println!("wrote {0}/ablation.md and {0}/nodes-tradeoff.svg / .png", args.out.display());
    } else {
        println!("wrote {}/ablation.md (no node trials, so no figure)", args.out.display());
    }
    if let Some(path) = &args.readme {
        crate::report::rewrite_readme_block(path, &args.block, &md)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_variant_names_only_the_parameters_it_changed() {
        let r = crate::planners::builtin();
        for name in r.names() {
            assert!(changed_params(&r, &r.default_spec(name)).is_empty(), "{name}");
        }
        let slope = PlannerSpec::with_params("screened", serde_json::json!({"rank_by_slope": true, "radius_m": 0.08}));
        assert_eq!(changed_params(&r, &slope).to_string(), "radius_m: 0.08, rank_by_slope: true");
        // A full map written before ScreenedNBV took an objective ran the ray sum.
        let mut old = r.default_spec("screened");
        old.params.as_object_mut().unwrap().remove("objective");
        assert_eq!(changed_params(&r, &old).to_string(), "objective: \"ray_sum\"");
    }
}
