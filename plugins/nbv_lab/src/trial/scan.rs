//! `nbv scan`: one plant, one arm at the aisle, every node: a global sweep that finds the nodes,
//! then local next-best-view per tracked node on the same map ([`nbv_scan`]).

use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use bevy::prelude::*;

use nbv_core::class::NodeClass;
use nbv_core::utility::GainMeasure;
use nbv_rerun::RerunRecorderPlugin;
use nbv_robot::ArmPlugin;
use nbv_scan::{prepare_scan, ScanPlugin, ScanReport, ScanSettings, VisitEnd};
use nbv_sim::config::TrialConfig;
use nbv_sim::registry::PlannerChoice;
use nbv_sim::{NbvSimPlugins, StopSignal};

use crate::trial::{self, RecordTarget};

/// `--global`: how a scan's global phase picks its views. Results files name it in snake case
/// (`nbv_ray_sum`, [`name`](Self::name)); the command line in kebab case (`nbv-ray-sum`), as every
/// option value.
#[derive(
    clap::ValueEnum,
    strum::IntoStaticStr,
    strum::EnumString,
    strum::EnumIter,
    Clone,
    Copy,
    Debug,
    PartialEq,
    Eq,
    Hash,
    PartialOrd,
    Ord,
)]
#[strum(serialize_all = "snake_case")]
pub enum GlobalArg {
    /// The fixed sweep.
    Sweep,
    /// Global next-best views: of 36 candidates, the one of greatest voxel gain G.
    Nbv,
    /// Global next-best views ranked by the paper's ray sum I_s instead of G.
    NbvRaySum,
}

impl GlobalArg {
    /// Its name in results files: the arm's name alone, and the prefix of its local arms'
    /// (`nbv+screened`).
    pub fn name(self) -> &'static str {
        self.into()
    }

    /// What tables call it.
    pub fn table_label(self) -> &'static str {
        match self {
            GlobalArg::Sweep => "sweep",
            GlobalArg::Nbv => "global NBV on G",
            GlobalArg::NbvRaySum => "global NBV on I_s",
        }
    }

    /// What a figure's legend calls it (short: the legend is narrow).
    pub fn legend_label(self) -> &'static str {
        match self {
            GlobalArg::Sweep => "sweep",
            GlobalArg::Nbv => "G-NBV",
            GlobalArg::NbvRaySum => "I-NBV",
        }
    }

    /// The global phase it names, with its defaults.
    pub fn phase(self) -> nbv_scan::GlobalPhase {
        match self {
            GlobalArg::Sweep => nbv_scan::GlobalPhase::Sweep,
            GlobalArg::Nbv => nbv_scan::GlobalPhase::next_best_view(GainMeasure::VoxelGain),
            GlobalArg::NbvRaySum => nbv_scan::GlobalPhase::next_best_view(GainMeasure::RaySum),
        }
    }
}

/// `N` numbers written comma-separated on the command line (`x,y,z`, `low,high`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Numbers<const N: usize>(pub [f64; N]);

impl<const N: usize> std::fmt::Display for Numbers<N> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let text: Vec<String> = self.0.iter().map(f64::to_string).collect();
        f.write_str(&text.join(","))
    }
}

impl<const N: usize> std::str::FromStr for Numbers<N> {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let v: Vec<f64> = s
            .split(',')
            .map(|x| x.trim().parse::<f64>().map_err(|_| format!("{x:?} is not a number")))
            .collect::<Result<_, _>>()?;
        v.try_into().map(Numbers).map_err(|_| format!("{s:?} is not {N} comma-separated numbers"))
    }
}

/// A finished scan: its report and what it cost.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct ScanOutcome {
    /// The trial configuration the scan ran with (plant, sensor, arm, budget, local planner).
    pub trial: TrialConfig,
    /// Nodes, visits and views, judged against the plant's truth.
    pub report: ScanReport,
    /// Wall time of the scan itself (set-up and evaluation excluded), seconds.
    pub scan_s: f64,
    /// Wall time of building the scene, the arm and the app, seconds.
    pub set_up_s: f64,
    /// Wall time of the evaluation after the scan (the nodes' cube coverage), seconds.
    pub evaluate_s: f64,
    /// Warnings raised during the scan.
    pub warnings: Vec<nbv_sim::WarningRecord>,
    /// False when the scan was stopped before its end.
    pub completed: bool,
}

/// How one scan runs besides its configuration.
#[derive(Clone, Debug)]
pub struct ScanRunOptions {
    /// Where the recording goes.
    pub record: RecordTarget,
    /// Log images and voxels besides poses, tracks and the queue.
    pub log_images: bool,
    /// Time the pipeline's stages ([`nbv_sim::profile::StageProfilePlugin`]).
    pub profile: bool,
    /// Run every system and the fusion on the calling thread (as experiments run each scan, and
    /// as the profile's per-stage times are one core's).
    pub single_threaded: bool,
}

