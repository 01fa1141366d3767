//! `nbv experiment`: the paper's two experiments as resumable, shardable batches of trials.

pub mod batch;
pub mod plant_scans;

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

use anyhow::{bail, Context, Result};
use clap::ValueEnum;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use nbv_sim::config::{
    OccluderSide, PlannerSpec, SceneSpec, TargetNode, TrialConfig, DEFAULT_OCCLUSION_TARGET_RADIUS_M,
    MAX_OCCLUSION_TARGET_RADIUS_M,
};
use nbv_sim::ViewRecord;

use crate::planners::PlannerRegistry;
use crate::trial::{self, RecordTarget, RunOptions};

/// Which experiment.
#[derive(
    ValueEnum,
    Clone,
    Copy,
    Debug,
    PartialEq,
    Eq,
    Hash,
    Serialize,
    Deserialize,
    strum::IntoStaticStr,
    strum::EnumString,
    strum::EnumIter,
)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum ExperimentKind {
    /// Paper §VI-C, Table I: a target object behind a box on one of four sides; 20 views.
    Occlusion,
    /// Paper §VI-D, Table II: 8 plants × 3 target nodes × 12 rotations; 5 views.
    Nodes,
}

impl std::fmt::Display for ExperimentKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl ExperimentKind {
    /// Name in results files.
    pub fn name(self) -> &'static str {
        self.into()
    }

    /// Every experiment's name, in declaration order.
    pub fn names() -> Vec<&'static str> {
        use strum::IntoEnumIterator;
        Self::iter().map(Self::name).collect()
    }
}

/// Parses `--target-radius-m`: metres in (0, [`MAX_OCCLUSION_TARGET_RADIUS_M`]].
pub fn parse_target_radius(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("{s:?} is not a number"))?;
    if !(v > 0.0 && v <= MAX_OCCLUSION_TARGET_RADIUS_M) {
        return Err(format!("must be in (0, {MAX_OCCLUSION_TARGET_RADIUS_M}] m, got {v}"));
    }
    Ok(v)
}

/// The scenes an experiment's trials are built from.
#[derive(Clone, Debug)]
pub struct Scenes {
    /// The node experiment's plants.
    pub plants: NodePlants,
    /// The occlusion experiment's target radius, metres.
    pub occlusion_target_radius_m: f64,
}

impl Default for Scenes {
    fn default() -> Self {
        Self { plants: NodePlants::Presets, occlusion_target_radius_m: DEFAULT_OCCLUSION_TARGET_RADIUS_M }
    }
}

/// The node experiment's plants.
#[derive(Clone, Debug, Default)]
pub enum NodePlants {
    /// The presets stage1 … stage8.
    #[default]
    Presets,
    /// Mesh files, read in this frame.
    Files {
        /// The files, in name order.
        paths: Vec<PathBuf>,
        /// Units and up axis.
        frame: nbv_sim::plant_file::MeshFrame,
    },
}

