//! `nbv diagnose`: how well each gain measure predicts what a view really gains.
//!
//! At every planned view of every trial (the trajectory is the `--planner`'s own, unchanged), K
//! local candidates are drawn as SamplingNBV draws them, from a stream of their own. Each is
//! scored with the ray sum I_s and the voxel gain G (with trilinear and with chord visits),
//! then taken on a copy of the map: the candidate's frame is rendered (the trial's depth
//! noise), fused into the copy, and what it gained is measured: the ROI coverage gained
//! (points) and the target's visible fraction in that frame. Per view, the Spearman rank correlation ρ of each measure with each gain over the
//! K candidates; the table gives the mean ρ over views with its standard error.
//!
//! Nothing here is counted in any planner's results: the candidates' evaluations are not
//! planner calls, and the copies of the map are dropped.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::{bail, Result};
use bevy::prelude::*;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use nbv_core::fusion::fuse_depth;
use nbv_core::utility::{GainMeasure, UtilityRequest};
use nbv_sim::detector::node_visibility;
use nbv_sim::planner::{anchored_view, draw_candidate, planner_rng, planning_needed};
use nbv_sim::scene::Scene;
use nbv_sim::sensor::render_frame;
use nbv_sim::{NbvSet, PlannerSystems};

use crate::experiments::{trial_config, trial_count, ExperimentKind};
use crate::options::SceneArgs;
use crate::planners::{PlannerRegistry, PlannerRegistryExt};
use crate::report::Stat;
use crate::trial::{self, RecordTarget, RunOptions};

/// Options of `nbv diagnose`.
#[derive(Args, Debug, Clone)]
pub struct DiagnoseArgs {
    /// The experiment whose trials are diagnosed.
    #[arg(value_enum, default_value = "nodes")]
    pub which: ExperimentKind,
    /// Diagnose the `--quick` subset (18 node trials, 4 occlusion trials) instead of every trial.
    #[arg(long)]
    pub quick: bool,
    /// Experiment seed (as for `nbv experiment`), below 2^20 = 1048576.
    #[arg(long, default_value_t = 0, value_parser = crate::experiments::parse_experiment_seed)]
    pub seed: u64,
    /// The planner whose trajectory is followed.
    // Its values and default are the registry's (`crate::cli::command_with`); `None` is the
    // registry's diagnosed planner ([`nbv_sim::registry::Reference::Diagnosed`]).
    #[arg(long)]
    pub planner: Option<String>,
    /// Candidates scored and taken per view (K ≥ 3).
    #[arg(long, default_value_t = 10)]
    pub candidates: usize,
    /// Sampling radius around the current p_c and p_t, metres (the paper's, as SamplingNBV's).
    #[arg(long, default_value_t = nbv_sim::planner::PAPER_CANDIDATE_RADIUS_M)]
    pub radius_m: f64,
    /// Trials run at the same time, each on one core.
    #[arg(long, default_value_t = crate::experiments::default_jobs())]
    pub jobs: usize,
    #[command(flatten)]
    pub scenes: SceneArgs,
}

/// One candidate: its scores and what it really gained.
#[derive(Clone, Copy, Debug)]
struct Candidate {
    ray_sum_bits: f64,
    voxel_gain_bits: f64,
    voxel_gain_chord_bits: f64,
    coverage_gain_pts: f64,
    target_visible: f64,
}

/// The candidates of one view.
#[derive(Resource, Default)]
struct Diagnosis(Vec<Vec<Candidate>>);

/// The diagnostic's settings and its candidate stream.
#[derive(Resource)]
struct DiagnoseState {
    candidates: usize,
    radius_m: f64,
    rng: ChaCha8Rng,
}

/// Adds the diagnosis of every planned view (after the planner, on copies of the map).
struct DiagnosePlugin {
    candidates: usize,
    radius_m: f64,
    seed: u64,
}

impl Plugin for DiagnosePlugin {
    fn build(&self, app: &mut App) {
        let rng = planner_rng(self.seed, nbv_core::seed::DIAGNOSE_CANDIDATES);
        app.insert_resource(DiagnoseState { candidates: self.candidates, radius_m: self.radius_m, rng })
            .init_resource::<Diagnosis>()
            .add_systems(Update, diagnose_view.in_set(NbvSet::Plan).after(PlannerSystems).run_if(planning_needed));
    }
}

