//! What planning buys over a trial, not only at its last view: the per-view curve's mean (its
//! normalised area), the coverage at a fixed camera path, and the views needed to reach a
//! coverage level; and the tables that set every planner beside the references of the
//! registry: the fixed pattern's floors and the oracle's ceiling ([`Reference`]).

use std::collections::BTreeMap;
use std::fmt::Write as _;

use nbv_sim::registry::{PlannerRegistry, Reference};

use crate::experiments::{ExperimentKind, TrialLine};
use crate::planners::PlannerRegistryExt;
use crate::report::Stat;

/// The camera paths (metres) at which the tables read each trial's coverage.
pub const PATH_BUDGETS_M: [f64; 2] = [0.35, 1.0];

/// The coverage level (%) whose views-to-reach the tables count.
pub const COVERAGE_LEVEL: f64 = 80.0;

/// The mean of a per-view curve over views 1..=N (`values[k]` is view k's): its area under the
/// curve over those views, normalised by their number. `None` without a view after view 0.
pub fn mean_over_views(values: &[f64]) -> Option<f64> {
    let after = values.get(1..).filter(|v| !v.is_empty())?;
    Some(after.iter().sum::<f64>() / after.len() as f64)
}

/// A trial's value at a camera path of `budget_m` metres, from its views' (path so far, value)
/// points (view 0 first, paths non-decreasing): linear between the two views whose paths
/// bracket the budget, the greatest value of the views taken exactly there, and the last
/// view's value when the whole path is shorter than the budget.
pub fn at_path(points: &[(f64, f64)], budget_m: f64) -> Option<f64> {
    let first = points.iter().position(|(path, _)| *path >= budget_m);
    let Some(i) = first else { return points.last().map(|(_, v)| *v) };
    let (p1, v1) = points[i];
    if p1 == budget_m || i == 0 {
        // Views that stayed put share the path: the last of them has seen the most.
        let same = points[i..].iter().take_while(|(p, _)| *p == p1).map(|(_, v)| *v);
        return same.reduce(f64::max);
    }
    let (p0, v0) = points[i - 1];
    Some(v0 + (v1 - v0) * (budget_m - p0) / (p1 - p0))
}

/// The first view whose value reaches `level`; `None` when none does.
pub fn views_to_reach(values: &[f64], level: f64) -> Option<usize> {
    values.iter().position(|v| *v >= level)
}

/// One trial's anytime measures.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Anytime {
    /// Mean ROI coverage (%) over views 1..=N.
    pub coverage_mean: f64,
    /// Mean F1 (%) over views 1..=N.
    pub f1_mean: f64,
    /// ROI coverage (%) at each camera path of [`PATH_BUDGETS_M`].
    pub coverage_at_path: [f64; 2],
    /// Views to reach [`COVERAGE_LEVEL`], N + 1 when no view does (so a mean over trials counts
    /// a miss as one view past the budget).
    pub views_to_level: f64,
    /// Whether some view reached [`COVERAGE_LEVEL`].
    pub reached_level: bool,
}

impl Anytime {
    /// The measures of trial `t`; `None` without a view after view 0.
    pub fn of(t: &TrialLine) -> Option<Anytime> {
        let coverage: Vec<f64> = t.views.iter().map(|v| v.roi_coverage).collect();
        let f1: Vec<f64> = t.views.iter().map(|v| v.f1).collect();
        let points: Vec<(f64, f64)> = t.views.iter().map(|v| (v.trajectory_m, v.roi_coverage)).collect();
        let reached = views_to_reach(&coverage, COVERAGE_LEVEL);
        Some(Anytime {
            coverage_mean: mean_over_views(&coverage)?,
            f1_mean: mean_over_views(&f1)?,
            coverage_at_path: PATH_BUDGETS_M.map(|b| at_path(&points, b).expect("a trial has views")),
            views_to_level: reached.map_or(coverage.len() as f64, |k| k as f64),
            reached_level: reached.is_some(),
        })
    }
}

/// How a column reads its value from a trial (`None` where the trial has none).
type ReadTrial = Box<dyn Fn(&TrialLine) -> Option<f64>>;

/// A measure of the references tables: its column heading, its short name in the paired
/// table, and how to read it from a trial.
struct Column {
    head: String,
    short: String,
    read: ReadTrial,
}

