//! The `nbv` command line: its options, `nbv run`, and the dispatch to every subcommand.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, CommandFactory, FromArgMatches, Parser, Subcommand, ValueEnum};
use nalgebra::Vector3;

use crate::error::invalid_input;
use crate::experiments::{self as experiment, scenes};
use crate::planners::{self, PlannerRegistry, PlannerRegistryExt};
use crate::report::{self, ablation, table};
use crate::tools::{bench, compare, diagnose, plant};
use crate::trial::{self, RecordTarget, RunOptions};
use nbv_core::utility::GainMeasure;
use nbv_sim::config::{OccluderSide, PlannerSpec, SceneSpec, TrialConfig};

/// Headless simulation of a robot arm with an RGB-D camera planning viewpoints to see occluded
/// tomato-plant nodes (GradientNBV, ICRA 2024). With no subcommand, runs `nbv run` with its
/// defaults: preset stage2, its middle node (hidden from view 0), 5 views, the ScreenedNBV
/// planner, recorded to recordings/stage2-screened-seed0.rrd.
#[derive(Parser, Debug)]
#[command(name = "nbv", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run one trial, print its per-view table and record it to Rerun.
    Run(RunArgs),
    /// Run several planners (by default those the experiments run) on one and the same
    /// trial and print them side by side; records nothing.
    Compare(compare::CompareArgs),
    /// Measure fusion, utility + gradient and rendering on this machine as one JSON line, or
    /// (--trials) where whole trials spend their time, per pipeline stage.
    Bench(bench::BenchArgs),
    /// Run the paper's occlusion (Table I) or node (Table II) experiment as a resumable batch.
    Experiment(experiment::ExperimentArgs),
    /// Merge results files into tables (Markdown, CSV) and PNG plots.
    Report(report::ReportArgs),
    /// One row per planner variant (planner + the parameters it ran with) of both experiments,
    /// beside SamplingNBV on the same trials, and the coverage-against-path figure.
    Ablation(ablation::AblationArgs),
    /// Plant presets as files: `nbv plant export --plant stage4 --out plant.glb`.
    Plant(plant::PlantArgs),
    /// How well the ray sum I_s and the voxel gain G (both visit models) rank local candidates
    /// by what they really gain (ROI coverage, target visibility) on copies of the map; counted
    /// in no results.
    Diagnose(diagnose::DiagnoseArgs),
    /// Scan a whole plant: a global sweep finds the nodes, then a local planner takes
    /// next-best views of each tracked node in turn, on the same map; prints every node found
    /// or missed against the plant's truth and records the scan.
    Scan(crate::trial::scan::ScanArgs),
    /// Measure how hard an experiment's scenes are at view 0 (ROI coverage, targets hidden),
    /// per plant preset or occluder side, as a Markdown table.
    Scenes(scenes::ScenesArgs),
}

/// `--scene`: which kind of scene a trial simulates.
#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum SceneKind {
    /// A procedural tomato plant (see --plant and --target-node).
    Plant,
    /// The occlusion experiment: one target object and a box occluder (see --occluder).
    Occlusion,
}

/// `--mesh-units` and `--mesh-up`: how to read a plant mesh file's coordinates.
#[derive(Args, Debug, Clone, Copy, Default)]
pub struct MeshFrameArgs {
    /// Units of the plant mesh file's coordinates.
    #[arg(long, value_enum, default_value_t)]
    pub mesh_units: nbv_sim::plant_file::MeshUnits,
    /// Up axis of the plant mesh file (auto: y for glTF, as its specification says; z for OBJ
    /// and PLY).
    #[arg(long, value_enum, default_value_t)]
    pub mesh_up: nbv_sim::plant_file::MeshUp,
}

impl MeshFrameArgs {
    /// The frame the two options describe.
    pub fn frame(self) -> nbv_sim::plant_file::MeshFrame {
        nbv_sim::plant_file::MeshFrame { units: self.mesh_units, up: self.mesh_up }
    }
}

/// `--occluder`: a side of [`OccluderSide`], or `none` for the scene without its box.
fn parse_occluder(s: &str) -> Result<Option<OccluderSide>, String> {
    match s {
        "none" => Ok(None),
        side => side.parse().map(Some).map_err(|e: nbv_sim::SimError| format!("{e}, or none")),
    }
}