/// Draws, scores and takes the view's candidates on copies of the map.
fn diagnose_view(
    inputs: nbv_sim::planner::PlannerInputs,
    seed: Res<nbv_sim::TrialSeed>,
    scene: Res<Scene>,
    mut state: ResMut<DiagnoseState>,
    mut out: ResMut<Diagnosis>,
) {
    let nbv_sim::planner::PlannerInputs { utility, view, sensor, perception, tracked, constraints, .. } = inputs;
    let (camera, noise) = (&sensor.intrinsics, &sensor.depth_noise);
    let grid = &perception.grid;
    let current = anchored_view(&view.view, &tracked.tracks(), &constraints);
    let before = grid.roi_coverage();
    let drawn: Vec<_> = (0..state.candidates)
        .map(|_| {
            let radius = state.radius_m;
            draw_candidate(&mut state.rng, &current, &constraints, radius)
        })
        .collect();
    let noise_seed = nbv_core::seed::depth_noise_frame(seed.0, view.index as u64 + 1);
    let target = scene.target.id;
    let rows: Vec<Candidate> = drawn
        .iter()
        .filter_map(|c| {
            let score = |m: GainMeasure| {
                UtilityRequest::new(grid, camera, c, &utility.0).value_only().with_measure(m).evaluate()
            };
            let (ray_sum, voxel_gain) = (score(GainMeasure::RaySum).ok()?, score(GainMeasure::VoxelGain).ok()?);
            let voxel_gain_chord = score(GainMeasure::VoxelGainChord).ok()?;
            let frame = render_frame(&scene.raycaster, camera, &c.pose(), noise, noise_seed);
            let mut copy = grid.clone();
            fuse_depth(&mut copy, camera, &frame.pose, &frame.depth, None).ok()?;
            let seen = node_visibility(&frame, camera, &scene.raycaster);
            Some(Candidate {
                ray_sum_bits: ray_sum.utility.gain_bits,
                voxel_gain_bits: voxel_gain.utility.gain_bits,
                voxel_gain_chord_bits: voxel_gain_chord.utility.gain_bits,
                coverage_gain_pts: 100.0 * (copy.roi_coverage() - before),
                target_visible: seen.iter().find(|v| v.node == target).map_or(0.0, |v| v.fraction()),
            })
        })
        .collect();
    out.0.push(rows);
}

/// Ranks with ties sharing their mean rank (1-based).
fn ranks(x: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..x.len()).collect();
    order.sort_by(|a, b| x[*a].total_cmp(&x[*b]));
    let mut r = vec![0.0; x.len()];
    let mut i = 0;
    while i < order.len() {
        let mut j = i;
        while j + 1 < order.len() && x[order[j + 1]] == x[order[i]] {
            j += 1;
        }
        let mean = (i + j) as f64 / 2.0 + 1.0;
        for k in i..=j {
            r[order[k]] = mean;
        }
        i = j + 1;
    }
    r
}

/// Spearman's ρ: Pearson's correlation of the ranks; `None` when either side is constant.
fn spearman(x: &[f64], y: &[f64]) -> Option<f64> {
    let (rx, ry) = (ranks(x), ranks(y));
    let n = rx.len() as f64;
    let (mx, my) = (rx.iter().sum::<f64>() / n, ry.iter().sum::<f64>() / n);
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in rx.iter().zip(&ry) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx).powi(2);
        syy += (b - my).powi(2);
    }
    (sxx > 0.0 && syy > 0.0).then(|| sxy / (sxx * syy).sqrt())
}

