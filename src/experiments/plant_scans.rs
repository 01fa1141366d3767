//! `nbv experiment plants`: whole-plant scans ([`nbv_scan`]) of every plant in six rotations,
//! the sweep alone against the sweep followed by each local planner, at one view budget; and
//! their table and figure for `nbv report`. With `--global nbv` the same arms run with global
//! next-best views in place of the sweep.
//!
//! # Protocol
//! Scan `s` of a plant set is plant `s / 6` (a preset, grown with the experiment seed, or a file
//! of `--plants`) turned by `(s mod 6) · 60°` about its stem, at the default base (0.65 m in
//! front of the arm's pedestal). Its simulation seed is
//! `experiment_trial(seed, PLANTS_EXPERIMENT, s)`, the same for every arm. Every arm has
//! [`BUDGET_VIEWS`] views after view 0: the sweep arm sweeps with all of them, the local arms
//! sweep [`LOCAL_SWEEP_VIEWS`] and give the rest to their planner (and, once nothing is left to
//! visit, to a second sweep). `--quick` scans three plants (stage2, stage5, stage8) unturned.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use nbv_scan::ScanSettings;
use nbv_sim::config::{TargetNode, TrialConfig};
use nbv_sim::registry::PlannerChoice;

use crate::planners::{PlannerRegistry, PlannerRegistryExt};

use crate::experiments::{ExperimentArgs, NodePlants, Scenes};
use crate::report::Stat;
use crate::trial::scan::{run_scan, GlobalArg, ScanOutcome, ScanRunOptions};
use crate::trial::RecordTarget;

/// Rotations of each plant about its stem (60° apart).
pub const ROTATIONS: usize = 6;
/// Views after view 0 that every arm has, unless `--scan-views` says otherwise.
pub const BUDGET_VIEWS: usize = 31;
/// Views of the sweep before a local planner takes over.
pub const LOCAL_SWEEP_VIEWS: usize = 8;
/// The sweep arm's name in results files.
const SWEEP_ARM: &str = "sweep";
/// The global phases other than the sweep: the arm name in results files (alone, and the prefix
/// of their local arms' names, `nbv+screened`), the table's label and the figure legend's.
const GLOBAL_ARMS: [(GlobalArg, &str, &str, &str); 2] = [
    (GlobalArg::Nbv, "nbv", "global NBV on G", "G-NBV"),
    (GlobalArg::NbvRaySum, "nbv_ray_sum", "global NBV on I_s", "I-NBV"),
];

/// One finished scan: a line of the results file.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ScanLine {
    /// Always "plants".
    pub experiment: String,
    /// Scan index within the plant set (the same plant, rotation and seed for every arm).
    pub scan: usize,
    /// The arm: its global phase and local planner.
    pub arm: ArmKey,
    /// Experiment seed.
    pub seed: u64,
    /// True when this scan belongs to the `--quick` subset run.
    pub quick: bool,
    /// Wall time of the scan, set-up and evaluation included, seconds.
    pub elapsed_s: f64,
    /// The scan's configuration, report and costs.
    pub outcome: ScanOutcome,
}

/// Identity of a scan across runs and shards: scan, arm, seed, quick, and its table.
type ScanKey = (usize, ArmKey, u64, bool, TableKey);

/// A scan's arm: a global phase (the sweep, or global next-best views), alone or followed by a
/// local planner. Results files write it `sweep`, `screened` (after the sweep), `nbv` or
/// `nbv+screened` (after global next-best views on G), `nbv_ray_sum+gradient`.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct ArmKey {
    /// The global phase: its position in [`GLOBAL_ARMS`], `None` for the sweep.
    global: Option<usize>,
    /// The local planner's registered name (or a planner's run from outside the app).
    local: Option<String>,
}

impl ArmKey {
    /// The arm of `global` followed by the planner `local` (`None`: the global phase alone).
    fn new(global: GlobalArg, local: Option<&str>) -> Self {
        Self { global: GLOBAL_ARMS.iter().position(|(g, ..)| *g == global), local: local.map(str::to_owned) }
    }

    /// Its global phase.
    fn global_phase(&self) -> GlobalArg {
        self.global.map_or(GlobalArg::Sweep, |g| GLOBAL_ARMS[g].0)
    }

    /// True for the sweep alone, the arm every other is paired with.
    fn is_sweep_alone(&self) -> bool {
        self.global.is_none() && self.local.is_none()
    }