/// `--occluder`'s parser, whose choices (in `--help`) are every side, then `none`.
fn occluder_parser() -> impl clap::builder::TypedValueParser<Value = Option<OccluderSide>> {
    use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};
    let sides = OccluderSide::value_variants().iter().filter_map(ValueEnum::to_possible_value);
    PossibleValuesParser::new(sides.chain([PossibleValue::new("none").help("No occluder")]))
        .try_map(|s| parse_occluder(&s))
}

/// The scene and the trial's course: what `nbv run` and `nbv compare` share.
#[derive(Args, Debug, Clone)]
pub struct TrialArgs {
    /// Scene to simulate.
    #[arg(long, value_enum, default_value = "plant")]
    pub scene: SceneKind,
    /// Plant preset, stage1 (young) … stage8 (dense canopy).
    #[arg(long, default_value = DEFAULT_PLANT)]
    pub plant: nbv_sim::plant::PresetName,
    /// Load the plant from this mesh file (.glb, .gltf, .obj, .ply) instead of growing a preset;
    /// docs/experiments.md ("Plants from mesh files") says how parts and nodes are named.
    #[arg(long, value_name = "PATH", conflicts_with_all = ["plant", "occluder"])]
    pub plant_mesh: Option<PathBuf>,
    #[command(flatten)]
    pub mesh: MeshFrameArgs,
    /// Target node: bottom, middle, top (among nodes 0.55–1.45 m high) or a node index.
    #[arg(long, default_value = "middle")]
    pub target_node: nbv_sim::config::TargetNode,
    /// Side of the target the box occluder covers (occlusion scene).
    #[arg(long, default_value = "left", value_parser = occluder_parser())]
    // Written out in full so that clap takes `none` as a value rather than the option as optional.
    pub occluder: std::option::Option<OccluderSide>,
    /// Radius of the occlusion scene's target sphere, metres (default half-fills the 6 cm ROI).
    #[arg(long, value_name = "M", default_value_t = nbv_sim::config::DEFAULT_OCCLUSION_TARGET_RADIUS_M,
          value_parser = experiment::parse_target_radius, conflicts_with = "plant_mesh")]
    pub target_radius_m: f64,
    /// Seed of every random choice (plant growth, depth noise, detector, planner).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Number of planned views after the predefined view 0.
    #[arg(long, default_value_t = 5, value_parser = parse_views, allow_hyphen_values = true)]
    pub views: usize,
    /// Move the camera freely instead of carrying it on the ABB IRB 1200 (no reach limits,
    /// no collisions, straight-line trajectories).
    #[arg(long)]
    pub free_camera: bool,
    /// URDF of the arm carrying the camera (default: the embedded IRB 1200 with an L515,
    /// assets/abb_irb1200_5_09.urdf). It needs a link named camera_optical_frame.
    #[arg(long, value_name = "PATH.urdf", conflicts_with = "free_camera")]
    pub urdf: Option<PathBuf>,
    /// Treat leaves as obstacles for the arm (by default it may brush through leaves, but never
    /// through the stem, trusses, fruits or props).
    #[arg(long, conflicts_with = "free_camera")]
    pub leaves_are_obstacles: bool,
    /// The camera's and the map's resolution: paper (960 × 540, 2 mm voxels) or learning (240 ×
    /// 135, 4 mm voxels, the map cut to what the trial scores: the Gymnasium environments' fast
    /// preset, its fidelity in docs/gymnasium.md).
    #[arg(long, default_value = "paper", value_parser = parse_fidelity)]
    pub fidelity: nbv_sim::config::Fidelity,
}

/// Parses `--fidelity`: `paper` or `learning`.
pub fn parse_fidelity(s: &str) -> Result<nbv_sim::config::Fidelity, String> {
    serde_json::from_value(serde_json::Value::String(s.to_string()))
        .map_err(|_| format!("{s:?} is not a fidelity (expected paper or learning)"))
}

/// The embedded default trial's plant: on it, with its middle node and seed 0, the target is
/// hidden from view 0, so the first run shows a planner finding it.
const DEFAULT_PLANT: &str = "stage2";