impl NodePlants {
    /// The presets, or every mesh file in the folder `dir` (`--plants`) read in `frame`; each
    /// file is read and given a target here, so a bad one fails before a batch starts.
    pub fn from_folder(dir: Option<&std::path::Path>, frame: nbv_sim::plant_file::MeshFrame) -> Result<Self> {
        let Some(dir) = dir else { return Ok(NodePlants::Presets) };
        let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
            .with_context(|| format!("cannot read the plant folder {}", dir.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                    nbv_sim::plant_file::PLANT_FILE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str())
                })
            })
            .collect();
        paths.sort();
        if paths.is_empty() {
            return Err(crate::error::invalid_input(format!(
                "{} holds no plant file (.glb, .gltf, .obj, .ply)",
                dir.display()
            )));
        }
        // Every file is read and given a target before the sweep starts, so a bad one fails here.
        for path in &paths {
            let mut model = nbv_sim::plant_file::load_plant(path, frame)?;
            model.place(&TrialConfig::default_plant_base_m(), 0.0);
            let band = nbv_sim::scene::TARGET_HEIGHT_BAND_M;
            model.select_node(TargetNode::Bottom, band.0, band.1).with_context(|| format!("{}", path.display()))?;
        }
        Ok(NodePlants::Files { paths, frame })
    }

    /// `-<folder>` for mesh plants (the folder's name, which a batch's results file carries),
    /// `None` for the presets.
    pub fn folder_suffix(&self) -> Option<String> {
        match self {
            NodePlants::Files { paths, .. } => paths
                .first()
                .and_then(|p| p.parent())
                .and_then(|d| d.file_name())
                .map(|n| format!("-{}", n.to_string_lossy())),
            NodePlants::Presets => None,
        }
    }

    /// How many plants.
    pub fn count(&self) -> usize {
        match self {
            NodePlants::Presets => nbv_sim::plant::PRESETS.len(),
            NodePlants::Files { paths, .. } => paths.len(),
        }
    }

    /// The scene of plant `plant` (its preset grown from `seed`, or its file), placed at
    /// `base_m`, turned by `yaw_rad`, with its target node.
    pub fn scene(
        &self,
        plant: usize,
        seed: u64,
        base_m: Vector3<f64>,
        yaw_rad: f64,
        target_node: TargetNode,
    ) -> SceneSpec {
        match self {
            NodePlants::Presets => SceneSpec::Plant {
                preset: nbv_sim::plant::PRESETS[plant].name,
                plant_seed: seed,
                base_m,
                yaw_rad,
                target_node,
            },
            NodePlants::Files { paths, frame } => SceneSpec::PlantMesh {
                path: paths[plant].display().to_string(),
                frame: *frame,
                base_m,
                yaw_rad,
                target_node,
            },
        }
    }

    /// Plants of the `--quick` subset (indices): three spread over the stages or files.
    pub fn quick(&self) -> Vec<usize> {
        match self {
            NodePlants::Presets => vec![1, 4, 7],
            NodePlants::Files { paths, .. } => {
                let mut v = vec![0, paths.len() / 2, paths.len() - 1];
                v.dedup();
                v
            }
        }
    }
}

/// One job per core.
pub fn default_jobs() -> usize {
    std::thread::available_parallelism().map_or(2, |n| n.get())
}

/// An experiment seed: a whole number below [`nbv_core::seed::EXPERIMENT_SEED_LIMIT`], whose
/// trials then share no random stream with another seed's.
pub fn parse_experiment_seed(s: &str) -> Result<u64, String> {
    let seed: u64 = s.trim().parse().map_err(|_| format!("{s:?} is not a whole number"))?;
    let limit = nbv_core::seed::EXPERIMENT_SEED_LIMIT;
    if seed >= limit {
        return Err(format!(
            "experiment seeds must be below {limit} (2^20), got {seed}: a trial's streams derive from \
             seed ^ (trial << 20), so this seed's trials would draw the numbers of seed {}'s",
            seed % limit
        ));
    }
    Ok(seed)
}

/// One finished trial: a line of the results file.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrialLine {
    /// Experiment name.
    pub experiment: ExperimentKind,
    /// Trial index within the experiment (the same scene and start for every planner).
    pub trial: usize,
    /// The planner.
    pub planner: crate::planners::PlannerName,
    /// Experiment seed.
    pub seed: u64,
    /// True when this trial belongs to the `--quick` subset run.
    pub quick: bool,
    /// The camera's and the map's resolution the trial ran at (lines written before the field
    /// existed ran at the paper's).
    #[serde(default)]
    pub fidelity: nbv_sim::config::Fidelity,
    /// The target was not detected in view 0 (the denominator of occluded-node recall).
    pub initially_undetected: bool,
    /// Wall time of the trial, seconds.
    pub elapsed_s: f64,
    /// Warnings raised during the trial.
    pub warnings: Vec<nbv_sim::WarningRecord>,
    /// The full trial configuration.
    pub config: TrialConfig,
    /// Per-view records (as in `--metrics`).
    pub views: Vec<ViewRecord>,
}

impl TrialLine {
    /// The line of trial `trial` of `batch`, run by `planner` with `config`, which gave `result`
    /// in `elapsed_s` seconds.
    pub fn of(
        batch: &ExperimentBatch,
        trial: usize,
        planner: crate::planners::PlannerName,
        config: TrialConfig,
        result: nbv_sim::TrialResult,
        elapsed_s: f64,
    ) -> Self {
        Self {
            experiment: batch.kind,
            trial,
            planner,
            seed: batch.run.seed,
            quick: batch.run.quick,
            fidelity: batch.fidelity,
            initially_undetected: result.views.first().is_some_and(|v| !v.target_detected),
            elapsed_s,
            warnings: result.warnings,
            config,
            views: result.views,
        }
    }

