//! `nbv experiment`: the command's checks of its options, then the batch runner of
//! [`crate::experiments`].

use anyhow::Result;

use crate::experiments::plant_scans::{PlantScanBatch, BUDGET_VIEWS};
use crate::experiments::{resolve_planners, ExperimentBatch, ExperimentKind};
use crate::options::ExperimentArgs;
use crate::planners::PlannerRegistry;
use crate::Finished;

/// Runs (the pending part of) an experiment with `registry`'s planners, appending one line per
/// finished trial.
pub fn run(registry: &PlannerRegistry, args: ExperimentArgs) -> Result<Finished> {
    let Some(kind) = args.which.trials() else {
        if args.fidelity != nbv_sim::config::Fidelity::Paper {
            return Err(crate::error::invalid_input(
                "--fidelity is for the paper's experiments; the plant scans run at the paper's",
            ));
        }
        if args.planner_params.is_some() {
            return Err(crate::error::invalid_input(
                "--planner-params is for the paper's experiments; the plant scans run each planner's defaults",
            ));
        }
        let batch = PlantScanBatch {
            run: batch_run(args.quick, args.seed, args.shard, args.jobs, args.out, args.scenes.scenes()?)?,
            budget: args.scan_views.unwrap_or(BUDGET_VIEWS),
            region_height_m: args.scan_region_height_m.map(|h| h.0),
            global: args.global,
            planners: args.planners,
        };
        return crate::experiments::plant_scans::run(registry, &batch);
    };
    if args.scan_views.is_some() {
        return Err(crate::error::invalid_input(
            "--scan-views is the plant scans' budget; the paper's experiments have their own",
        ));
    }
    if args.scan_region_height_m.is_some() {
        return Err(crate::error::invalid_input(
            "--scan-region-height-m is the plant scans' region; the paper's experiments have their own",
        ));
    }
    if args.global != [crate::trial::scan::GlobalArg::Sweep] {
        return Err(crate::error::invalid_input(
            "--global is the plant scans' global phase; the paper's experiments have none",
        ));
    }
    let scenes = args.scenes.scenes()?;
    if kind == ExperimentKind::Occlusion && args.scenes.plants.is_some() {
        return Err(crate::error::invalid_input(
            "--plants is for the node experiment; the occlusion experiment has no plant",
        ));
    }
    let run = batch_run(args.quick, args.seed, args.shard, args.jobs, args.out, scenes)?;
    let configured = resolve_planners(registry, &args.planners, args.planner_params.as_ref())?;
    let batch = ExperimentBatch { kind, run, fidelity: args.fidelity };
    // The command line runs its batch through the library's runner: one path builds every
    // trial's configuration (the fidelity included).
    crate::experiments::run_builtin_on_command_line(registry, &batch, &configured)
}

/// The batch the options describe, checked, its mistakes named by their flag (`--jobs`).
fn batch_run(
    quick: bool,
    seed: u64,
    shard: Option<(usize, usize)>,
    jobs: usize,
    out: Option<std::path::PathBuf>,
    scenes: crate::experiments::Scenes,
) -> Result<crate::experiments::BatchRun> {
    let run = crate::experiments::BatchRun { quick, seed, shard, jobs, out, scenes };
    run.validate().map_err(|e| crate::error::invalid_input(format!("--{} {}", e.field, e.problem)))?;
    Ok(run)
}