/// Options of `nbv run`.
#[derive(Args, Debug, Clone)]
pub struct RunArgs {
    #[command(flatten)]
    pub trial: TrialArgs,
    /// Planner (ScreenedNBV is this project's; GradientNBV and SamplingNBV the paper's).
    #[arg(long, default_value = "screened")]
    planner: String,
    /// The planner's own options, when any was given, read into its spec ([`parse_from`]).
    #[arg(skip)]
    planner_flags: Option<PlannerSpec>,
    /// Recording file (default recordings/<scene>-<planner>-seed<N>.rrd).
    #[arg(long, value_name = "PATH", conflicts_with_all = ["no_record", "connect"])]
    record: Option<PathBuf>,
    /// Do not record.
    #[arg(long)]
    no_record: bool,
    /// Stream to a running Rerun viewer instead of a file (host:port or a rerun+http:// URL).
    /// If nothing accepts a connection there within 3 s, the run ends before it starts.
    #[arg(long, value_name = "ADDR", conflicts_with = "no_record")]
    connect: Option<String>,
    /// Record only poses, detections and metrics (no images or voxels): small files.
    #[arg(long)]
    no_images: bool,
    /// The planner's parameters as JSON, read by the planner itself as in a trial file (fields
    /// left out keep their defaults; a typo is an error naming the field), e.g.
    /// `--planner screened --planner-params '{"candidates":24,"probes":3}'`. Any planner's, the
    /// same way; a planner's own options (below, from its crate) are shorthands for some of them.
    #[arg(long, value_name = "JSON", value_parser = experiment::parse_json, conflicts_with = "config")]
    planner_params: Option<serde_json::Value>,
    /// What the planner's utility counts: ray_sum (the paper's I_s, a voxel once per ray and
    /// sample through it), voxel_gain (G, each ROI voxel's entropy once, weighted by the
    /// chance the view observes it) or voxel_gain_chord (G with a ray's visits the lengths it
    /// runs inside the voxels it crosses, at about 0.6× the cost). Default: the planner's own (ScreenedNBV: voxel_gain,
    /// GradientNBV and SamplingNBV: ray_sum). A shorthand for the planner's `objective`
    /// parameter, so only for planners that evaluate a utility.
    #[arg(long, value_enum, value_name = "MEASURE", conflicts_with = "config")]
    objective: Option<GainMeasure>,
    /// Write the per-view metrics and the full configuration as JSON.
    #[arg(long, value_name = "PATH.json")]
    pub metrics: Option<PathBuf>,
    /// Also print where the trial's time went, per pipeline stage (render, detect, score, fuse,
    /// plan, …). The trial then runs on one core, as the experiment sweeps run each trial, so
    /// each stage's wall time is its CPU time; the numbers are the same as without it.
    #[arg(long)]
    pub profile: bool,
    /// Run the trial configuration in this JSON file instead of building one from the options
    /// above: a `--metrics` file (its "trial"), a line of an experiment's results (its
    /// "config"), or a bare configuration. Replays any recorded trial exactly.
    #[arg(long, value_name = "PATH.json")]
    config: Option<PathBuf>,
}

pub(crate) fn parse_views(s: &str) -> Result<usize, String> {
    let v: i64 = s.parse().map_err(|_| format!("{s:?} is not a whole number"))?;
    if v <= 0 {
        return Err(format!("views must be at least 1, got {v}"));
    }
    Ok(v as usize)
}

/// `RunArgs` alone, to get its defaults from clap itself (one source of truth).
#[derive(Parser)]
struct RunDefaults {
    #[command(flatten)]
    args: RunArgs,
}

impl Default for RunArgs {
    fn default() -> Self {
        RunDefaults::parse_from(["nbv"]).args
    }
}

impl TrialArgs {
    /// The trial these options describe, run by `planner`.
    pub fn config(&self, planner: PlannerSpec) -> TrialConfig {
        let mut cfg = match self.scene {
            SceneKind::Plant => {
                let mut c = TrialConfig::default_plant();
                if let SceneSpec::Plant { preset, plant_seed, base_m, yaw_rad, target_node } = &mut c.scene {
                    *preset = self.plant;
                    *plant_seed = self.seed;
                    *target_node = self.target_node;
                    if let Some(path) = &self.plant_mesh {
                        c.scene = SceneSpec::PlantMesh {
                            path: path.display().to_string(),
                            frame: self.mesh.frame(),
                            base_m: *base_m,
                            yaw_rad: *yaw_rad,
                            target_node: self.target_node,
                        };
                    }
                }
                c
            }
            SceneKind::Occlusion => {
                let mut c = TrialConfig::occlusion(self.occluder);
                if let SceneSpec::Occlusion { target_radius_m, .. } = &mut c.scene {
                    *target_radius_m = self.target_radius_m;
                }
                c.start_camera_offset_m = Vector3::new(-0.35, 0.0, 0.0);
                c
            }
        };
        cfg.seed = self.seed;
        cfg.views = self.views;
        if self.free_camera {
            cfg.robot = nbv_sim::config::RobotConfig::free_camera();
        }
        cfg.robot.urdf = self.urdf.as_ref().map(|p| p.display().to_string());
        cfg.robot.leaves_are_obstacles = self.leaves_are_obstacles;
        cfg.planner = planner;
        self.fidelity.apply(&mut cfg);
        cfg
    }
}