    /// The order tables list arms in: the sweep alone, then after the sweep the planners as the
    /// experiments list them; then the same after each other global phase.
    fn table_order(&self, registry: &PlannerRegistry) -> (Option<usize>, bool, usize, Option<String>) {
        let planner = self.local.as_deref().map_or(0, |p| registry.table_order(p));
        (self.global, self.local.is_some(), planner, self.local.clone())
    }
}

impl std::fmt::Display for ArmKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match (self.global.map(|g| GLOBAL_ARMS[g].1), &self.local) {
            (None, None) => f.write_str(SWEEP_ARM),
            (None, Some(p)) => f.write_str(p),
            (Some(g), None) => f.write_str(g),
            (Some(g), Some(p)) => write!(f, "{g}+{p}"),
        }
    }
}

impl From<ArmKey> for String {
    fn from(arm: ArmKey) -> String {
        arm.to_string()
    }
}

impl TryFrom<String> for ArmKey {
    type Error = String;
    fn try_from(name: String) -> Result<Self, String> {
        if name.is_empty() {
            return Err("an arm has a name".into());
        }
        if name == SWEEP_ARM {
            return Ok(Self { global: None, local: None });
        }
        let (global, local) = match name.split_once('+') {
            Some((g, p)) => (g, Some(p)),
            None => (name.as_str(), None),
        };
        Ok(match GLOBAL_ARMS.iter().position(|(_, n, ..)| *n == global) {
            Some(g) => Self { global: Some(g), local: local.map(str::to_owned) },
            // A local planner after the sweep.
            None => Self { global: None, local: Some(name) },
        })
    }
}

/// What sets a scan's table apart: its budget (views after view 0) and its region's heights
/// (as bits, so that it orders and compares exactly).
type TableKey = (usize, [u64; 2]);

/// The [`TableKey`] of a budget and a region's heights (metres).
fn table_key(budget: usize, region_height_m: [f64; 2]) -> TableKey {
    (budget, region_height_m.map(f64::to_bits))
}

impl ScanLine {
    fn key(&self) -> ScanKey {
        (self.scan, self.arm.clone(), self.seed, self.quick, self.table_key())
    }

    /// The scan's view budget (views after view 0).
    pub fn budget(&self) -> usize {
        self.outcome.trial.views
    }

    /// Lowest and highest point of the scan's mapped region, metres.
    pub fn region_height_m(&self) -> [f64; 2] {
        self.outcome.report.settings.region_height_m
    }

    fn table_key(&self) -> TableKey {
        table_key(self.budget(), self.region_height_m())
    }
}

/// Number of scans per arm.
pub fn scan_count(quick: bool, plants: &NodePlants) -> usize {
    if quick {
        plants.quick().len()
    } else {
        plants.count() * ROTATIONS
    }
}

/// The plant, rotation and seeds of scan `scan` (identical for every arm); the budget is set,
/// the planner is not.
pub fn scan_config(scan: usize, seed: u64, quick: bool, plants: &NodePlants, budget: usize) -> TrialConfig {
    let (plant, rotation) = if quick { (plants.quick()[scan], 0) } else { (scan / ROTATIONS, scan % ROTATIONS) };
    let base_m = TrialConfig::default_plant_base_m();
    let yaw_rad = (rotation as f64 * 360.0 / ROTATIONS as f64).to_radians();
    let mut c = TrialConfig::default_plant();
    c.scene = plants.scene(plant, seed, base_m, yaw_rad, TargetNode::Middle);
    c.views = budget;
    c.seed = nbv_core::seed::experiment_trial(seed, nbv_core::seed::PLANTS_EXPERIMENT, scan as u64);
    c
}

/// One arm to run: its key and its local planner with its parameters.
#[derive(Clone, Debug)]
struct Arm {
    local: Option<PlannerChoice>,
    key: ArmKey,
}

impl Arm {
    fn new(global: GlobalArg, local: Option<PlannerChoice>) -> Self {
        let key = ArmKey::new(global, local.as_ref().map(|p| p.name()));
        Self { local, key }
    }

