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
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use nbv_scan::ScanSettings;
use nbv_sim::config::{TargetNode, TrialConfig};
use nbv_sim::registry::PlannerChoice;

use crate::experiments::BatchRun;
use crate::planners::{PlannerRegistry, PlannerRegistryExt};

use crate::experiments::{NodePlants, Scenes};
use crate::trial::scan::{run_scan, GlobalArg, ScanOutcome, ScanRunOptions};
use crate::trial::RecordTarget;

/// Rotations of each plant about its stem (60° apart).
pub const ROTATIONS: usize = 6;
/// Views after view 0 that every arm has, unless `--scan-views` says otherwise.
pub const BUDGET_VIEWS: usize = 31;
/// Views of the sweep before a local planner takes over.
pub const LOCAL_SWEEP_VIEWS: usize = 8;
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
    /// The global phase.
    pub global: GlobalArg,
    /// The local planner's registered name (or a planner's run from outside the app).
    pub local: Option<String>,
}

impl ArmKey {
    /// The arm of `global` followed by the planner `local` (`None`: the global phase alone).
    fn new(global: GlobalArg, local: Option<&str>) -> Self {
        Self { global, local: local.map(str::to_owned) }
    }

    /// True for the sweep alone, the arm every other is paired with.
    pub fn is_sweep_alone(&self) -> bool {
        self.global == GlobalArg::Sweep && self.local.is_none()
    }

    /// The order tables list arms in: the sweep alone, then after the sweep the planners as the
    /// experiments list them; then the same after each other global phase.
    pub fn table_order(&self, registry: &PlannerRegistry) -> (GlobalArg, bool, usize, Option<String>) {
        let planner = self.local.as_deref().map_or(0, |p| registry.table_order(p));
        (self.global, self.local.is_some(), planner, self.local.clone())
    }
}

impl std::fmt::Display for ArmKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match (self.global, &self.local) {
            // A local planner after the sweep is the planner's name alone.
            (GlobalArg::Sweep, Some(p)) => f.write_str(p),
            (g, None) => f.write_str(g.name()),
            (g, Some(p)) => write!(f, "{}+{p}", g.name()),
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
        let (global, local) = match name.split_once('+') {
            Some((g, p)) => (g, Some(p)),
            None => (name.as_str(), None),
        };
        Ok(match global.parse::<GlobalArg>() {
            // `sweep+…` is never written: a planner after the sweep is its name alone.
            Ok(GlobalArg::Sweep) if local.is_some() => Self { global: GlobalArg::Sweep, local: Some(name) },
            Ok(g) => Self { global: g, local: local.map(str::to_owned) },
            // A local planner after the sweep.
            Err(_) => Self { global: GlobalArg::Sweep, local: Some(name) },
        })
    }
}

/// What sets a scan's table apart: its budget (views after view 0) and its region's heights
/// (as bits, so that it orders and compares exactly).
pub type TableKey = (usize, [u64; 2]);

/// The [`TableKey`] of a budget and a region's heights (metres).
fn table_key(budget: usize, region_height_m: [f64; 2]) -> TableKey {
    (budget, region_height_m.map(f64::to_bits))
}

impl ScanLine {
    pub fn key(&self) -> ScanKey {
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

    pub fn table_key(&self) -> TableKey {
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
        let global = self.key.global.phase();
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

/// Which plant scans a batch runs, with which arms, and where their lines go: `nbv experiment
/// plants`'s settings.
#[derive(Clone, Debug)]
pub struct PlantScanBatch {
    /// The scans it runs, where and how many at once (the results file's default:
    /// `results/plants[-<folder>][-views<N>][-height…][-quick].jsonl`).
    pub run: BatchRun,
    /// Views after view 0 in every arm.
    pub budget: usize,
    /// The mapped region's lowest and highest point, metres (`None`: the scan's default).
    pub region_height_m: Option<[f64; 2]>,
    /// The global phases, each alone and before each local planner.
    pub global: Vec<GlobalArg>,
    /// The local planners (registered names), run with their defaults.
    pub planners: Vec<String>,
}

/// Runs (the pending part of) the plant scans with `registry`'s planners, appending one line
/// per finished scan.
pub fn run(registry: &PlannerRegistry, args: &PlantScanBatch) -> Result<crate::Finished> {
    args.run.validate()?;
    let scenes = &args.run.scenes;
    let budget = args.budget;
    let region_height_m = args.region_height_m.unwrap_or(ScanSettings::default().region_height_m);
    ScanSettings { region_height_m, ..ScanSettings::default() }.validate().context("--scan-region-height-m")?;
    let folder = scenes.plants.folder_suffix();
    let out = args.run.out.clone().unwrap_or_else(|| {
        PathBuf::from("results").join(format!(
            "plants{}{}{}.jsonl",
            folder.unwrap_or_default(),
            table_suffix(budget, region_height_m),
            if args.run.quick { "-quick" } else { "" }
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
    let n = scan_count(args.run.quick, &scenes.plants);
    // Scan-major order, so an interrupted batch has comparable scans for every arm.
    let all: Vec<(usize, &Arm)> = (0..n).flat_map(|s| arms.iter().map(move |a| (s, a))).collect();
    let in_shard: Vec<(usize, &Arm)> =
        all.iter().enumerate().filter(|(i, _)| args.run.in_shard(*i)).map(|(_, x)| *x).collect();
    let table = table_key(budget, region_height_m);
    let pending: Vec<(usize, &Arm)> = in_shard
        .iter()
        .copied()
        .filter(|(s, a)| !done.contains(&(*s, a.key.clone(), args.run.seed, args.run.quick, table)))
        .collect();
    eprintln!(
        "plant scans{}: {} in this shard, {} already in {}, {} to run",
        args.run.subset_note(),
        crate::experiments::batch::Noun::SCANS.count(in_shard.len()),
        in_shard.len() - pending.len(),
        out.display(),
        pending.len()
    );
    let plan = ScanPlan { scenes, seed: args.run.seed, quick: args.run.quick, budget, region_height_m };
    // Running share of the reachable nodes found per arm, for the progress bar.
    let found: std::sync::Mutex<BTreeMap<ArmKey, (f64, usize)>> = Default::default();
    crate::experiments::batch::run_batch(
        &pending,
        args.run.jobs,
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
        None,
    )
}

/// Share (%) of the scan's reachable nodes localised within 2 cm.
pub fn found_share(line: &ScanLine) -> f64 {
    let nodes = &line.outcome.report.nodes;
    100.0 * nodes.iter().filter(|n| n.found).count() as f64 / nodes.len().max(1) as f64
}

/// What [`table_name`] and the default results file add to `plants` for a budget and region.
pub fn table_suffix(budget: usize, region_height_m: [f64; 2]) -> String {
    let views = if budget == BUDGET_VIEWS { String::new() } else { format!("-views{budget}") };
    let height = if region_height_m == ScanSettings::default().region_height_m {
        String::new()
    } else {
        // Millimetres: a dot would read as the figures' file extension.
        format!("-height{:.0}-{:.0}mm", region_height_m[0] * 1e3, region_height_m[1] * 1e3)
    };
    views + &height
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
