//! The command line's option types and parsers that several commands share: a trial's options
//! (`nbv run`, `nbv compare`), an experiment's (`nbv experiment`), a scan's (`nbv scan`), the
//! scenes', the mesh frame's, and the parsers of their values.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, Parser, ValueEnum};
use nalgebra::Vector3;

use nbv_core::utility::GainMeasure;
use nbv_scan::ScanSettings;
use nbv_sim::config::{
    OccluderSide, PlannerSpec, SceneSpec, TargetNode, TrialConfig, DEFAULT_OCCLUSION_TARGET_RADIUS_M,
};

use crate::error::invalid_input;
use crate::experiments::{
    default_jobs, parse_experiment_seed, parse_target_radius, ExperimentKind, NodePlants, Scenes,
};
use crate::planners::{PlannerRegistry, PlannerRegistryExt};
use crate::trial::scan::{GlobalArg, Numbers};
use nbv_sim::registry::Reference;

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
          value_parser = parse_target_radius, conflicts_with = "plant_mesh")]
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
    use nbv_sim::config::Fidelity;
    s.parse::<Fidelity>().map_err(|_| format!("{s:?} is not a fidelity (expected {})", Fidelity::names().join(" or ")))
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
    // Its values and default are the registry's (`crate::cli::command_with`); `None` is the
    // registry's command default ([`Reference::CommandDefault`]).
    #[arg(long)]
    pub planner: Option<String>,
    /// The planner's own options, when any was given, read into its spec ([`parse_from`]).
    #[arg(skip)]
    pub planner_flags: Option<PlannerSpec>,
    /// Recording file (default recordings/<scene>-<planner>-seed<N>.rrd).
    #[arg(long, value_name = "PATH", conflicts_with_all = ["no_record", "connect"])]
    pub record: Option<PathBuf>,
    /// Do not record.
    #[arg(long)]
    pub no_record: bool,
    /// Stream to a running Rerun viewer instead of a file (host:port or a rerun+http:// URL).
    /// If nothing accepts a connection there within 3 s, the run ends before it starts.
    #[arg(long, value_name = "ADDR", conflicts_with = "no_record")]
    pub connect: Option<String>,
    /// Record only poses, detections and metrics (no images or voxels): small files.
    #[arg(long)]
    pub no_images: bool,
    /// The planner's parameters as JSON, read by the planner itself as in a trial file (fields
    /// left out keep their defaults; a typo is an error naming the field), e.g.
    /// `--planner screened --planner-params '{"candidates":24,"probes":3}'`. Any planner's, the
    /// same way; a planner's own options (below, from its crate) are shorthands for some of them.
    #[arg(long, value_name = "JSON", value_parser = parse_json, conflicts_with = "config")]
    pub planner_params: Option<serde_json::Value>,
    /// What the planner's utility counts: ray_sum (the paper's I_s, a voxel once per ray and
    /// sample through it), voxel_gain (G, each ROI voxel's entropy once, weighted by the
    /// chance the view observes it) or voxel_gain_chord (G with a ray's visits the lengths it
    /// runs inside the voxels it crosses, at about 0.6× the cost). Default: the planner's own (ScreenedNBV: voxel_gain,
    /// GradientNBV and SamplingNBV: ray_sum). A shorthand for the planner's `objective`
    /// parameter, so only for planners that evaluate a utility.
    #[arg(long, value_enum, value_name = "MEASURE", conflicts_with = "config")]
    pub objective: Option<GainMeasure>,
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
    pub config: Option<PathBuf>,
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

/// The planner an option names, or else the registry's planner of `role` (`option` names the
/// option in the error of a registry that has none).
pub fn planner_or_default(
    registry: &PlannerRegistry,
    named: Option<&str>,
    role: Reference,
    option: &str,
) -> Result<String> {
    match named {
        Some(name) => Ok(name.to_string()),
        None => registry.reference(role).map(|p| p.name.to_string()).ok_or_else(|| {
            invalid_input(format!(
                "{option}: no planner given, and no planner of this registry is its default ({})",
                <&'static str>::from(role)
            ))
        }),
    }
}