    fn settings(&self, budget: usize, region_height_m: [f64; 2]) -> ScanSettings {
        let global = self.key.global_phase().phase();
        let base = ScanSettings { global, region_height_m, ..ScanSettings::default() };
        match self.local {
            None => ScanSettings { sweep_views: budget + 1, local_views: 0, ..base },
            Some(_) => ScanSettings { sweep_views: LOCAL_SWEEP_VIEWS.min(budget + 1), ..base },
        }
    }
}

/// What every scan of one run shares: its plants, budget and region.
struct ScanPlan<'a> {
    scenes: &'a Scenes,
    seed: u64,
    quick: bool,
    budget: usize,
    region_height_m: [f64; 2],
}

/// Runs one scan of the experiment without recording.
fn run_one(scan: usize, arm: &Arm, plan: &ScanPlan) -> Result<ScanLine> {
    let ScanPlan { scenes, seed, quick, budget, region_height_m } = *plan;
    let mut config = scan_config(scan, seed, quick, &scenes.plants, budget);
    if let Some(p) = &arm.local {
        config.planner = p.spec();
    }
    let local = arm.local.clone();
    let options =
        ScanRunOptions { record: RecordTarget::None, log_images: false, profile: false, single_threaded: true };
    let started = std::time::Instant::now();
    let settings = arm.settings(budget, region_height_m);
    let (outcome, _) = run_scan(config, settings, local, &options, Arc::new(AtomicBool::new(false)))?;
    Ok(ScanLine {
        experiment: "plants".into(),
        scan,
        arm: arm.key.clone(),
        seed,
        quick,
        elapsed_s: started.elapsed().as_secs_f64(),
        outcome,
    })
}

/// Runs (the pending part of) the plant scans with `registry`'s planners, appending one line
/// per finished scan.
pub fn run(registry: &PlannerRegistry, args: &ExperimentArgs) -> Result<crate::Finished> {
    if args.planner_params.is_some() {
        bail!("--planner-params is for the paper's experiments; the plant scans run each planner's defaults");
    }
    let scenes = Scenes::from_args(&args.scenes)?;
    let budget = args.scan_views.unwrap_or(BUDGET_VIEWS);
    let default_height_m = ScanSettings::default().region_height_m;
    let region_height_m = args.scan_region_height_m.map_or(default_height_m, |h| h.0);
    ScanSettings { region_height_m, ..ScanSettings::default() }.validate().context("--scan-region-height-m")?;
    let folder = args.scenes.plants.as_ref().and_then(|d| d.file_name()).map(|n| format!("-{}", n.to_string_lossy()));
    let out = args.out.clone().unwrap_or_else(|| {
        PathBuf::from("results").join(format!(
            "plants{}{}{}.jsonl",
            folder.unwrap_or_default(),
            table_suffix(budget, region_height_m),
            if args.quick { "-quick" } else { "" }
        ))
    });
    let arms: Vec<Arm> = args
        .global
        .iter()
        .flat_map(|&g| {
            std::iter::once(Arm::new(g, None))
                .chain(args.planners.iter().map(move |p| Arm::new(g, Some(registry.default_choice(p)))))
        })
        .collect();
    let done = crate::experiments::batch::done_keys(&out, |line| {
        serde_json::from_str::<ScanLine>(line).ok().map(|l| l.key())
    })?;
    let n = scan_count(args.quick, &scenes.plants);
    // Scan-major order, so an interrupted batch has comparable scans for every arm.
    let all: Vec<(usize, &Arm)> = (0..n).flat_map(|s| arms.iter().map(move |a| (s, a))).collect();
    let in_shard: Vec<(usize, &Arm)> = all
        .iter()
        .enumerate()
        .filter(|(i, _)| args.shard.is_none_or(|(k, m)| i % m == k - 1))
        .map(|(_, x)| *x)
        .collect();
    let table = table_key(budget, region_height_m);
    let pending: Vec<(usize, &Arm)> = in_shard
        .iter()
        .copied()
        .filter(|(s, a)| !done.contains(&(*s, a.key.clone(), args.seed, args.quick, table)))
        .collect();
    eprintln!(
        "plant scans{}: {} in this shard, {} already in {}, {} to run",
        if args.quick { " (quick)" } else { "" },
        crate::experiments::batch::Noun::SCANS.count(in_shard.len()),
        in_shard.len() - pending.len(),
        out.display(),
        pending.len()
    );
    let plan = ScanPlan { scenes: &scenes, seed: args.seed, quick: args.quick, budget, region_height_m };
    // Running share of the reachable nodes found per arm, for the progress bar.
    let found: std::sync::Mutex<BTreeMap<ArmKey, (f64, usize)>> = Default::default();
    crate::experiments::batch::run_batch(
        &pending,
        args.jobs,
        &out,
        crate::experiments::batch::Noun::SCANS,
        |&(s, arm)| run_one(s, arm, &plan),
        |&(s, arm)| format!("scan {s} {}", arm.key),
        |line: &ScanLine| {
            let mut means = found.lock().expect("progress lock");
            let entry = means.entry(line.arm.clone()).or_default();
            entry.0 += found_share(line);
            entry.1 += 1;
            let text: Vec<String> = means.iter().map(|(a, (sum, n))| format!("{a} {:.1}", sum / *n as f64)).collect();
            format!("nodes found % · {}", text.join(" · "))
        },
    )
}