    /// Parses a results line, upgrading a configuration written by an earlier version
    /// ([`nbv_sim::planner_spec::upgrade_legacy_planner`]); the planner's own parameters are
    /// upgraded when the registry reads them.
    pub fn parse(line: &str) -> serde_json::Result<Self> {
        let mut value: serde_json::Value = serde_json::from_str(line)?;
        if let Some(config) = value.get_mut("config") {
            nbv_sim::planner_spec::upgrade_legacy_planner(config);
        }
        serde_json::from_value(value)
    }

    /// Identity of a trial across runs and shards.
    pub fn key(&self) -> TrialKey {
        (self.experiment, self.trial, self.planner.clone(), self.seed, self.quick, self.fidelity)
    }
}

/// Identity of a trial: experiment, trial index, planner, seed, quick, fidelity (so that a
/// results file shared by two fidelities resumes each on its own).
pub type TrialKey = (ExperimentKind, usize, crate::planners::PlannerName, u64, bool, nbv_sim::config::Fidelity);

/// Deterministic per-trial random stream.
fn trial_rng(kind: ExperimentKind, trial: usize, seed: u64) -> ChaCha8Rng {
    let tag = match kind {
        ExperimentKind::Occlusion => nbv_core::seed::OCCLUSION_EXPERIMENT,
        ExperimentKind::Nodes => nbv_core::seed::NODES_EXPERIMENT,
    };
    ChaCha8Rng::seed_from_u64(nbv_core::seed::experiment_trial(seed, tag, trial as u64))
}

/// The scene and start of trial `trial` (identical for every planner).
pub fn trial_config(kind: ExperimentKind, trial: usize, seed: u64, quick: bool, scenes: &Scenes) -> TrialConfig {
    let plants = &scenes.plants;
    let mut rng = trial_rng(kind, trial, seed);
    let mut u = |a: f64| rng.random_range(-a..=a);
    match kind {
        ExperimentKind::Occlusion => {
            // 4 sides × 4 random starts (quick: 1 per side).
            let per_side = if quick { 1 } else { 4 };
            let side =
                [OccluderSide::Left, OccluderSide::Right, OccluderSide::Top, OccluderSide::Bottom][trial / per_side];
            let target = Vector3::new(0.65, u(0.15), 1.0 + u(0.15));
            let mut c = TrialConfig::occlusion(Some(side));
            c.scene = SceneSpec::Occlusion {
                target_m: target,
                target_radius_m: scenes.occlusion_target_radius_m,
                occluder: Some(side),
            };
            c.views = if quick { 10 } else { 20 };
            // Random initial ξ: p_c inside the camera region around the nominal start,
            // p_t anywhere in the ROI.
            c.start_camera_offset_m = Vector3::new(-0.35 + u(0.05), u(0.08), u(0.10));
            c.start_target_offset_m = Vector3::new(u(0.03), u(0.03), u(0.03));
            c.seed = nbv_core::seed::trial(seed, trial as u64);
            c
        }
        ExperimentKind::Nodes => {
            let (plant, target, rotation) = if quick {
                (plants.quick()[trial / 6], trial / 2 % 3, (trial % 2) * 6)
            } else {
                (trial / 36, trial / 12 % 3, trial % 12)
            };
            let mut c = TrialConfig::default_plant();
            let base_m = Vector3::new(0.65, u(0.10), u(0.10));
            let yaw_rad = (rotation as f64 * 30.0).to_radians();
            let target_node = [TargetNode::Bottom, TargetNode::Middle, TargetNode::Top][target];
            c.scene = plants.scene(plant, seed, base_m, yaw_rad, target_node);
            c.views = 5;
            c.roi_offset_m = Vector3::new(u(0.03), u(0.03), u(0.03));
            c.seed = nbv_core::seed::trial(seed, trial as u64);
            c
        }
    }
}

/// Number of trials per planner.
pub fn trial_count(kind: ExperimentKind, quick: bool, plants: &NodePlants) -> usize {
    match (kind, quick) {
        (ExperimentKind::Occlusion, false) => 16,
        (ExperimentKind::Occlusion, true) => 4,
        (ExperimentKind::Nodes, false) => 36 * plants.count(),
        (ExperimentKind::Nodes, true) => 6 * plants.quick().len(),
    }
}