impl RunArgs {
    /// The trial to run, with the planner and its options (the error names a parameter's field).
    fn config(&self, registry: &PlannerRegistry) -> Result<TrialConfig> {
        let mut planner = if let Some(params) = &self.planner_params {
            let spec = PlannerSpec::with_params(self.planner.as_str(), params.clone());
            registry.resolve(&spec).map_err(|e| anyhow::Error::new(e).context("--planner-params"))?.spec()
        } else if let Some(spec) = &self.planner_flags {
            spec.clone()
        } else {
            // `nbv` alone runs ScreenedNBV, which a registry without it names as unknown.
            registry.defaults(&self.planner).map_err(|e| anyhow::Error::new(e).context("--planner"))?.spec()
        };
        if let Some(objective) = self.objective {
            // Parameters are written in full, so a planner that has an objective shows it.
            if planner.params.get("objective").is_none() {
                return Err(invalid_input(format!("--objective: planner {} evaluates no utility", self.planner)));
            }
            // The planner's own parameter type reads the new value.
            let mut params = match planner.params {
                serde_json::Value::Object(map) => map,
                _ => serde_json::Map::new(),
            };
            params.insert("objective".into(), objective.name().into());
            let spec = PlannerSpec::with_params(self.planner.as_str(), params.into());
            planner = registry.resolve(&spec).map_err(|e| anyhow::Error::new(e).context("--objective"))?.spec();
        }
        Ok(self.trial.config(planner))
    }
}

/// Reads a trial configuration from a metrics file, a results line or a bare configuration,
/// its planner's parameters read by that planner of `registry`.
pub fn load_config(registry: &PlannerRegistry, path: &std::path::Path) -> crate::Result<TrialConfig> {
    read_config(registry, path).map_err(Into::into)
}

/// [`load_config`], inside the app.
pub(crate) fn read_config(registry: &PlannerRegistry, path: &std::path::Path) -> Result<TrialConfig> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    // A whole JSON document, or else the first line of a JSON-lines results file.
    let document = if serde_json::from_str::<serde::de::IgnoredAny>(&text).is_ok() {
        text.as_str()
    } else {
        text.lines().next().unwrap_or("")
    };
    let value: serde_json::Value =
        serde_json::from_str(document).with_context(|| format!("{} is not JSON", path.display()))?;
    let wrapper = ["trial", "config"].into_iter().find(|k| value.get(k).is_some_and(|v| v.is_object()));
    let mut inner = wrapper.map_or_else(|| value.clone(), |k| value[k].clone());
    // The configuration is read from its text, not from the parsed value, so that its objects
    // keep the file's key order: a scene's `kind` comes first, and an error inside the scene
    // then names its field (`scene.base_m`). A legacy planner is rewritten in the value first.
    let read = if nbv_sim::planner_spec::upgrade_legacy_planner(&mut inner) {
        serde_path_to_error::deserialize(inner)
    } else {
        let raw = match wrapper {
            Some(key) => {
                let parts: std::collections::HashMap<String, &serde_json::value::RawValue> =
                    serde_json::from_str(document).with_context(|| format!("{} is not JSON", path.display()))?;
                parts[key].get()
            }
            None => document,
        };
        serde_path_to_error::deserialize(&mut serde_json::Deserializer::from_str(raw))
    };
    // The error names the field's path, e.g. `robot.speed_fraction` or `viewz` (unknown field).
    let mut config: TrialConfig = read.map_err(|e| {
        let at = e.path().to_string();
        let at = if at == "." { String::new() } else { format!(" at {at}") };
        invalid_input(format!("{} is not a valid trial configuration{at}: {}", path.display(), e.inner()))
    })?;
    // The planner's parameters are read by the planner itself, named the same way.
    let planner = registry.resolve(&config.planner).map_err(|e| {
        invalid_input(format!("{} is not a valid trial configuration at {}: {}", path.display(), e.field, e.problem))
    })?;
    config.planner = planner.spec();
    Ok(config)
}