/// Share (%) of the scan's reachable nodes localised within 2 cm.
fn found_share(line: &ScanLine) -> f64 {
    let nodes = &line.outcome.report.nodes;
    100.0 * nodes.iter().filter(|n| n.found).count() as f64 / nodes.len().max(1) as f64
}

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
    let global = arm.global.map_or("sweep", |g| GLOBAL_ARMS[g].2);
    match arm.local.as_deref() {
        None => format!("{global} alone"),
        Some(p) => format!("{global} + {}", registry.display_name(p)),
    }
}

/// An arm as the figure's legend names it (short: the legend is narrow).
fn arm_legend(registry: &PlannerRegistry, arm: &ArmKey) -> String {
    match (arm.global, arm.local.as_deref()) {
        (None, None) => "sweep alone".into(),
        (None, Some(p)) => format!("+ {}", registry.display_name(p)),
        (Some(g), None) => format!("{} alone", GLOBAL_ARMS[g].3),
        (Some(g), Some(p)) => format!("{} + {}", GLOBAL_ARMS[g].3, registry.display_name(p)),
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
        (None, None) => RGBColor(0, 0, 0),
        (None, Some(p)) => registry.colour(p),
        (Some(g), None) => [RGBColor(214, 39, 40), RGBColor(140, 86, 75)][g % 2],
        (Some(0), Some(p)) => darker(registry.colour(p)),
        // Another global phase's local arms: the planner's colour halfway to white.
        (Some(_), Some(p)) => {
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

/// What [`table_name`] and the default results file add to `plants` for a budget and region.
fn table_suffix(budget: usize, region_height_m: [f64; 2]) -> String {
    let views = if budget == BUDGET_VIEWS { String::new() } else { format!("-views{budget}") };
    let height = if region_height_m == ScanSettings::default().region_height_m {
        String::new()
    } else {
        // Millimetres: a dot would read as the figures' file extension.
        format!("-height{:.0}-{:.0}mm", region_height_m[0] * 1e3, region_height_m[1] * 1e3)
    };
    views + &height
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

#[cfg(test)]
mod tests {
    use super::*;

    fn arm(name: &str) -> ArmKey {
        serde_json::from_value(serde_json::Value::String(name.into())).unwrap()
    }

    #[test]
    fn arm_names_read_back_as_written_and_order_as_the_tables_list_them() {
        let names =
            ["nbv_ray_sum+gradient", "nbv+screened", "screened", "nbv", "sweep", "gradient", "my_python_planner"];
        for name in names {
            assert_eq!(serde_json::to_value(arm(name)).unwrap(), name, "round trip");
        }
        assert_eq!(arm("nbv+screened"), ArmKey::new(GlobalArg::Nbv, Some("screened")));
        assert_eq!(arm("screened"), ArmKey::new(GlobalArg::Sweep, Some("screened")));
        assert!(arm("sweep").is_sweep_alone() && !arm("nbv").is_sweep_alone());
        let mut sorted: Vec<ArmKey> = names.iter().map(|n| arm(n)).collect();
        let registry = crate::planners::builtin();
        sorted.sort_by_key(|a| a.table_order(&registry));
        let sorted: Vec<String> = sorted.iter().map(ToString::to_string).collect();
        assert_eq!(
            sorted,
            ["sweep", "gradient", "screened", "my_python_planner", "nbv", "nbv+screened", "nbv_ray_sum+gradient"]
        );
        assert!(serde_json::from_value::<ArmKey>(serde_json::Value::String(String::new())).is_err());
    }
}
