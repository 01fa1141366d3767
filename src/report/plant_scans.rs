//! The plant scans' table and figure for `nbv report` (the scans themselves run in
//! [`crate::experiments::plant_scans`]).

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use crate::experiments::plant_scans::{found_share, table_suffix, ArmKey, ScanLine, TableKey};
use crate::planners::{PlannerRegistry, PlannerRegistryExt};
use crate::report::palette::PlannerColours;
use crate::report::Stat;
use crate::trial::scan::GlobalArg;

/// True when the file's first line is a plant scan (so `nbv report` reads it here).
pub fn is_scan_file(path: &Path) -> bool {
    let Ok(f) = std::fs::File::open(path) else { return false };
    let mut first = String::new();
    if BufReader::new(f).read_line(&mut first).is_err() {
        return false;
    }
    serde_json::from_str::<serde_json::Value>(&first)
        .ok()
        .and_then(|v| v.get("experiment").and_then(|e| e.as_str()).map(|e| e == "plants"))
        .unwrap_or(false)
}

/// Reads scan lines from every file, keeping the first of each key, in (seed, quick, scan, arm)
/// order.
pub fn load(paths: &[PathBuf]) -> Result<Vec<ScanLine>> {
    let mut lines =
        crate::experiments::batch::read_lines(paths, |l| serde_json::from_str::<ScanLine>(l), ScanLine::key)?;
    lines.sort_by(|a, b| {
        (a.table_key(), a.seed, a.quick, a.scan, &a.arm).cmp(&(b.table_key(), b.seed, b.quick, b.scan, &b.arm))
    });
    Ok(lines)
}

/// The arms in table order: the sweep alone, then after the sweep the planners as the
/// experiments list them; then the same after global next-best views.
fn arm_order(registry: &PlannerRegistry, lines: &[ScanLine]) -> Vec<ArmKey> {
    let mut arms: Vec<ArmKey> = lines.iter().map(|l| l.arm.clone()).collect();
    arms.sort_by_key(|a| a.table_order(registry));
    arms.dedup();
    arms
}

/// An arm as tables name it: "sweep alone", "sweep + <planner>", "global NBV alone", "global
/// NBV + <planner>".
fn arm_label(registry: &PlannerRegistry, arm: &ArmKey) -> String {
    let global = arm.global.table_label();
    match arm.local.as_deref() {
        None => format!("{global} alone"),
        Some(p) => format!("{global} + {}", registry.display_name(p)),
    }
}

/// An arm as the figure's legend names it (short: the legend is narrow).
fn arm_legend(registry: &PlannerRegistry, arm: &ArmKey) -> String {
    match (arm.global, arm.local.as_deref()) {
        (GlobalArg::Sweep, Some(p)) => format!("+ {}", registry.display_name(p)),
        (g, None) => format!("{} alone", g.legend_label()),
        (g, Some(p)) => format!("{} + {}", g.legend_label(), registry.display_name(p)),
    }
}

/// An arm's colour in figures: its planner's (black for the sweep alone), darker after global
/// next-best views on G and lighter after those on I_s (red and brown for them alone).
fn arm_colour(registry: &PlannerRegistry, arm: &ArmKey) -> plotters::style::RGBColor {
    use plotters::style::RGBColor;
    let darker = |RGBColor(r, g, b): RGBColor| {
        RGBColor((r as f64 * 0.55) as u8, (g as f64 * 0.55) as u8, (b as f64 * 0.55) as u8)
    };
    match (arm.global, arm.local.as_deref()) {
        (GlobalArg::Sweep, None) => RGBColor(0, 0, 0),
        (GlobalArg::Sweep, Some(p)) => registry.colour(p),
        (GlobalArg::Nbv, None) => RGBColor(214, 39, 40),
        (GlobalArg::NbvRaySum, None) => RGBColor(140, 86, 75),
        (GlobalArg::Nbv, Some(p)) => darker(registry.colour(p)),
        // Another global phase's local arms: the planner's colour halfway to white.
        (GlobalArg::NbvRaySum, Some(p)) => {
            let RGBColor(r, g, b) = registry.colour(p);
            RGBColor(((r as u16 + 255) / 2) as u8, ((g as u16 + 255) / 2) as u8, ((b as u16 + 255) / 2) as u8)
        }
    }
}

/// The scan's identity for pairing arms: (seed, quick, scan).
fn pair_key(l: &ScanLine) -> (u64, bool, usize) {
    (l.seed, l.quick, l.scan)
}

