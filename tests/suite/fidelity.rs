//! The learning preset: its smaller map changes no score, and every runner writes the fidelity
//! it was asked for.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use nbv_lab::experiments::{trial_config, ExperimentKind, Scenes};
use nbv_lab::planners::PlannerRegistryExt;
use nbv_lab::trial::{self, RecordTarget, RunOptions};
use nbv_sim::config::{Fidelity, TrialConfig};

use crate::common;

fn run(config: TrialConfig) -> nbv_sim::TrialResult {
    let options =
        RunOptions { record: RecordTarget::None, log_images: false, with_logging: false, single_threaded: true };
    trial::prepare(config, &options, Arc::new(AtomicBool::new(false))).unwrap().run().unwrap()
}

/// The learning preset maps only the part of the grid that holds every segment from V^C to the
/// ROI and the F1 cube. With the same camera and voxels on the full grid, a trial whose planner
/// does not read the utility (Random here, a policy in the Gymnasium environment) takes the same
/// viewpoints and scores the same coverage and F1, bit for bit; each view's utility agrees to
/// its sums' rounding (the marchers visit the map in bricks laid from the grid's corner). A
/// planner that follows the utility's value or gradient can therefore drift by that rounding.
#[test]
fn the_learning_presets_smaller_map_scores_what_the_full_grid_scores() {
    let scenes = Scenes::default();
    let cases = [
        (ExperimentKind::Nodes, 5, "random"),
        (ExperimentKind::Nodes, 150, "random"),
        (ExperimentKind::Occlusion, 9, "random"),
    ];
    for (kind, t, planner) in cases {
        let mut config = trial_config(kind, t, 0, false, &scenes);
        config.views = if kind == ExperimentKind::Occlusion { 6 } else { config.views };
        let full_grid = config.grid_size_m;
        config.planner = nbv_lab::planners::builtin().default_spec(planner);
        Fidelity::Learning.apply(&mut config);
        assert!(config.grid_size_m.iter().product::<f64>() < full_grid.iter().product::<f64>() / 1.5, "{config:?}");
        let mut full = config.clone();
        full.grid_size_m = full_grid;
        let (small, big) = (run(config), run(full));
        assert_eq!(small.views.len(), big.views.len());
        for (a, b) in small.views.iter().zip(&big.views) {
            let at = format!("{kind:?} trial {t} {planner} view {}", a.view);
            assert_eq!(
                (a.roi_coverage, a.f1, a.precision, a.recall),
                (b.roi_coverage, b.f1, b.precision, b.recall),
                "{at}"
            );
            assert_eq!((a.camera_m, a.target_m, a.trajectory_m), (b.camera_m, b.target_m, b.trajectory_m), "{at}");
            assert_eq!((a.target_detected, a.detections), (b.target_detected, b.detections), "{at}");
            // Summed over other bricks of the map, in another order: the last bits may differ.
            let (ua, ub) = (a.utility.expect("scored"), b.utility.expect("scored"));
            assert!((ua - ub).abs() <= 1e-9 * ub.abs().max(1.0), "{at}: {ua} vs {ub}");
        }
    }
}

/// `nbv experiment --fidelity learning` runs its trials at the learning preset and says so in
/// each line (the command line's runner once dropped the fidelity).
#[test]
fn the_command_line_runs_its_trials_at_the_fidelity_asked_for() {
    let dir = common::scratch_dir("fidelity-cli");
    let out = dir.join("nodes.jsonl");
    for fidelity in ["learning", "paper"] {
        let o = common::run(&[
            "experiment",
            "nodes",
            "--quick",
            "--planners",
            "random",
            "--shard",
            "1/9",
            "--fidelity",
            fidelity,
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let lines: Vec<serde_json::Value> =
        std::fs::read_to_string(&out).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    // One shared file: each fidelity's trials are its own (the fidelity is in the results' key).
    assert_eq!(lines.len(), 4, "2 trials at each fidelity");
    for line in &lines {
        let (width, voxel) = (
            line["config"]["camera"]["width"].as_u64().unwrap(),
            line["config"]["grid_resolution_m"].as_f64().unwrap(),
        );
        match line["fidelity"].as_str().unwrap() {
            "learning" => assert_eq!((width, voxel), (240, 0.004)),
            "paper" => assert_eq!((width, voxel), (960, 0.002)),
            other => panic!("fidelity {other}"),
        }
    }
    // A report over both would average two fidelities' numbers: it is refused, naming them.
    let (code, errors) =
        common::errors_of(&["report", out.to_str().unwrap(), "--out", dir.join("report").to_str().unwrap()]);
    assert_eq!(code, Some(1), "{errors:?}");
    assert!(errors.iter().any(|e| e.contains("mix fidelities (learning, paper)")), "{errors:?}");
}