fn columns(last: usize) -> Vec<Column> {
    let at_last = move |f: fn(&nbv_sim::ViewRecord) -> f64| move |t: &TrialLine| t.views.get(last).map(f);
    let column = |head: String, short: String, read: ReadTrial| Column { head, short, read };
    let mut c = vec![
        column(format!("coverage % @{last}"), format!("cov @{last}"), Box::new(at_last(|v| v.roi_coverage))),
        column(format!("F1 % @{last}"), format!("F1 @{last}"), Box::new(at_last(|v| v.f1))),
        column(
            format!("coverage % mean 1–{last}"),
            format!("cov mean 1–{last}"),
            Box::new(|t: &TrialLine| Anytime::of(t).map(|a| a.coverage_mean)),
        ),
        column(
            format!("F1 % mean 1–{last}"),
            format!("F1 mean 1–{last}"),
            Box::new(|t: &TrialLine| Anytime::of(t).map(|a| a.f1_mean)),
        ),
    ];
    for (i, b) in PATH_BUDGETS_M.iter().enumerate() {
        c.push(column(
            format!("coverage % @{b} m path"),
            format!("cov @{b} m"),
            Box::new(move |t: &TrialLine| Anytime::of(t).map(|a| a.coverage_at_path[i])),
        ));
    }
    c.push(column(
        format!("views to {COVERAGE_LEVEL:.0} % (miss: {})", last + 1),
        format!("views to {COVERAGE_LEVEL:.0} %"),
        Box::new(|t: &TrialLine| Anytime::of(t).map(|a| a.views_to_level)),
    ));
    c.push(column(format!("path m @{last}"), format!("path @{last}"), Box::new(at_last(|v| v.trajectory_m))));
    c
}

/// The mean ± standard error of `a − b` over the trials both ran (paired by seed and trial).
pub fn paired(a: &[&TrialLine], b: &[&TrialLine], read: impl Fn(&TrialLine) -> Option<f64>) -> Stat {
    let d: Vec<f64> = matched(a, b).into_iter().filter_map(|(t, other)| Some(read(t)? - read(other)?)).collect();
    Stat::of(&d)
}

/// The references tables of one experiment: every planner's anytime measures, then each
/// planner paired against the floors and the ceiling. Empty when no reference ran.
pub fn tables(registry: &PlannerRegistry, experiment: ExperimentKind, groups: &[(&str, Vec<&TrialLine>)]) -> String {
    let reference = |role: Reference| {
        let name = registry.reference(role)?.name;
        groups.iter().find(|(p, _)| *p == name).map(|(p, ts)| (*p, ts.as_slice()))
    };
    let (floor, local_floor, ceiling) =
        (reference(Reference::Floor), reference(Reference::LocalFloor), reference(Reference::Ceiling));
    if floor.is_none() && local_floor.is_none() && ceiling.is_none() {
        return String::new();
    }
    let last = groups.iter().flat_map(|(_, ts)| ts.iter().map(|t| t.views.len())).max().unwrap_or(1) - 1;
    let cols = columns(last);
    let mut md = String::new();
    let _ = writeln!(md, "#### Against the references: `{experiment}`\n");
    let _ = writeln!(
        md,
        "Anytime measures, mean ± standard error: the mean over views 1–{last} (the area under the curve, normalised), \
         the coverage at a fixed camera path (linear between the views that bracket it; the last view's when the whole \
         path is shorter) and the views needed to reach {COVERAGE_LEVEL:.0} %.\n"
    );
    let _ = writeln!(md, "| planner | {} |", cols.iter().map(|c| c.head.as_str()).collect::<Vec<_>>().join(" | "));
    let _ = writeln!(md, "|---|{}", "---:|".repeat(cols.len()));
    for (p, ts) in groups {
        let cells: Vec<String> = cols
            .iter()
            .map(|c| {
                let v: Vec<f64> = ts.iter().filter_map(|t| (c.read)(t)).collect();
                let s = Stat::of(&v);
                if s.n == 0 {
                    "–".into()
                } else {
                    s.pm(if c.head.starts_with("path") { 2 } else { 1 })
                }
            })
            .collect();
        let _ = writeln!(md, "| {} | {} |", registry.display_name(p), cells.join(" | "));
    }
    md.push('\n');
    let pairing: Vec<(&str, (&str, &[&TrialLine]))> = [("floor", floor), ("local floor", local_floor)]
        .into_iter()
        .filter_map(|(what, r)| r.map(|r| (what, r)))
        .collect();
    let shown = [0usize, 2, 4, 5];
    if !pairing.is_empty() || ceiling.is_some() {
        let mut heads = Vec::new();
        for (_, (name, _)) in &pairing {
            for &c in &shown {
                heads.push(format!("Δ {} vs {}", cols[c].short, registry.display_name(name)));
            }
        }
        if ceiling.is_some() {
            heads.push(format!("share of the oracle's gain @{last}"));
            heads.push("oracle − planner: lowest over views (view)".into());
        }
        let _ = writeln!(
            md,
            "Paired per trial: ROI coverage (%) differences, mean ± standard error (positive: the planner is ahead \
             of the reference); the share of the oracle's coverage gain over view 0 that the planner makes on the \
             same trials; and the lowest over views 1–{last} of the oracle's lead.\n"
        );
        let _ = writeln!(md, "| planner | {} |", heads.join(" | "));
        let _ = writeln!(md, "|---|{}", "---:|".repeat(heads.len()));
        for (p, ts) in groups {
            let mut cells = Vec::new();
            for (_, (name, refs)) in &pairing {
                for &c in &shown {
                    cells.push(if p == name { "–".into() } else { paired(ts, refs, &cols[c].read).pm_signed(1) });
                }
            }
            if let Some((oracle, refs)) = ceiling {
                let gain = |t: &TrialLine| Some(t.views.get(last)?.roi_coverage - t.views.first()?.roi_coverage);
                // The ratio of the mean gains over the same trials (those both ran).
                let pairs = matched(ts, refs);
                let mine: Vec<f64> = pairs.iter().filter_map(|(a, _)| gain(a)).collect();
                let its: Vec<f64> = pairs.iter().filter_map(|(_, b)| gain(b)).collect();
                let share = Stat::of(&mine).mean / Stat::of(&its).mean;
                cells.push(if p == &oracle || !share.is_finite() {
                    "–".into()
                } else {
                    format!("{:.0} %", 100.0 * share)
                });
                cells.push(if p == &oracle {
                    "–".into()
                } else {
                    (1..=last)
                        .map(|k| (k, paired(refs, ts, move |t: &TrialLine| t.views.get(k).map(|v| v.roi_coverage))))
                        .filter(|(_, s)| s.n > 0)
                        .min_by(|a, b| a.1.mean.total_cmp(&b.1.mean))
                        .map_or("–".into(), |(k, s)| format!("{} ({k})", s.pm_signed(1)))
                });
            }
            let _ = writeln!(md, "| {} | {} |", registry.display_name(p), cells.join(" | "));
        }
        md.push('\n');
    }
    md
}