/// The plant scans' table (Markdown) and what `--readme` puts in its block.
pub fn table(registry: &PlannerRegistry, lines: &[ScanLine]) -> String {
    use std::fmt::Write;
    let arms = arm_order(registry, lines);
    let sweep: BTreeMap<_, f64> =
        lines.iter().filter(|l| l.arm.is_sweep_alone()).map(|l| (pair_key(l), found_share(l))).collect();
    let mut s = String::new();
    let _ = writeln!(
        s,
        "| arm | scans | nodes found % | vs sweep (paired) | leaf nodes % | fruit nodes % | error mm mean / P90 | false tracks | cube coverage % | views | path m | utility calls | scan s |"
    );
    let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for arm in &arms {
        let of: Vec<&ScanLine> = lines.iter().filter(|l| &l.arm == arm).collect();
        let stat = |f: &dyn Fn(&ScanLine) -> f64| Stat::of(&of.iter().map(|l| f(l)).collect::<Vec<_>>());
        let class_share = |class: nbv_core::class::NodeClass| {
            let nodes: Vec<_> = of.iter().flat_map(|l| &l.outcome.report.nodes).filter(|n| n.class == class).collect();
            let found = nodes.iter().filter(|n| n.found).count();
            format!("{:.1} ({found}/{})", 100.0 * found as f64 / nodes.len().max(1) as f64, nodes.len())
        };
        let paired: Vec<f64> =
            of.iter().filter_map(|l| sweep.get(&pair_key(l)).map(|base| found_share(l) - base)).collect();
        let vs = if arm.is_sweep_alone() || paired.is_empty() {
            "–".to_string()
        } else {
            let d = Stat::of(&paired);
            format!("{} (n {})", d.pm_signed(1), d.n)
        };
        let (err_mean, err_p90) = crate::trial::scan::mean_p90(
            of.iter().flat_map(|l| &l.outcome.report.nodes).filter(|n| n.found).filter_map(|n| n.error_m).collect(),
        );
        let last =
            |l: &ScanLine, f: fn(&nbv_scan::ScanViewRecord) -> f64| l.outcome.report.views.last().map_or(f64::NAN, f);
        let _ = writeln!(
            s,
            "| {} | {} | {} | {vs} | {} | {} | {:.1} / {:.1} | {} | {} | {} | {} | {} | {} |",
            arm_label(registry, arm),
            of.len(),
            stat(&found_share).pm(1),
            class_share(nbv_core::class::NodeClass::Leaf),
            class_share(nbv_core::class::NodeClass::Fruit),
            err_mean * 1e3,
            err_p90 * 1e3,
            stat(&|l| l.outcome.report.false_tracks as f64).pm(2),
            stat(&|l| {
                let n = &l.outcome.report.nodes;
                n.iter().map(|x| x.coverage).sum::<f64>() / n.len().max(1) as f64
            })
            .pm(1),
            stat(&|l| l.outcome.report.views.len() as f64).pm(1),
            stat(&|l| last(l, |v| v.path_m)).pm(2),
            stat(&|l| last(l, |v| v.utility_calls as f64)).pm(0),
            stat(&|l| l.outcome.scan_s).pm(1),
        );
    }
    let _ = writeln!(
        s,
        "\nMean ± standard error over scans; \"vs sweep\" is the mean of the per-scan differences in nodes found against the sweep alone on the same plant, rotation and seed. Leaf and fruit shares pool the nodes of all scans; the error is that of the nodes found."
    );
    if let Some(line) = viewable_line(lines) {
        let _ = writeln!(s, "\n{line}");
    }
    if let Some(line) = in_sight_line(registry, lines, &arms) {
        let _ = writeln!(s, "\n{line}");
    }
    s
}

/// Each arm's share found of the nodes in the detector's sight from a probe and of the others
/// ([`nbv_scan::arm_can_see`]), pooled over its scans. `None` when a report predates the check.
fn in_sight_line(registry: &PlannerRegistry, lines: &[ScanLine], arms: &[ArmKey]) -> Option<String> {
    let mut parts = Vec::new();
    for arm in arms {
        // (found, nodes) of those in sight, then of the others.
        let mut counts = [[0usize; 2]; 2];
        for n in lines.iter().filter(|l| &l.arm == arm).flat_map(|l| &l.outcome.report.nodes) {
            let c = &mut counts[usize::from(!n.in_sight?)];
            c[0] += usize::from(n.found);
            c[1] += 1;
        }
        let pct = |[found, nodes]: [usize; 2]| 100.0 * found as f64 / nodes.max(1) as f64;
        parts.push(format!(
            "{} {:.1} % ({}/{}) and {:.1} % ({}/{})",
            arm_label(registry, arm),
            pct(counts[0]),
            counts[0][0],
            counts[0][1],
            pct(counts[1]),
            counts[1][0],
            counts[1][1]
        ));
    }
    Some(format!(
        "Found of the nodes in the detector's sight from a probe, and of those in sight from none: {}.",
        parts.join("; ")
    ))
}

