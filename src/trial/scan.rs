//! `nbv scan`: one plant, one arm at the aisle, every node: a global sweep that finds the nodes,
//! then local next-best-view per tracked node on the same map ([`nbv_scan`]).

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use bevy::prelude::*;
use clap::Args;

use nbv_core::class::NodeClass;
use nbv_core::utility::GainMeasure;
use nbv_rerun::RerunRecorderPlugin;
use nbv_robot::ArmPlugin;
use nbv_scan::{prepare_scan, ScanPlugin, ScanReport, ScanSettings, VisitEnd};
use nbv_sim::config::{SceneSpec, TargetNode, TrialConfig};
use nbv_sim::registry::PlannerChoice;
use nbv_sim::{NbvSimPlugins, StopSignal};

use crate::cli::{Finished, MeshFrameArgs};
use crate::planners::{PlannerRegistry, PlannerRegistryExt};
use crate::trial::{self, RecordTarget};

/// Options of `nbv scan`.
#[derive(Args, Debug, Clone)]
pub struct ScanArgs {
    /// Plant preset, stage1 (young) … stage8 (dense canopy).
    #[arg(long, default_value = "stage6")]
    pub plant: nbv_sim::plant::PresetName,
    /// Load the plant from this mesh file (.glb, .gltf, .obj, .ply) instead of growing a preset.
    #[arg(long, value_name = "PATH", conflicts_with = "plant")]
    pub plant_mesh: Option<PathBuf>,
    #[command(flatten)]
    pub mesh: MeshFrameArgs,
    /// Rotation of the plant about its stem, degrees.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub rotation_deg: f64,
    /// Seed of every random choice (plant growth, depth noise, detector, planner).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The scan's view budget: views after view 0 (the sweep's first), sweep and local together;
    /// what the nodes leave goes to a second sweep, so the scan always takes them all.
    #[arg(long, default_value_t = 31)]
    pub views: usize,
    /// Views of the global sweep (view 0 included): 0.45 m in front of the stem, rows from the
    /// bottom of the mapped region to its top, 0.6 m wide.
    #[arg(long, default_value_t = ScanSettings::default().sweep_views)]
    pub sweep_views: usize,
    /// Lowest and highest point of the mapped region, metres above the floor: only nodes
    /// between them count. The default is the trials' target band. On the 8 presets 0.4,1.8
    /// takes in every node the arm can view (their lowest nodes are 0.45 m high, and none above
    /// 1.8 m is viewable); the report's last lines count the nodes outside the region. Sweep
    /// views the arm cannot take at the region's top or bottom give way to a tilted or closer
    /// view of the same point.
    #[arg(long, value_name = "LOW,HIGH", default_value_t = Numbers(ScanSettings::default().region_height_m))]
    pub region_height_m: Numbers<2>,
    /// How the global phase picks its views after view 0: sweep (a fixed boustrophedon), or nbv
    /// (global next-best views: the candidate of greatest voxel gain over the whole region, of
    /// 12 points on the stem's plane, each seen straight and turned by ±30°), or nbv-ray-sum
    /// (the same, ranked by the paper's ray sum I_s, several times cheaper on the region).
    #[arg(long, value_enum, default_value = "sweep")]
    pub global: GlobalArg,
    /// The planner of the local phase, run on each tracked node (and stem gap) in turn on its own
    /// 6 cm ROI.
    #[arg(long, default_value = "screened", conflicts_with = "sweep_only")]
    pub local_planner: String,
    /// No local phase: the global phase alone (give it the whole budget with --sweep-views).
    #[arg(long)]
    pub sweep_only: bool,
    /// Views the local planner plans per node, after the view that brings the camera to it.
    #[arg(long, default_value_t = ScanSettings::default().local_views)]
    pub local_views: usize,
    /// A node's local phase ends early once its track's σ is at or below this, metres; a track
    /// already that sharp gets no visit (default: a quarter of the 2 cm detection radius).
    #[arg(long, default_value_t = ScanSettings::default().local_sigma_m, allow_hyphen_values = true)]
    pub local_sigma_m: f64,
    /// Half-extents of each node's camera region V^C (x, y, z) around its start view, metres
    /// (the trials' 0.2,0.1,0.15 widened in y to the mapped region's half-width).
    #[arg(long, value_name = "X,Y,Z", default_value_t = Numbers(nbv_scan::DEFAULT_LOCAL_CAMERA_HALF_M))]
    pub local_camera_half_m: Numbers<3>,
    /// Visit only tracked nodes, not the stem's gaps (where the tracked nodes' spacing says an
    /// untracked node should be) once every track is visited.
    #[arg(long)]
    pub no_stem_gaps: bool,
    /// Move the camera freely instead of carrying it on the ABB IRB 1200.
    #[arg(long)]
    pub free_camera: bool,
    /// Recording file (default recordings/scan-<plant>-<planner>-seed<N>.rrd).
    #[arg(long, value_name = "PATH", conflicts_with = "no_record")]
    pub record: Option<PathBuf>,
    /// Do not record.
    #[arg(long)]
    pub no_record: bool,
    /// Record only poses, detections, tracks and the queue (no images or voxels).
    #[arg(long)]
    pub no_images: bool,
    /// Also print where the scan's time went, per pipeline stage (the supervisor's re-fusion of
    /// the frame log for each node is charged to "plan"). The scan then runs on one core, as
    /// experiments run each scan; the numbers are the same without it.
    #[arg(long)]
    pub profile: bool,
    /// Write the scan's report (every node, visit and view) as JSON.
    #[arg(long, value_name = "PATH.json")]
    pub out: Option<PathBuf>,
}