/// Reads `--planners` with `--planner-params` into full specs of `registry`'s planners (the error
/// names the field).
pub fn resolve_planners(
    registry: &PlannerRegistry,
    names: &[String],
    params: Option<&serde_json::Value>,
) -> crate::Result<Vec<PlannerSpec>> {
    if names.is_empty() {
        return Err(crate::error::invalid_input("no planner given").into());
    }
    let params = params.cloned().unwrap_or(serde_json::Value::Null);
    names
        .iter()
        .map(|p| {
            let spec = PlannerSpec::with_params(p.as_str(), params.clone());
            registry.resolve(&spec).map(|c| c.spec()).map_err(|e| {
                anyhow::Error::new(e).context(if params.is_null() { "--planners" } else { "--planner-params" })
            })
        })
        .collect::<Result<_>>()
        .map_err(Into::into)
}

/// What every batch shares, the paper's experiments and the plant scans: which of its trials
/// (or scans) run, how many at once, where their lines go, and what their scenes are made of.
#[derive(Clone, Debug)]
pub struct BatchRun {
    /// The `--quick` subset.
    pub quick: bool,
    /// The experiment seed (below [`nbv_core::seed::EXPERIMENT_SEED_LIMIT`]).
    pub seed: u64,
    /// Shard K of N (1-based).
    pub shard: Option<(usize, usize)>,
    /// Trials (or scans) run at the same time, each on one core.
    pub jobs: usize,
    /// The results file (`None`: the batch's default, as `nbv experiment` names it).
    pub out: Option<PathBuf>,
    /// What the scenes are made of.
    pub scenes: Scenes,
}

impl BatchRun {
    /// Checks the shard and the jobs, naming the field at fault.
    pub fn validate(&self) -> std::result::Result<(), nbv_sim::ConfigError> {
        if let Some((k, n)) = self.shard {
            check_shard(k, n).map_err(|problem| nbv_sim::ConfigError::new("shard", problem))?;
        }
        if self.jobs == 0 {
            return Err(nbv_sim::ConfigError::new("jobs", "must be at least 1"));
        }
        Ok(())
    }

    /// Whether item `i` of the batch (a trial's or scan's index, in the batch's order) is in
    /// this run's shard: shard K of N takes every N-th, from the K-th.
    pub fn in_shard(&self, i: usize) -> bool {
        self.shard.is_none_or(|(k, n)| i % n == k - 1)
    }

    /// " (quick)" for the quick subset, for progress and summary lines.
    fn subset_note(&self) -> &'static str {
        if self.quick {
            " (quick)"
        } else {
            ""
        }
    }
}

/// Checks shard K of N: 1 ≤ K ≤ N.
pub fn check_shard(k: usize, n: usize) -> std::result::Result<(), String> {
    if n == 0 || k == 0 || k > n {
        return Err(format!("{k}/{n} needs 1 ≤ K ≤ N"));
    }
    Ok(())
}

/// Which of an experiment's trials a batch runs, where their results go and how many run at
/// once: `nbv experiment`'s settings, for library callers (the Python package).
#[derive(Clone, Debug)]
pub struct ExperimentBatch {
    /// The experiment.
    pub kind: ExperimentKind,
    /// The trials it runs, where and how many at once.
    pub run: BatchRun,
    /// The camera's and the map's resolution (the paper's, or the learning preset's).
    pub fidelity: nbv_sim::config::Fidelity,
}

impl ExperimentBatch {
    /// The configuration of the batch's trial `trial`.
    pub fn trial_config(&self, trial: usize) -> TrialConfig {
        let mut config = trial_config(self.kind, trial, self.run.seed, self.run.quick, &self.run.scenes);
        self.fidelity.apply(&mut config);
        config
    }

    /// The results file: `out`, or
    /// `results/<experiment>[-<plant folder>][-target<R>mm][-<fidelity>][-quick].jsonl` (the
    /// paper's fidelity has no suffix).
    pub fn results_path(&self) -> PathBuf {
        if let Some(out) = &self.run.out {
            return out.clone();
        }
        let folder = self.run.scenes.plants.folder_suffix();
        let target = (self.kind == ExperimentKind::Occlusion
            && self.run.scenes.occlusion_target_radius_m != DEFAULT_OCCLUSION_TARGET_RADIUS_M)
            .then(|| format!("-target{}mm", (self.run.scenes.occlusion_target_radius_m * 1000.0).round()));
        let fidelity = match self.fidelity {
            nbv_sim::config::Fidelity::Paper => String::new(),
            other => format!("-{}", other.name()),
        };
        PathBuf::from("results").join(format!(
            "{}{}{}{fidelity}{}.jsonl",
            self.kind.name(),
            folder.unwrap_or_default(),
            target.unwrap_or_default(),
            if self.run.quick { "-quick" } else { "" }
        ))
    }
}