/// Builds and runs one scan; `local` is `None` for the sweep alone. With `options.profile`, the
/// stage profile comes back too.
pub fn run_scan(
    config: TrialConfig,
    settings: ScanSettings,
    local: Option<PlannerChoice>,
    options: &ScanRunOptions,
    stop: Arc<AtomicBool>,
) -> Result<(ScanOutcome, Option<nbv_sim::profile::StageProfile>)> {
    if options.single_threaded {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().context("cannot start the scan's thread")?;
        return pool.install(|| scan_on_this_thread(config, settings, local, options, stop));
    }
    scan_on_this_thread(config, settings, local, options, stop)
}

fn scan_on_this_thread(
    config: TrialConfig,
    settings: ScanSettings,
    local: Option<PlannerChoice>,
    options: &ScanRunOptions,
    stop: Arc<AtomicBool>,
) -> Result<(ScanOutcome, Option<nbv_sim::profile::StageProfile>)> {
    let (record, log_images) = (&options.record, options.log_images);
    let started = Instant::now();
    let (scene, scan): (_, ScanPlugin) = prepare_scan(&config, settings).context("the scan is not valid")?;
    let sim = NbvSimPlugins::with_scene(config.clone(), scene)
        .context("the scan's trial configuration is not valid")?
        .without_trial_evaluation();
    let arm = if config.robot.enabled {
        Some(ArmPlugin::new(&config.robot, sim.scene()).context("cannot set up the arm")?)
    } else {
        None
    };
    let name = format!("scan-{}-seed{}", config.scene.short_name(), config.seed);
    let recording = trial::open_recording(record, &name)?;
    let mut app = App::new();
    app.add_plugins(MinimalPlugins);
    let mut group = bevy::app::PluginGroupBuilder::start::<ScanGroup>().add_group(sim);
    group = match arm {
        Some(arm) => group.add(arm),
        None => group.add(nbv_sim::FreeCameraPlugin),
    };
    if let Some(planner) = local {
        group = planner.add_to(group);
    }
    group = group.add(scan);
    if let Some(stream) = &recording {
        group = group.add(RerunRecorderPlugin { stream: stream.clone(), log_images });
    }
    app.add_plugins(ScanGroup(group));
    if options.profile {
        app.add_plugins(nbv_sim::profile::StageProfilePlugin);
    }
    if options.single_threaded {
        let mut schedules = app.world_mut().resource_mut::<Schedules>();
        for (_, schedule) in schedules.iter_mut() {
            schedule.set_executor(bevy::ecs::schedule::SingleThreadedExecutor::new());
        }
    }
    app.insert_resource(StopSignal(stop));
    let set_up_s = started.elapsed().as_secs_f64();
    let started = Instant::now();
    let (exit, result) = nbv_sim::run_trial(&mut app);
    let scan_s = started.elapsed().as_secs_f64();
    if let AppExit::Error(code) = exit {
        anyhow::bail!("the simulation exited with error code {code}");
    }
    let result = result.context("the scan ended without a result")?;
    let started = Instant::now();
    let report = ScanReport::from_world(app.world()).context("the scan left no state to report")?;
    let evaluate_s = started.elapsed().as_secs_f64();
    if let Some(rec) = recording {
        rec.flush_blocking().context("flushing the recording")?;
    }
    let profile = app.world_mut().remove_resource::<nbv_sim::profile::StageProfile>();
    let outcome = ScanOutcome {
        trial: config,
        report,
        scan_s,
        set_up_s,
        evaluate_s,
        warnings: result.warnings,
        completed: result.completed,
    };
    Ok((outcome, profile))
}

/// The scan's plugins as one group (built by [`run_scan`]).
struct ScanGroup(bevy::app::PluginGroupBuilder);

impl PluginGroup for ScanGroup {
    fn build(self) -> bevy::app::PluginGroupBuilder {
        self.0
    }
}

/// Peak resident memory of this process so far, bytes (Linux; `None` elsewhere).
pub fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Share (%) of `nodes` found, and how many there are.
fn share(nodes: &[&nbv_scan::NodeReport]) -> (f64, usize) {
    let found = nodes.iter().filter(|n| n.found).count();
    (if nodes.is_empty() { f64::NAN } else { 100.0 * found as f64 / nodes.len() as f64 }, nodes.len())
}

/// The mean and 90th percentile (nearest rank) of `x`.
pub fn mean_p90(mut x: Vec<f64>) -> (f64, f64) {
    if x.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    x.sort_by(f64::total_cmp);
    let mean = x.iter().sum::<f64>() / x.len() as f64;
    let rank = ((0.9 * x.len() as f64).ceil() as usize).clamp(1, x.len());
    (mean, x[rank - 1])
}