/// Runs one trial and reports it.
fn run(registry: &PlannerRegistry, args: RunArgs) -> Result<Finished> {
    let config = match &args.config {
        Some(path) => read_config(registry, path)?,
        None => {
            if args.trial.plant_mesh.is_some() && args.trial.scene != SceneKind::Plant {
                return Err(invalid_input("--plant-mesh needs --scene plant"));
            }
            args.config(registry)?
        }
    };
    let record = if args.no_record {
        RecordTarget::None
    } else if let Some(addr) = &args.connect {
        RecordTarget::Connect(addr.clone())
    } else {
        RecordTarget::File(args.record.clone().unwrap_or_else(|| trial::default_record_path(&config)))
    };
    if let Some(path) = &args.metrics {
        check_writable(path)?;
    }
    // A first Ctrl-C ends the trial after the current view, keeping the recording readable.
    let stop = trial::stop_on_ctrl_c("stopping after this view (Ctrl-C again to abort)…");
    let options = RunOptions {
        record: record.clone(),
        log_images: !args.no_images,
        with_logging: true,
        single_threaded: args.profile,
    };
    let started = std::time::Instant::now();
    let (result, profile) = if args.profile {
        let (result, set_up, profile) = trial::run_profiled(registry, config, &options, stop)?;
        (result, Some((set_up, profile)))
    } else {
        (trial::prepare_with(registry, config, &options, stop)?.run()?, None)
    };
    let elapsed = started.elapsed();
    println!("{}", table::per_view_table(&result));
    if let Some((set_up, profile)) = &profile {
        println!("{}", table::stage_profile_table(*set_up, profile, result.views.len()));
    }
    for w in &result.warnings {
        eprintln!("warning: {w}");
    }
    if let Some(path) = &args.metrics {
        let json = serde_json::to_string_pretty(&result).context("serialising metrics")?;
        std::fs::write(path, json).with_context(|| format!("cannot write metrics to {}", path.display()))?;
        println!("metrics: {}", path.display());
    }
    match &record {
        RecordTarget::File(p) => println!("recording: {}  (open with: rerun {})", p.display(), p.display()),
        RecordTarget::Connect(a) => println!("streamed to the Rerun viewer at {a}"),
        RecordTarget::None => {}
    }
    if let (Some(first), Some(last)) = (result.views.first(), result.views.last()) {
        let found = result
            .views
            .iter()
            .find(|v| v.target_detected)
            .map_or("never".to_string(), |v| format!("at view {}", v.view));
        println!(
            "{} views in {:.2} s{}: ROI coverage {:.1} → {:.1} %, F1 {:.1} → {:.1} %, target detected {found}, camera path {:.2} m, {} utility calls",
            result.views.len(),
            elapsed.as_secs_f64(),
            if result.completed { "" } else { " (stopped early)" },
            first.roi_coverage,
            last.roi_coverage,
            first.f1,
            last.f1,
            last.trajectory_m,
            last.utility_calls
        );
    }
    match &args.config {
        Some(path) => println!("compare the planners on this trial: nbv compare --config {}", path.display()),
        None => println!("compare the planners on this trial: {}", compare::command_for(&args.trial)),
    }
    Ok(if result.completed { Finished::Completed } else { Finished::Interrupted })
}

/// Fails early when a file cannot be created (so a long run does not end in a write error).
pub(crate) fn check_writable(path: &std::path::Path) -> Result<()> {
    if path.is_dir() {
        return Err(invalid_input(format!("cannot write {}: it is a directory", path.display())));
    }
    let existed = path.exists();
    std::fs::OpenOptions::new()
        .append(true)
        .create(true)
        .open(path)
        .with_context(|| format!("cannot write {}", path.display()))?;
    if !existed {
        let _ = std::fs::remove_file(path);
    }
    Ok(())
}

/// How a command ended when it did not fail.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Finished {
    /// It did all it was asked.
    Completed,
    /// Ctrl-C stopped it; what was done is written (exit status 130, as shells report SIGINT).
    Interrupted,
}