/// `--global`: how a scan's global phase picks its views.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum GlobalArg {
    /// The fixed sweep.
    Sweep,
    /// Global next-best views: of 36 candidates, the one of greatest voxel gain G.
    Nbv,
    /// Global next-best views ranked by the paper's ray sum I_s instead of G.
    NbvRaySum,
}

impl GlobalArg {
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

impl ScanArgs {
    /// The trial configuration (plant, sensor, arm, budget, local planner) and the scan's settings.
    pub fn config(&self, registry: &PlannerRegistry) -> (TrialConfig, ScanSettings) {
        let mut cfg = TrialConfig::default_plant();
        let yaw_rad = self.rotation_deg.to_radians();
        cfg.scene = match &self.plant_mesh {
            Some(path) => SceneSpec::PlantMesh {
                path: path.display().to_string(),
                frame: self.mesh.frame(),
                base_m: TrialConfig::default_plant_base_m(),
                yaw_rad,
                target_node: TargetNode::Middle,
            },
            None => SceneSpec::Plant {
                preset: self.plant,
                plant_seed: self.seed,
                base_m: TrialConfig::default_plant_base_m(),
                yaw_rad,
                target_node: TargetNode::Middle,
            },
        };
        cfg.seed = self.seed;
        cfg.views = self.views;
        cfg.planner = registry.default_spec(&self.local_planner);
        if self.free_camera {
            cfg.robot = nbv_sim::config::RobotConfig::free_camera();
        }
        let settings = ScanSettings {
            sweep_views: self.sweep_views,
            global: self.global.phase(),
            local_views: if self.sweep_only { 0 } else { self.local_views },
            local_sigma_m: self.local_sigma_m,
            stem_gaps: !self.no_stem_gaps,
            local_camera_half_m: self.local_camera_half_m.0,
            region_height_m: self.region_height_m.0,
            ..ScanSettings::default()
        };
        (cfg, settings)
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
    pub warnings: Vec<String>,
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
pub(crate) fn mean_p90(mut x: Vec<f64>) -> (f64, f64) {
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

/// Runs `nbv scan` with a local planner of `registry` and prints its summary.
pub fn run(registry: &PlannerRegistry, args: ScanArgs) -> Result<Finished> {
    let (config, settings) = args.config(registry);
    let local = (!args.sweep_only).then(|| registry.default_choice(&config.planner.name));
    let record = if args.no_record {
        RecordTarget::None
    } else {
        let name = format!(
            "scan-{}-{}-seed{}.rrd",
            config.scene.short_name(),
            local.as_ref().map_or("sweep", |p| p.name()),
            config.seed
        );
        RecordTarget::File(args.record.clone().unwrap_or_else(|| std::path::Path::new("recordings").join(name)))
    };
    if let Some(path) = &args.out {
        crate::cli::check_writable(path)?;
    }
    let stop = trial::stop_on_ctrl_c("stopping after this view (Ctrl-C again to abort)…");
    let options = ScanRunOptions {
        record: record.clone(),
        log_images: !args.no_images,
        profile: args.profile,
        single_threaded: args.profile,
    };
    let (outcome, profile) = run_scan(config, settings, local, &options, stop)?;
    println!("{}", summary(&outcome));
    if let Some(profile) = &profile {
        let set_up = std::time::Duration::from_secs_f64(outcome.set_up_s);
        println!("{}", crate::report::table::stage_profile_table(set_up, profile, outcome.report.views.len()));
    }
    for w in &outcome.warnings {
        eprintln!("warning: {w}");
    }
    if let Some(rss) = peak_rss_bytes() {
        println!("peak RSS {:.0} MB", rss as f64 / 1e6);
    }
    if let Some(path) = &args.out {
        let json = serde_json::to_string_pretty(&outcome).context("serialising the scan report")?;
        std::fs::write(path, json).with_context(|| format!("cannot write {}", path.display()))?;
        println!("report: {}", path.display());
    }
    if let RecordTarget::File(p) = &record {
        println!("recording: {}  (open with: rerun {})", p.display(), p.display());
    }
    Ok(if outcome.completed { Finished::Completed } else { Finished::Interrupted })
}

/// A check's answer for the tables: yes, no, or – for a report written before the check.
fn yes_no(answer: Option<bool>) -> &'static str {
    match answer {
        Some(true) => "yes",
        Some(false) => "no",
        None => "–",
    }
}