/// The scan's summary: one line per reachable node, one per visit, and the totals.
pub fn summary(outcome: &ScanOutcome) -> String {
    use std::fmt::Write;
    let r = &outcome.report;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "| node | class | height m | arm can view | in sight from a probe | found | error mm | cube coverage % | best visible % | found at view |"
    );
    let _ = writeln!(s, "|---:|---|---:|---|---|---|---:|---:|---:|---:|");
    for n in &r.nodes {
        let _ = writeln!(
            s,
            "| {} | {} | {:.3} | {} | {} | {} | {} | {:.1} | {:.0} | {} |",
            n.node,
            n.class.label(),
            n.height_m,
            yes_no(n.viewable),
            yes_no(n.in_sight),
            if n.found { "yes" } else { "no" },
            n.error_m.map_or("–".into(), |e| format!("{:.1}", e * 1e3)),
            n.coverage,
            100.0 * n.best_visible,
            n.found_at_view.map_or("–".into(), |v| v.to_string()),
        );
    }
    if !r.visits.is_empty() {
        let _ = writeln!(s, "\n| visit | track | class | first view | views | σ mm at end | ended |");
        let _ = writeln!(s, "|---:|---:|---|---:|---:|---:|---|");
        for (i, v) in r.visits.iter().enumerate() {
            let (track, class) = match (v.track, v.class) {
                (Some(t), Some(c)) => (t.to_string(), c.label().to_string()),
                _ => ("stem gap".to_string(), "–".to_string()),
            };
            let end = match &v.end {
                VisitEnd::Sigma => "σ reached".to_string(),
                VisitEnd::Views => "its views".to_string(),
                VisitEnd::Budget => "budget".to_string(),
                VisitEnd::StartInsideGrid => "start inside its grid".to_string(),
                VisitEnd::Unreachable(failure) => failure.to_string(),
            };
            let _ = writeln!(
                s,
                "| {} | {track} | {class} | {} | {} | {} | {end} |",
                i + 1,
                v.first_view,
                v.views,
                v.sigma_m.map_or("–".into(), |x| format!("{:.1}", x * 1e3)),
            );
        }
    }
    let nodes: Vec<&nbv_scan::NodeReport> = r.nodes.iter().collect();
    let of = |c: NodeClass| nodes.iter().copied().filter(|n| n.class == c).collect::<Vec<_>>();
    let (all, n_all) = share(&nodes);
    let (leaf, n_leaf) = share(&of(NodeClass::Leaf));
    let (fruit, n_fruit) = share(&of(NodeClass::Fruit));
    let (err_mean, err_p90) = mean_p90(r.nodes.iter().filter(|n| n.found).filter_map(|n| n.error_m).collect());
    let coverage = r.nodes.iter().map(|n| n.coverage).sum::<f64>() / r.nodes.len().max(1) as f64;
    let last = r.views.last();
    let _ = writeln!(
        s,
        "\nreachable nodes localised within 2 cm: {all:.1} % of {n_all} (leaf {leaf:.1} % of {n_leaf}, fruit {fruit:.1} % of {n_fruit}); \
         error of those {:.1} mm mean, {:.1} mm P90; {} tracks, {} false; mean cube coverage {coverage:.1} %",
        err_mean * 1e3,
        err_p90 * 1e3,
        r.tracks,
        r.false_tracks,
    );
    let viewable: Vec<&nbv_scan::NodeReport> = r.nodes.iter().filter(|n| n.viewable == Some(true)).collect();
    if r.nodes.iter().all(|n| n.viewable.is_some()) {
        let (found, n_viewable) = share(&viewable);
        let _ = writeln!(
            s,
            "the arm can view {n_viewable} of the {n_all} (a collision-free pose of the arm holding the camera at a probe looking at the node); {found:.1} % of those localised",
        );
        if r.nodes.iter().all(|n| n.in_sight.is_some()) {
            let in_sight: Vec<&nbv_scan::NodeReport> = r.nodes.iter().filter(|n| n.in_sight == Some(true)).collect();
            let (found, n_in_sight) = share(&in_sight);
            let _ = writeln!(
                s,
                "{n_in_sight} of the {n_all} are in the detector's sight from such a probe, the leaves in front included; {found:.1} % of those localised",
            );
        }
        if let Some(o) = r.outside_region {
            let _ = writeln!(
                s,
                "not counted, outside the region: {} nodes below it, {} above, {} beside; of those the arm could view {}, {} and {}",
                o.below.nodes, o.above.nodes, o.beside.nodes, o.below.viewable, o.above.viewable, o.beside.viewable
            );
        }
    }
    if let Some(last) = last {
        let _ = writeln!(
            s,
            "{} views ({} sweep), camera path {:.2} m, {} utility calls; scan {:.1} s (re-fusing the log for {} nodes: {:.1} s), set-up {:.1} s, evaluation {:.1} s; frame log {:.0} MB",
            r.views.len(),
            r.views.iter().filter(|v| v.phase == nbv_scan::ScanPhase::Sweep).count(),
            last.path_m,
            last.utility_calls,
            outcome.scan_s,
            r.visits.iter().filter(|v| v.end.reached()).count(),
            r.replay_s,
            outcome.set_up_s,
            outcome.evaluate_s,
            r.frame_log_bytes as f64 / 1e6,
        );
    }
    let curve: Vec<String> = r.views.iter().map(|v| v.found.to_string()).collect();
    let _ = writeln!(s, "found after each view: {}", curve.join(" "));
    s
}

/// A check's answer for the tables: yes, no, or – for a report written before the check.
fn yes_no(answer: Option<bool>) -> &'static str {
    match answer {
        Some(true) => "yes",
        Some(false) => "no",
        None => "–",
    }
}