impl RunArgs {
    /// The trial to run, with the planner and its options (the error names a parameter's field).
    pub fn config(&self, registry: &PlannerRegistry) -> Result<TrialConfig> {
        let name = planner_or_default(registry, self.planner.as_deref(), Reference::CommandDefault, "--planner")?;
        let mut planner = if let Some(params) = &self.planner_params {
            let spec = PlannerSpec::with_params(name.as_str(), params.clone());
            registry.resolve(&spec).map_err(|e| anyhow::Error::new(e).context("--planner-params"))?.spec()
        } else if let Some(spec) = &self.planner_flags {
            spec.clone()
        } else {
            registry.defaults(&name).map_err(|e| anyhow::Error::new(e).context("--planner"))?.spec()
        };
        if let Some(objective) = self.objective {
            // Parameters are written in full, so a planner that has an objective shows it.
            if planner.params.get("objective").is_none() {
                return Err(invalid_input(format!("--objective: planner {name} evaluates no utility")));
            }
            // The planner's own parameter type reads the new value.
            let mut params = match planner.params {
                serde_json::Value::Object(map) => map,
                _ => serde_json::Map::new(),
            };
            params.insert("objective".into(), objective.name().into());
            let spec = PlannerSpec::with_params(name.as_str(), params.into());
            planner = registry.resolve(&spec).map_err(|e| anyhow::Error::new(e).context("--objective"))?.spec();
        }
        Ok(self.trial.config(planner))
    }
}

/// Which batch `nbv experiment` runs: one of the paper's two experiments, or the whole-plant
/// scans.
#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExperimentChoice {
    /// Paper §VI-C, Table I: a target object behind a box on one of four sides; 20 views.
    Occlusion,
    /// Paper §VI-D, Table II: 8 plants × 3 target nodes × 12 rotations; 5 views.
    Nodes,
    /// Whole-plant scans (`nbv scan`): 8 plants × 6 rotations, the sweep alone against sweep +
    /// each local planner at one view budget.
    Plants,
}

impl ExperimentChoice {
    /// The paper's experiment, or `None` for the plant scans.
    pub fn trials(self) -> Option<ExperimentKind> {
        match self {
            ExperimentChoice::Occlusion => Some(ExperimentKind::Occlusion),
            ExperimentChoice::Nodes => Some(ExperimentKind::Nodes),
            ExperimentChoice::Plants => None,
        }
    }
}

/// Options of `nbv experiment`.
#[derive(Args, Debug, Clone)]
pub struct ExperimentArgs {
    /// The experiment to run.
    #[arg(value_enum)]
    pub which: ExperimentChoice,
    /// A small representative subset (occlusion: one trial per side, 10 views; nodes: 3 plants ×
    /// 3 targets × 2 rotations) that runs in about a minute.
    #[arg(long)]
    pub quick: bool,
    /// Planners to compare, comma-separated.
    // Its values and default are the registry's (`crate::cli::command_with`).
    #[arg(long, value_delimiter = ',')]
    pub planners: Vec<String>,
    /// Experiment seed, below 2^20 = 1048576: every trial's random choices derive from
    /// (experiment, trial, seed).
    #[arg(long, default_value_t = 0, value_parser = parse_experiment_seed)]
    pub seed: u64,
    /// Results file (JSON lines, appended; default results/<experiment>[-<plant folder>][-target<R>mm][-quick].jsonl).
    #[arg(long, value_name = "PATH")]
    pub out: Option<PathBuf>,
    /// Run only shard K of N (1-based), e.g. `--shard 3/8`, to split a sweep across machines.
    #[arg(long, value_name = "K/N", value_parser = parse_shard)]
    pub shard: Option<(usize, usize)>,
    /// Trials run at the same time, each on one core (default: every core of this machine).
    #[arg(long, default_value_t = default_jobs())]
    pub jobs: usize,
    /// Planner parameters as JSON, given to every planner of `--planners` (for ablations, with
    /// one planner and its own `--out`), e.g. `--planners screened --planner-params
    /// '{"candidates":16,"probes":2,"radius_m":0.1,"min_probe_angle_deg":0,"travel_weight_per_m":0}'`.
    #[arg(long, value_name = "JSON", value_parser = parse_json)]
    pub planner_params: Option<serde_json::Value>,
    /// The plant scans' view budget, views after view 0 in every arm (default 31). Another
    /// budget goes to its own results file, `plants-views<N>.jsonl`.
    #[arg(long, value_name = "N", value_parser = parse_views, allow_hyphen_values = true)]
    pub scan_views: Option<usize>,
    /// The plant scans' mapped region, its lowest and highest point in metres above the floor
    /// (default the trials' target band, 0.55,1.45; on the presets 0.4,1.8 takes in every node
    /// the arm can view). Another region goes to its own results file,
    /// `plants-height<LOW>-<HIGH>mm.jsonl` (millimetres), and its own table.
    #[arg(long, value_name = "LOW,HIGH")]
    pub scan_region_height_m: Option<crate::trial::scan::Numbers<2>>,
    /// The plant scans' global phases, comma-separated: sweep (the fixed sweep), nbv (global
    /// next-best views on the voxel gain), nbv-ray-sum (on the ray sum). Each runs alone with
    /// the whole budget and before each local planner.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "sweep")]
    pub global: Vec<crate::trial::scan::GlobalArg>,
    /// The camera's and the map's resolution for the paper's experiments: paper, or learning
    /// (240 × 135, 4 mm voxels), whose results go to their own file (`nodes-learning.jsonl`).
    #[arg(long, default_value = "paper", value_parser = parse_fidelity)]
    pub fidelity: nbv_sim::config::Fidelity,
    #[command(flatten)]
    pub scenes: SceneArgs,
}