/// Runs the pending trials of `batch` for every planner of `planners` (named in results by
/// `name_of`), one results line each, trial-major; `stop` set (a library caller's Ctrl-C)
/// stops starting trials, `None` installs the command line's Ctrl-C handler. Returns how it
/// ended and the results file.
fn run_planned<P: Sync>(
    batch: &ExperimentBatch,
    planners: &[P],
    name_of: impl Fn(&P) -> String,
    run: impl Fn(usize, &P) -> Result<TrialLine> + Sync,
    stop: Option<&AtomicBool>,
) -> Result<(crate::Finished, PathBuf)> {
    batch.run.validate()?;
    let kind = batch.kind;
    let out = batch.results_path();
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let done = crate::experiments::batch::done_keys(&out, |line| TrialLine::parse(line).ok().map(|t| t.key()))?;
    let n = trial_count(kind, batch.run.quick, &batch.run.scenes.plants);
    let names: Vec<String> = planners.iter().map(&name_of).collect();
    // Trial-major order, so an interrupted sweep has comparable trials for every planner.
    let all: Vec<(usize, usize)> = (0..n).flat_map(|t| (0..planners.len()).map(move |p| (t, p))).collect();
    let in_shard = |i: &usize| batch.run.in_shard(*i);
    let pending: Vec<(usize, usize)> = all
        .iter()
        .enumerate()
        .filter(|(i, _)| in_shard(i))
        .map(|(_, x)| *x)
        .filter(|(t, p)| {
            !done.contains(&(kind, *t, names[*p].as_str().into(), batch.run.seed, batch.run.quick, batch.fidelity))
        })
        .collect();
    let total_in_shard = (0..all.len()).filter(in_shard).count();
    eprintln!(
        "{} experiment{}: {} in this shard, {} already in {}, {} to run",
        kind.name(),
        batch.run.subset_note(),
        crate::experiments::batch::Noun::TRIALS.count(total_in_shard),
        total_in_shard - pending.len(),
        out.display(),
        pending.len()
    );
    // Running mean of the last view's ROI coverage per planner, for the progress bar.
    let coverage: Mutex<std::collections::BTreeMap<crate::planners::PlannerName, (f64, usize)>> = Mutex::default();
    let run_job = |&(t, p): &(usize, usize)| run(t, &planners[p]);
    let describe = |&(t, p): &(usize, usize)| format!("trial {t} {}", names[p]);
    let progress = |line: &TrialLine| {
        let mut means = coverage.lock().expect("coverage lock");
        let entry = means.entry(line.planner.clone()).or_default();
        entry.0 += line.views.last().map_or(0.0, |v| v.roi_coverage);
        entry.1 += 1;
        let text: Vec<String> = means.iter().map(|(p, (sum, n))| format!("{p} {:.1}", sum / *n as f64)).collect();
        format!("mean final coverage % · {}", text.join(" · "))
    };
    let what = crate::experiments::batch::Noun::TRIALS;
    let finished =
        crate::experiments::batch::run_batch(&pending, batch.run.jobs, &out, what, run_job, describe, progress, stop)?;
    Ok((finished, out))
}

/// Runs a batch's trials for planners of `registry` (full specs, as [`resolve_planners`] gives
/// them), stopped by Ctrl-C (the command line's handler, which it installs); returns how the
/// batch ended.
pub fn run_builtin_on_command_line(
    registry: &PlannerRegistry,
    batch: &ExperimentBatch,
    planners: &[PlannerSpec],
) -> Result<crate::Finished> {
    Ok(run_planned(batch, planners, |spec| spec.name.clone(), builtin_trial(registry, batch), None)?.0)
}

/// Runs a batch's trials for planners of `registry` (full specs, as [`resolve_planners`] gives
/// them) until done or `stop` is set; returns the results file.
pub fn run_builtin(
    registry: &PlannerRegistry,
    batch: &ExperimentBatch,
    planners: &[PlannerSpec],
    stop: Arc<AtomicBool>,
) -> crate::Result<PathBuf> {
    Ok(run_planned(batch, planners, |spec| spec.name.clone(), builtin_trial(registry, batch), Some(&stop))?.1)
}