/// The pairs of trials (planner's, reference's) with the same seed and trial.
fn matched<'t>(a: &[&'t TrialLine], b: &[&'t TrialLine]) -> Vec<(&'t TrialLine, &'t TrialLine)> {
    let by_trial: BTreeMap<(u64, bool, usize), &TrialLine> =
        b.iter().map(|t| ((t.seed, t.quick, t.trial), *t)).collect();
    a.iter().filter_map(|t| by_trial.get(&(t.seed, t.quick, t.trial)).map(|o| (*t, *o))).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A hand-computed curve: views at paths 0, 0.2, 0.2, 0.5 and 1.1 m with coverage 10, 40,
    /// 50, 70 and 90 %.
    #[test]
    fn anytime_measures_of_a_hand_computed_curve() {
        let coverage = [10.0, 40.0, 50.0, 70.0, 90.0];
        let paths = [0.0, 0.2, 0.2, 0.5, 1.1];
        let points: Vec<(f64, f64)> = paths.iter().copied().zip(coverage).collect();
        // (40 + 50 + 70 + 90) / 4.
        assert_eq!(mean_over_views(&coverage), Some(62.5));
        assert_eq!(mean_over_views(&[10.0]), None);
        // 0.35 m lies between 0.2 m (the later of the two views there: 50 %) and 0.5 m (70 %).
        assert!((at_path(&points, 0.35).unwrap() - 60.0).abs() < 1e-12);
        // Exactly at a shared path: the last view taken there.
        assert_eq!(at_path(&points, 0.2), Some(50.0));
        // 1 m lies between 0.5 m (70 %) and 1.1 m (90 %): 70 + 20 × 0.5 / 0.6.
        assert!((at_path(&points, 1.0).unwrap() - (70.0 + 20.0 * 0.5 / 0.6)).abs() < 1e-12);
        // Beyond the whole path: the last view's coverage.
        assert_eq!(at_path(&points, 5.0), Some(90.0));
        assert_eq!(at_path(&points, 0.0), Some(10.0));
        assert_eq!(views_to_reach(&coverage, 80.0), Some(4));
        assert_eq!(views_to_reach(&coverage, 95.0), None);
        assert_eq!(views_to_reach(&coverage, 10.0), Some(0));
    }
}