pub(crate) fn parse_json(s: &str) -> Result<serde_json::Value, String> {
    serde_json::from_str(s).map_err(|e| format!("not JSON: {e}"))
}

/// What the experiments' scenes are made of: the node experiment's plants (`--plants`, with the
/// files' frame) and the occlusion experiment's target size.
#[derive(Args, Debug, Clone)]
pub struct SceneArgs {
    /// Run the node protocol (3 nodes × 12 rotations per plant) on every mesh file in this
    /// folder (.glb, .gltf, .obj, .ply, in name order) instead of the eight presets.
    #[arg(long, value_name = "DIR")]
    pub plants: Option<PathBuf>,
    #[command(flatten)]
    pub mesh: MeshFrameArgs,
    /// Radius of the occlusion experiment's target sphere, metres (at most 0.085, where it would
    /// touch the box). The default half-fills the 6 cm ROI; 0.035 fills it, which hides most of
    /// the ROI at view 0 and leaves its inside unobservable from every view.
    #[arg(long, value_name = "M", default_value_t = DEFAULT_OCCLUSION_TARGET_RADIUS_M, value_parser = parse_target_radius)]
    pub target_radius_m: f64,
}

impl SceneArgs {
    /// The scenes these options describe; mesh plants are read and checked here.
    pub fn scenes(&self) -> Result<Scenes> {
        let plants = NodePlants::from_folder(self.plants.as_deref(), self.mesh.frame())?;
        Ok(Scenes { plants, occlusion_target_radius_m: self.target_radius_m })
    }
}

/// Parses `--shard K/N`: shard K of N, 1-based.
fn parse_shard(s: &str) -> Result<(usize, usize), String> {
    let (k, n) = s.split_once('/').ok_or_else(|| format!("{s:?} is not K/N"))?;
    let k: usize = k.trim().parse().map_err(|_| format!("{k:?} is not a whole number"))?;
    let n: usize = n.trim().parse().map_err(|_| format!("{n:?} is not a whole number"))?;
    crate::experiments::check_shard(k, n).map_err(|problem| format!("shard {problem}"))?;
    Ok((k, n))
}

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
    // Its values and default are the registry's (`crate::cli::command_with`); `None` is the
    // registry's command default.
    #[arg(long, conflicts_with = "sweep_only")]
    pub local_planner: Option<String>,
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

impl ScanArgs {
    /// The trial configuration (plant, sensor, arm, budget, local planner) and the scan's settings.
    pub fn config(&self, registry: &PlannerRegistry) -> Result<(TrialConfig, ScanSettings)> {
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
        let local =
            planner_or_default(registry, self.local_planner.as_deref(), Reference::CommandDefault, "--local-planner")?;
        cfg.planner = registry.default_spec(&local);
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
        Ok((cfg, settings))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_occluder_takes_each_side_or_none_and_names_them_when_wrong() {
        assert_eq!(parse_occluder("top"), Ok(Some(OccluderSide::Top)));
        assert_eq!(parse_occluder("none"), Ok(None));
        let e = parse_occluder("middle").unwrap_err();
        assert!(e.contains("left, right, top, bottom") && e.ends_with("or none"), "{e}");
    }
}