/// Runs trial `t` of `batch` with a built-in planner: the one trial runner of the command
/// line's and the library's batches.
fn builtin_trial<'a>(
    registry: &'a PlannerRegistry,
    batch: &'a ExperimentBatch,
) -> impl Fn(usize, &PlannerSpec) -> Result<TrialLine> + Sync + 'a {
    move |t, spec| run_config(registry, batch, t, batch.trial_config(t), spec)
}

/// Runs a batch's trials with a planner outside the app, named `label` in the results (a name
/// none of `registry`'s planners has): `run` plays one trial's configuration to its end (a
/// [`crate::trial::session::Session`] driven by the caller's planner) and returns its result.
/// Stops starting trials once `stop` is set; returns the results file.
pub fn run_external(
    registry: &PlannerRegistry,
    batch: &ExperimentBatch,
    label: &str,
    run: &(dyn Fn(TrialConfig) -> crate::Result<nbv_sim::TrialResult> + Sync),
    stop: Arc<AtomicBool>,
) -> crate::Result<PathBuf> {
    if registry.get(label).is_some() {
        return Err(anyhow::Error::new(nbv_sim::ConfigError::new(
            "name",
            format!("{label:?} is a built-in planner's name; a planner of your own needs a name of its own"),
        ))
        .into());
    }
    let trial = |t: usize, _: &()| -> Result<TrialLine> {
        let config = batch.trial_config(t);
        let started = std::time::Instant::now();
        let result = run(config)?;
        if !result.completed {
            bail!("the trial was stopped before its last view");
        }
        let config = result.trial.clone();
        Ok(TrialLine::of(batch, t, label.into(), config, result, started.elapsed().as_secs_f64()))
    };
    Ok(run_planned(batch, &[()], |_| label.to_string(), trial, Some(&stop))?.1)
}

/// Runs trial `trial` of the experiment, whose configuration is `config`, with `planner`.
fn run_config(
    registry: &PlannerRegistry,
    batch: &ExperimentBatch,
    trial: usize,
    mut config: TrialConfig,
    planner: &PlannerSpec,
) -> Result<TrialLine> {
    config.planner = planner.clone();
    let options =
        RunOptions { record: RecordTarget::None, log_images: false, with_logging: false, single_threaded: true };
    let started = std::time::Instant::now();
    let result = trial::prepare_with(registry, config.clone(), &options, Arc::new(AtomicBool::new(false)))?.run()?;
    Ok(TrialLine::of(batch, trial, planner.name.as_str().into(), config, result, started.elapsed().as_secs_f64()))
}

#[cfg(test)]
mod reach_tests {
    use super::*;

    /// Every start view of both full experiments can be taken by the arm at its default base
    /// (otherwise those trials would fail before their first view).
    #[test]
    fn every_experiment_start_view_is_reachable_by_the_arm() {
        for kind in [ExperimentKind::Occlusion, ExperimentKind::Nodes] {
            let mut unreachable = Vec::new();
            for t in 0..trial_count(kind, false, &NodePlants::Presets) {
                let cfg = trial_config(kind, t, 0, false, &Scenes::default());
                let sim = nbv_sim::NbvSimPlugins::new(cfg.clone()).unwrap();
                if let Err(e) = nbv_robot::ArmPlugin::new(&cfg.robot, sim.scene()) {
                    unreachable.push(format!("{kind:?} trial {t}: {e}"));
                }
            }
            assert!(unreachable.is_empty(), "{unreachable:#?}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::parse_experiment_seed;

    #[test]
    fn experiment_seeds_stop_where_two_seeds_trials_would_share_streams() {
        let limit = nbv_core::seed::EXPERIMENT_SEED_LIMIT;
        assert_eq!(parse_experiment_seed("0"), Ok(0));
        assert_eq!(parse_experiment_seed(&(limit - 1).to_string()), Ok(limit - 1));
        let err = parse_experiment_seed(&(limit + 3).to_string()).unwrap_err();
        assert!(err.contains("below 1048576") && err.contains("seed 3's"), "{err}");
        assert!(parse_experiment_seed("-1").is_err() && parse_experiment_seed("1e3").is_err());
    }

    #[test]
    fn an_experiment_has_one_name_in_results_files_and_on_the_command_line() {
        use super::ExperimentKind;
        use clap::ValueEnum;
        for kind in [ExperimentKind::Occlusion, ExperimentKind::Nodes] {
            assert_eq!(serde_json::to_value(kind).unwrap(), kind.name());
            assert_eq!(kind.to_possible_value().unwrap().get_name(), kind.name());
        }
    }
}