/// Runs the diagnosis, following a planner of `registry`, and prints its table (Markdown).
pub fn run(registry: &PlannerRegistry, args: DiagnoseArgs) -> Result<()> {
    if args.candidates < 3 {
        bail!("--candidates: a rank correlation needs at least 3 candidates, got {}", args.candidates);
    }
    if !(args.radius_m.is_finite() && args.radius_m > 0.0) {
        bail!("--radius-m: must be a positive number of metres, got {}", args.radius_m);
    }
    if args.jobs == 0 {
        bail!("--jobs: must be at least 1");
    }
    let planner = crate::options::planner_or_default(
        registry,
        args.planner.as_deref(),
        nbv_sim::registry::Reference::Diagnosed,
        "--planner",
    )?;
    let scenes = args.scenes.scenes()?;
    let n = trial_count(args.which, args.quick, &scenes.plants);
    let bar = ProgressBar::new(n as u64);
    bar.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} trials diagnosed · ETA {eta}")
            .expect("valid template"),
    );
    let pool = rayon::ThreadPoolBuilder::new().num_threads(args.jobs).build()?;
    let views: Vec<Vec<Vec<Candidate>>> = pool.install(|| {
        (0..n)
            .into_par_iter()
            .map(|t| -> Result<Vec<Vec<Candidate>>> {
                let mut config = trial_config(args.which, t, args.seed, args.quick, &scenes);
                config.planner = registry.default_spec(&planner);
                let options = RunOptions {
                    record: RecordTarget::None,
                    log_images: false,
                    with_logging: false,
                    single_threaded: true,
                };
                let seed = config.seed;
                let mut prepared = trial::prepare_with(registry, config, &options, Arc::new(AtomicBool::new(false)))?;
                prepared.add_plugins(DiagnosePlugin { candidates: args.candidates, radius_m: args.radius_m, seed });
                let (_, diagnosis) = prepared.run_then(|world| world.remove_resource::<Diagnosis>())?;
                bar.inc(1);
                Ok(diagnosis.map(|d| d.0).unwrap_or_default())
            })
            .collect::<Result<_>>()
    })?;
    bar.finish_and_clear();
    type Pick = fn(&Candidate) -> f64;
    let measures: [(&str, Pick); 3] = [
        ("I_s (ray sum)", |c| c.ray_sum_bits),
        ("G (voxel gain)", |c| c.voxel_gain_bits),
        ("G, chord visits", |c| c.voxel_gain_chord_bits),
    ];
    let gains: [(&str, Pick); 2] =
        [("ROI coverage gained", |c| c.coverage_gain_pts), ("target visible fraction", |c| c.target_visible)];
    let all: Vec<&Vec<Candidate>> = views.iter().flatten().filter(|v| v.len() >= 3).collect();
    println!(
        "{} trials of the {} experiment{}, {} views, {} candidates per view, trajectory of {}",
        n,
        args.which.name(),
        if args.quick { " (quick)" } else { "" },
        all.len(),
        args.candidates,
        planner
    );
    println!();
    println!("| measure | gain | Spearman ρ (mean ± SE over views) | views with a ρ |");
    println!("|---|---|---|---|");
    for (gain_name, gain) in gains {
        for (measure_name, measure) in measures {
            let rhos: Vec<f64> = all
                .iter()
                .filter_map(|v| {
                    let (x, y): (Vec<f64>, Vec<f64>) = v.iter().map(|c| (measure(c), gain(c))).unzip();
                    spearman(&x, &y)
                })
                .collect();
            if rhos.is_empty() {
                println!("| {measure_name} | {gain_name} | – | 0 |");
                continue;
            }
            let rho = Stat::of(&rhos);
            println!("| {measure_name} | {gain_name} | {} | {} |", rho.pm(3), rhos.len());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spearman_ranks_with_ties_and_refuses_constants() {
        assert_eq!(ranks(&[3.0, 1.0, 2.0, 2.0]), vec![4.0, 1.0, 2.5, 2.5]);
        assert!((spearman(&[1.0, 2.0, 3.0], &[10.0, 20.0, 35.0]).unwrap() - 1.0).abs() < 1e-12);
        assert!((spearman(&[1.0, 2.0, 3.0], &[3.0, 2.0, 1.0]).unwrap() + 1.0).abs() < 1e-12);
        // Monotone but not linear: still a perfect rank correlation.
        assert!((spearman(&[1.0, 2.0, 3.0, 4.0], &[1.0, 8.0, 27.0, 64.0]).unwrap() - 1.0).abs() < 1e-12);
        assert_eq!(spearman(&[1.0, 1.0, 1.0], &[1.0, 2.0, 3.0]), None);
        let rho = spearman(&[1.0, 2.0, 3.0, 4.0, 5.0], &[2.0, 1.0, 4.0, 3.0, 5.0]).unwrap();
        assert!((rho - 0.8).abs() < 1e-12, "{rho}");
    }
}