/// What the arm could view, over the distinct scans of `lines` (the check depends on the plant
/// and the arm, not on the experiment's arm or the view its scan starts from): the reachable
/// nodes it can view, and those outside the region it could view though no arm maps or counts
/// them. `None` when a report predates the check.
fn viewable_line(lines: &[ScanLine]) -> Option<String> {
    let mut scans: BTreeMap<(u64, bool, usize), &nbv_scan::ScanReport> = BTreeMap::new();
    for l in lines {
        scans.entry(pair_key(l)).or_insert(&l.outcome.report);
    }
    let height_m = lines.first()?.region_height_m();
    let (mut region, mut viewable) = (0, 0);
    // Counted only when every report has the check (older ones do not).
    let mut in_sight = Some(0);
    let mut outside = nbv_scan::OutsideRegion::default();
    for r in scans.values() {
        let o = r.outside_region?;
        for n in &r.nodes {
            region += 1;
            viewable += usize::from(n.viewable?);
            in_sight = in_sight.zip(n.in_sight).map(|(k, seen)| k + usize::from(seen));
        }
        for (sum, part) in
            [(&mut outside.below, o.below), (&mut outside.above, o.above), (&mut outside.beside, o.beside)]
        {
            sum.nodes += part.nodes;
            sum.viewable += part.viewable;
        }
    }
    let detector = lines.first()?.outcome.trial.detector;
    let sight = in_sight.map_or(String::new(), |k| {
        format!(
            " {k} of them ({:.1} %) are in the detector's sight from one of those probes (at least {} pixels and {:.0} % of the node visible, the leaves in front of it included): a reference for the share found, not a bound on it, as a scan's own views are not the probes.",
            100.0 * k as f64 / region.max(1) as f64,
            detector.min_pixels,
            100.0 * detector.min_visible_fraction,
        )
    });
    Some(format!(
        "The arm can view {viewable} of the {region} reachable nodes (junctions {}–{} m high) of these {} scans (a pose of the arm free of collisions with the plant that holds the camera at one of 30 probes looking at the node: {} m away, turned by up to 40° about the vertical and tilted by up to 20°).{sight} Outside the region, which no arm maps or counts, it could view {} of the {} nodes below it, {} of the {} above it and {} of the {} beside it.",
        height_m[0],
        height_m[1],
        scans.len(),
        nbv_scan::VIEW_PROBE_STANDOFFS_M.map(|d| d.to_string()).join(" or "),
        outside.below.viewable,
        outside.below.nodes,
        outside.above.viewable,
        outside.above.nodes,
        outside.beside.viewable,
        outside.beside.nodes,
    ))
}

/// The found-against-views figure: per arm, the share of reachable nodes found after each view
/// with its 95 % band over scans.
pub fn found_figure(registry: &PlannerRegistry, lines: &[ScanLine], stem: &Path) -> Result<()> {
    let arms = arm_order(registry, lines);
    let max_views = lines.iter().map(|l| l.outcome.report.views.len()).max().unwrap_or(0);
    let curves = arms
        .iter()
        .map(|arm| {
            let of: Vec<&ScanLine> = lines.iter().filter(|l| &l.arm == arm).collect();
            let mut mean = Vec::new();
            let mut band = Vec::new();
            for k in 0..max_views {
                // A scan that ended early keeps its last count.
                let at: Vec<f64> = of
                    .iter()
                    .map(|l| {
                        let r = &l.outcome.report;
                        let found = r.views.get(k).or(r.views.last()).map_or(0, |v| v.found);
                        100.0 * found as f64 / r.nodes.len().max(1) as f64
                    })
                    .collect();
                let st = Stat::of(&at);
                let h = st.ci95_half_width();
                let h = if h.is_finite() { h } else { 0.0 };
                mean.push(st.mean);
                band.push((st.mean - h, st.mean + h));
            }
            crate::report::figures::Curve {
                label: arm_legend(registry, arm),
                color: arm_colour(registry, arm),
                x: (0..max_views).map(|k| k as f64).collect(),
                mean,
                band,
            }
        })
        .collect();
    crate::report::figures::metric_figure(
        stem,
        &crate::report::figures::MetricFigure {
            title: format!(
                "Nodes found within 2 cm ({} scans per arm, {} views after view 0)",
                lines.iter().filter(|l| l.arm.is_sweep_alone()).count(),
                lines.first().map_or(0, |l| l.budget())
            ),
            y_label: "nodes found (%)".into(),
            curves,
            clamp: Some((0.0, 100.0)),
            x_axis: Default::default(),
        },
    )
}

/// The name of a table, figure and README block: `plants` for the default budget and region,
/// `plants-views<N>` for another budget, `…-height<LOW>-<HIGH>mm` for another region (its
/// heights to the millimetre).
pub fn table_name(budget: usize, region_height_m: [f64; 2]) -> String {
    format!("plants{}", table_suffix(budget, region_height_m))
}

/// `nbv report` for plant scan files: per budget, the table (`<name>.md`) and the figure
/// (`<name>-found.svg`, `.png`). Returns each budget's name and table.
pub fn report(registry: &PlannerRegistry, paths: &[PathBuf], out: &Path) -> Result<Vec<(String, String)>> {
    let lines = load(paths)?;
    if lines.is_empty() {
        bail!("no plant scans in {}", paths.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "));
    }
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut tables_in: Vec<TableKey> = lines.iter().map(ScanLine::table_key).collect();
    tables_in.dedup();
    let mut tables = Vec::new();
    for key in tables_in {
        let of: Vec<ScanLine> = lines.iter().filter(|l| l.table_key() == key).cloned().collect();
        let name = table_name(key.0, of[0].region_height_m());
        let markdown = table(registry, &of);
        std::fs::write(out.join(format!("{name}.md")), &markdown)?;
        found_figure(registry, &of, &out.join(format!("{name}-found")))?;
        tables.push((name, markdown));
    }
    Ok(tables)
}