/// The options that name one registered planner, by subcommand: their values are the
/// registry's names.
const PLANNER_OPTIONS: [(&str, &str); 3] = [("run", "planner"), ("diagnose", "planner"), ("scan", "local_planner")];

/// The options that name several registered planners, by subcommand: their values are the
/// registry's names, and they default to those that run by default.
const PLANNER_LIST_OPTIONS: [(&str, &str); 2] = [("experiment", "planners"), ("compare", "planners")];

/// The command line's definition with `registry`'s planners: the values (and their `--help`)
/// of the options that name planners, the default planner lists, and each planner's own `nbv
/// run` options ([`nbv_sim::registry::Planner::flags`]).
pub fn command_with(registry: &PlannerRegistry) -> clap::Command {
    // Each subcommand is changed in place, so `--help` keeps their order.
    Cli::command().mut_subcommands(|mut sub| {
        let name = sub.get_name().to_owned();
        for (_, id) in PLANNER_OPTIONS.iter().filter(|(s, _)| *s == name) {
            sub = sub.mut_arg(id, |a| a.value_parser(registry.name_parser()));
        }
        for (_, id) in PLANNER_LIST_OPTIONS.iter().filter(|(s, _)| *s == name) {
            sub = sub.mut_arg(id, |a| {
                a.value_parser(registry.name_parser()).default_value(registry.runs_by_default().join(","))
            });
        }
        if name == "run" {
            // A planner's options are shorthands for its parameters, so they conflict with
            // `--planner-params` and `--config`.
            let flags = registry.flag_ids();
            sub = flags.into_iter().fold(registry.add_flags(sub), |sub, id| {
                sub.mut_arg(id, |a| a.conflicts_with_all(["planner_params", "config"]))
            });
        }
        sub
    })
}

/// The command line's definition with the app's own planners, for the generated CLI reference
/// and the docs' tests.
pub fn command() -> clap::Command {
    command_with(&planners::builtin())
}

/// Parses `args` (the program's name first) as an `nbv` command line of `registry`'s planners:
/// `nbv run`'s planner options are read into the spec of the planner `--planner` names, and
/// another planner's are an error.
fn parse_from<I, T>(registry: &PlannerRegistry, args: I) -> std::result::Result<Cli, clap::Error>
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    let mut command = command_with(registry);
    let matches = command.try_get_matches_from_mut(args)?;
    let mut cli = Cli::from_arg_matches(&matches).map_err(|e| e.format(&mut command))?;
    if let (Some(Command::Run(run)), Some(("run", run_matches))) = (&mut cli.command, matches.subcommand()) {
        run.planner_flags = registry
            .spec_from_flags(&run.planner, run_matches)
            .map_err(|e| command.error(clap::error::ErrorKind::ArgumentConflict, e))?;
    }
    Ok(cli)
}

/// Checks that `args` (the program's name first) parse as an `nbv` command line, without
/// running anything.
pub fn check_args<I, T>(args: I) -> std::result::Result<(), clap::Error>
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    parse_from(&planners::builtin(), args).map(|_| ())
}

/// The CLI reference (docs/cli.md): every command's and subcommand's `--help` text, in order.
pub fn reference_markdown() -> String {
    use std::fmt::Write as _;
    fn walk(cmd: &mut clap::Command, path: &str, out: &mut String) {
        let name = if path.is_empty() { cmd.get_name().to_string() } else { format!("{path} {}", cmd.get_name()) };
        let _ = writeln!(out, "## `{name}`\n\n```text\n{}\n```\n", cmd.render_long_help().to_string().trim_end());
        let mut subs: Vec<clap::Command> = cmd.get_subcommands().filter(|s| s.get_name() != "help").cloned().collect();
        for sub in &mut subs {
            walk(sub, &name, out);
        }
    }
    let mut out = String::from(
        "# CLI reference\n\nEvery command's `--help`, generated from the command line's definition: \
         `NBV_UPDATE_DOCS=1 cargo test --release --test docs` rewrites this page, and `cargo test` \
         fails when it is out of date.\n\n",
    );
    let mut root = command();
    root.build();
    walk(&mut root, "", &mut out);
    out
}

/// Parses the command line, runs the command with the app's own planners, and exits: 0 when
/// done, 130 when Ctrl-C stopped it (what was done is written), 1 with one `error:` line on
/// failure.
pub fn main() {
    main_with(planners::builtin())
}

