//! End-to-end: the planners on the paper's occlusion scene.

use crate::common;

use common::*;

fn trial(dir: &std::path::Path, planner: &str, views: &str, seed: &str, side: &str) -> Vec<serde_json::Value> {
    trial_with(dir, planner, views, seed, side, &[])
}

/// [`trial`] with more arguments to `nbv run`, and a metrics file of its own.
fn trial_with(
    dir: &std::path::Path,
    planner: &str,
    views: &str,
    seed: &str,
    side: &str,
    extra: &[&str],
) -> Vec<serde_json::Value> {
    let json = dir.join(format!("{planner}-{views}-{seed}-{side}{}.json", extra.join("")));
    let mut args = vec![
        "run",
        "--scene",
        "occlusion",
        "--occluder",
        side,
        "--planner",
        planner,
        "--views",
        views,
        "--seed",
        seed,
        "--no-record",
        "--metrics",
        json.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let out = run(&args);
    assert!(out.status.success(), "{planner} {extra:?}: {}", String::from_utf8_lossy(&out.stderr));
    metrics(&json)["views"].as_array().unwrap().clone()
}

fn col(views: &[serde_json::Value], key: &str) -> Vec<f64> {
    views.iter().map(|v| v[key].as_f64().unwrap()).collect()
}

#[test]
fn gradient_uses_one_call_per_view_sampling_ten_random_none() {
    let dir = scratch_dir("planners");
    let gradient = trial(&dir, "gradient", "10", "1", "left");
    let sampling = trial(&dir, "sampling", "10", "1", "left");
    let random = trial(&dir, "random", "10", "1", "left");
    for (k, ((g, s), r)) in gradient.iter().zip(&sampling).zip(&random).enumerate() {
        assert_eq!(g["utility_calls"].as_u64().unwrap(), k as u64, "gradient: one call per view");
        assert_eq!(s["utility_calls"].as_u64().unwrap(), 10 * k as u64, "sampling: ten calls per view");
        assert_eq!(r["utility_calls"].as_u64().unwrap(), 0, "random: none");
        assert_eq!(g["motion_failures"].as_u64().unwrap(), 0);
    }
    // View 0 sees well under half of the ROI; GradientNBV uncovers most of it. (Comparisons
    // between planners need many trials: see tests/suite/experiments.rs.)
    let g = col(&gradient, "roi_coverage");
    assert!(g[10] > g[0] + 30.0, "gradient coverage {g:?}");
    let s = col(&sampling, "roi_coverage");
    assert!(s[10] > s[0] + 30.0, "sampling coverage {s:?}");
}

/// Every registered planner: the same seed gives the same bits; a planner that draws (one with a
/// seed tag) takes other viewpoints with another seed.
#[test]
fn planners_are_deterministic_per_seed() {
    let dir = scratch_dir("planner-seeds");
    let registry = nbv_app::planners::builtin();
    let camera_path = |views: &[serde_json::Value]| views.iter().map(|v| v["camera_m"].clone()).collect::<Vec<_>>();
    for planner in registry.info() {
        let a = trial(&dir, planner.name, "3", "5", "top");
        let b = trial(&dir, planner.name, "3", "5", "top");
        assert_eq!(a, b, "{} with the same seed", planner.name);
        if planner.seed_tag.is_some() {
            let other = trial(&dir, planner.name, "3", "6", "top");
            assert_ne!(
                camera_path(&a),
                camera_path(&other),
                "{}: seeds 5 and 6 drew the same viewpoints",
                planner.name
            );
        }
    }
}

/// `--objective voxel_gain_chord` reaches the planner: ScreenedNBV still spends three calls per
/// view, records its own utility (not the trilinear G's), uncovers the ROI, and gives the same
/// bits for the same seed.
#[test]
fn screened_nbv_on_chord_visits_is_its_own_deterministic_objective() {
    let dir = scratch_dir("chord-objective");
    let run_with = |objective: &str| trial_with(&dir, "screened", "4", "2", "left", &["--objective", objective]);
    let chord = run_with("voxel_gain_chord");
    assert_eq!(chord, run_with("voxel_gain_chord"), "same seed, same bits");
    for (k, v) in chord.iter().enumerate() {
        assert_eq!(v["utility_calls"].as_u64().unwrap(), 3 * k as u64, "three calls per view");
    }
    let c = col(&chord, "roi_coverage");
    assert!(c[4] > c[0] + 30.0, "coverage {c:?}");
    let trilinear = run_with("voxel_gain");
    let utility = |views: &[serde_json::Value]| views[1]["utility"].as_f64().unwrap();
    assert!(utility(&chord) > 0.0);
    assert_ne!(utility(&chord), utility(&trilinear), "the chord objective is recorded, not G's");
}

/// One occlusion trial, run as `nbv experiment occlusion` runs it (trial `trial` of `seed`).
fn experiment_trial(
    dir: &std::path::Path,
    seed: &str,
    trial: usize,
    planner: &str,
    params: &str,
) -> Vec<serde_json::Value> {
    let out = dir.join(format!("{planner}-{seed}-{trial}-{}.jsonl", params.len()));
    let shard = format!("{}/16", trial + 1);
    let args = ["experiment", "occlusion", "--seed", seed, "--planners", planner, "--shard", &shard, "--jobs", "1"];
    let r = run(&[&args[..], &["--planner-params", params, "--out", out.to_str().unwrap()]].concat());
    assert!(r.status.success(), "{planner}: {}", String::from_utf8_lossy(&r.stderr));
    let line: serde_json::Value =
        serde_json::from_str(std::fs::read_to_string(&out).unwrap().lines().next().unwrap()).unwrap();
    assert_eq!(line["trial"].as_u64().unwrap(), trial as u64);
    line["views"].as_array().unwrap().clone()
}

#[test]
fn a_wholly_hidden_roi_stalls_the_papers_gradient_nbv_but_not_the_wider_prior_or_screened_nbv() {
    // Occlusion experiment seed 3, trial 10: the top occluder covers the whole ROI from the
    // start view, so view 0 observes none of it and the paper's I_s (its prior on the ROI
    // alone) is 0 with a zero gradient there.
    let dir = scratch_dir("hidden-roi");
    let paper = experiment_trial(&dir, "3", 10, "gradient", "{}");
    let cov = |views: &[serde_json::Value]| col(views, "roi_coverage");
    assert_eq!(cov(&paper)[0], 0.0, "the ROI is wholly hidden at view 0");
    // GradientNBV as the paper writes it never moves: its step is zero with its gradient.
    assert!(col(&paper, "trajectory_m")[20] < 1e-3, "path {:?}", col(&paper, "trajectory_m"));
    assert_eq!(cov(&paper)[20], 0.0);
    // The authors' wider prior (±25 voxels = 5 cm) leaves a gradient towards the unknown space
    // around the ROI, and the camera comes round the occluder (measured: 81 % by view 5).
    let wide = experiment_trial(&dir, "3", 10, "gradient", r#"{"prior_margin_m": 0.05}"#);
    assert!(cov(&wide)[5] > 50.0 && cov(&wide)[20] > 80.0, "wider prior: {:?}", cov(&wide));
    // ScreenedNBV on the voxel gain: with no gain and no gradient its probes are random local
    // candidates, so the camera keeps moving until the ROI comes into view (measured: 89 % by
    // view 5, as SamplingNBV's 92 %).
    let screened = experiment_trial(&dir, "3", 10, "screened", "{}");
    assert!(cov(&screened)[5] > 50.0 && cov(&screened)[20] > 80.0, "screened: {:?}", cov(&screened));
    for (k, v) in screened.iter().enumerate() {
        assert_eq!(v["utility_calls"].as_u64().unwrap(), 3 * k as u64, "three calls per view, view {k}");
    }
}
