//! End-to-end: the three planners on the paper's occlusion scene.

mod common;

use common::*;

fn trial(dir: &std::path::Path, planner: &str, views: &str, seed: &str, side: &str) -> Vec<serde_json::Value> {
    let json = dir.join(format!("{planner}-{views}-{seed}-{side}.json"));
    let out = run(&[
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
    ]);
    assert!(out.status.success(), "{planner}: {}", String::from_utf8_lossy(&out.stderr));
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
    // between planners need many trials: see tests/experiments.rs.)
    let g = col(&gradient, "roi_coverage");
    assert!(g[10] > g[0] + 30.0, "gradient coverage {g:?}");
    let s = col(&sampling, "roi_coverage");
    assert!(s[10] > s[0] + 30.0, "sampling coverage {s:?}");
}

#[test]
fn planners_are_deterministic_per_seed() {
    let dir = scratch_dir("planner-seeds");
    for planner in ["gradient", "sampling", "random"] {
        let a = trial(&dir, planner, "3", "5", "top");
        let b = trial(&dir, planner, "3", "5", "top");
        assert_eq!(a, b, "{planner} with the same seed");
    }
    assert_ne!(trial(&dir, "random", "3", "5", "top"), trial(&dir, "random", "3", "6", "top"));
}