/// [`main`] with `planners` as the registry: a crate that uses the app as a library runs its
/// own planner through every command (`nbv experiment --planners slide,gradient`, the report's
/// tables and figures) with `main_with(nbv_lab::planners::builtin().with::<Slide>())`.
pub fn main_with(planners: PlannerRegistry) {
    let cli = parse_from(&planners, std::env::args_os()).unwrap_or_else(|e| e.exit());
    match dispatch(&planners, cli) {
        Ok(Finished::Completed) => {}
        Ok(Finished::Interrupted) => std::process::exit(130),
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::exit(1);
        }
    }
}

/// Runs the command line `args` (the program's name first) with `planners` as the registry, in
/// this process, and returns instead of exiting: [`main_with`] for a test or a notebook.
pub fn run_with<I, T>(planners: PlannerRegistry, args: I) -> crate::Result<Finished>
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    let cli = parse_from(&planners, args)?;
    dispatch(&planners, cli).map_err(Into::into)
}

/// Runs the parsed command with `registry`'s planners.
fn dispatch(registry: &PlannerRegistry, cli: Cli) -> Result<Finished> {
    let done = |r: Result<()>| r.map(|()| Finished::Completed);
    match cli.command {
        None => run(registry, RunArgs::default()),
        Some(Command::Run(args)) => run(registry, args),
        Some(Command::Compare(args)) => compare::run(registry, args),
        Some(Command::Bench(args)) => done(bench::run(registry, args)),
        Some(Command::Experiment(args)) => experiment::run(registry, args),
        Some(Command::Report(args)) => done(report::run(registry, args)),
        Some(Command::Ablation(args)) => done(ablation::run(registry, args)),
        Some(Command::Scenes(args)) => done(scenes::run(args)),
        Some(Command::Diagnose(args)) => done(diagnose::run(registry, args)),
        Some(Command::Plant(args)) => done(plant::run(args)),
        Some(Command::Scan(args)) => crate::trial::scan::run(registry, args),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A file of its own in the temporary directory, removed when dropped.
    struct TempFile(std::path::PathBuf);

    impl TempFile {
        fn with(name: &str, text: &str) -> Self {
            let path = std::env::temp_dir().join(format!("nbv-cli-{}-{name}", std::process::id()));
            std::fs::write(&path, text).unwrap();
            Self(path)
        }
    }

    impl Drop for TempFile {
        fn drop(&mut self) {
            let _ = std::fs::remove_file(&self.0);
        }
    }

    #[test]
    fn a_configuration_loads_from_a_metrics_file_a_results_line_or_itself() {
        let mut config = TrialConfig::default_plant();
        config.seed = 17;
        config.planner = planners::builtin().default_spec("sampling");
        let bare = serde_json::to_value(&config).unwrap();
        let metrics = serde_json::json!({"trial": bare, "views": []});
        let line = serde_json::json!({"experiment": "nodes", "config": bare});
        let results = format!("{line}\n{}\n", serde_json::json!({"experiment": "nodes", "config": {}}));
        for (name, text) in
            [("bare.json", bare.to_string()), ("metrics.json", metrics.to_string()), ("results.jsonl", results)]
        {
            let file = TempFile::with(name, &text);
            assert_eq!(load_config(&planners::builtin(), &file.0).unwrap(), config, "{name}");
        }
    }

    #[test]
    fn a_bad_configuration_names_its_file_and_field() {
        // As `nbv run --metrics` writes it: the scene's `kind` first (a map with sorted keys would
        // put `base_m` before it, and the error could then only name `scene`).
        let text = serde_json::to_string(&TrialConfig::default_plant()).unwrap();
        let bad = text.replace("\"base_m\":[0.65,0.0,0.0]", "\"base_m\":[0.6,0.0]");
        assert_ne!(bad, text);
        let file = TempFile::with("bad-scene.json", &format!("{{\"trial\":{bad}}}"));
        let e = load_config(&planners::builtin(), &file.0).unwrap_err().to_string();
        assert!(e.contains("is not a valid trial configuration at scene.base_m"), "{e}");
        let file = TempFile::with("not-json.json", "{ nope");
        assert!(load_config(&planners::builtin(), &file.0).unwrap_err().to_string().contains("is not JSON: "));
        let missing = std::env::temp_dir().join("nbv-cli-no-such-file.json");
        assert!(load_config(&planners::builtin(), &missing).unwrap_err().to_string().starts_with("cannot read"));
    }

    /// `nbv run ARGS`'s trial configuration.
    fn run_config(args: &[&str]) -> Result<TrialConfig> {
        let registry = planners::builtin();
        let cli = parse_from(&registry, ["nbv", "run"].iter().chain(args))?;
        let Some(Command::Run(run)) = cli.command else { unreachable!("nbv run parses as Run") };
        run.config(&registry)
    }

    #[test]
    fn a_planners_own_options_are_its_parameters_and_only_its() {
        let planner = |args: &[&str]| run_config(args).map(|c| c.planner);
        // GradientNBV's options come from its crate, through the registry.
        let fixed = planner(&["--planner", "gradient", "--step-size", "0.1", "--fixed-step"]).unwrap();
        let params = serde_json::json!({"optimizer": {"kind": "ascent", "step_size": 0.1}, "settle": false});
        let written = planners::builtin().resolve(&PlannerSpec::with_params("gradient", params)).unwrap().spec();
        assert_eq!(fixed, written);
        // None given: the planner's defaults; another planner's option is an error naming both.
        assert_eq!(planner(&["--planner", "gradient"]).unwrap(), planners::builtin().default_spec("gradient"));
        let wrong = planner(&["--planner", "sampling", "--step-size", "0.1"]).unwrap_err().to_string();
        assert!(wrong.contains("--step-size is a flag of GradientNBV, not of the planner sampling"), "{wrong}");
        assert!(planner(&["--planner", "gradient", "--planner-params", "{}", "--fixed-step"]).is_err());
        // --objective is the planner's own `objective` parameter, read by its type.
        let voxel = planner(&["--planner", "sampling", "--objective", "voxel_gain"]).unwrap();
        assert_eq!(voxel.params["objective"], "voxel_gain");
        let none = planner(&["--planner", "random", "--objective", "voxel_gain"]).unwrap_err();
        assert_eq!(format!("{none:#}"), "--objective: planner random evaluates no utility");
    }

    #[test]
    fn a_registry_without_the_default_planner_says_so() {
        let registry = PlannerRegistry::new().with::<planner_random::RandomPlanner>();
        let cli = parse_from(&registry, ["nbv", "run", "--planner", "random"]).unwrap();
        let Some(Command::Run(run)) = cli.command else { unreachable!("nbv run parses as Run") };
        assert_eq!(run.config(&registry).unwrap().planner.name, "random");
        let e = RunArgs::default().config(&registry).unwrap_err();
        assert!(format!("{e:#}").contains("unknown planner \"screened\""), "{e:#}");
    }

    #[test]
    fn a_failed_command_says_what_kind_of_failure_it_is() {
        use crate::ErrorKind;
        let kind = |args: &[&str]| {
            let args = ["nbv"].iter().chain(args).copied();
            run_with(planners::builtin(), args).map(|_| ()).unwrap_err()
        };
        assert_eq!(kind(&["run", "--viewz", "3"]).kind(), ErrorKind::Usage);
        let params = kind(&["run", "--planner", "screened", "--planner-params", r#"{"probes":0}"#, "--no-record"]);
        assert_eq!(params.kind(), ErrorKind::InvalidInput);
        assert_eq!(params.find::<nbv_sim::ConfigError>().map(|c| c.field.as_str()), Some("planner.screened.probes"));
        let mesh = kind(&["run", "--scene", "occlusion", "--plant-mesh", "plant.glb", "--no-record"]);
        assert_eq!(
            (mesh.kind(), mesh.to_string().as_str()),
            (ErrorKind::InvalidInput, "--plant-mesh needs --scene plant")
        );
        let missing = std::env::temp_dir().join("nbv-cli-no-such-config.json");
        let io = kind(&["run", "--config", missing.to_str().unwrap()]);
        assert_eq!(io.kind(), ErrorKind::Io, "{io}");
        assert!(io.to_string().starts_with("cannot read"), "{io}");
    }

    #[test]
    fn the_occluder_takes_each_side_or_none_and_names_them_when_wrong() {
        assert_eq!(parse_occluder("top"), Ok(Some(OccluderSide::Top)));
        assert_eq!(parse_occluder("none"), Ok(None));
        let e = parse_occluder("middle").unwrap_err();
        assert!(e.contains("left, right, top, bottom") && e.ends_with("or none"), "{e}");
    }
}
