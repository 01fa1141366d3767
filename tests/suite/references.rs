//! The references of the tables: the fixed pattern (a floor that reads no map) and the oracle
//! (a ceiling that reads the ground truth through a seat no other planner has).

use crate::common;

use common::*;

use nbv_lab::planners::builtin;
use nbv_sim::planner::GroundTruthSeat;
use nbv_sim::scene::{NodeMarker, Scene, ScenePart};
use nbv_sim::{DetectionsThisView, NodeVisibilityThisView, Perception, SensorFrame, TrackedNode, ViewUtility};

/// Bevy's own account of what each planner's systems read (the access it schedules them by):
/// only the planner registered as an oracle can see the scene's truth, and the fixed pattern
/// sees no map, no track and no image. Random reads the map (it anchors p_t on the target's
/// track) and the oracle the seat, so the probe does see what a planner reads.
#[test]
fn only_the_oracle_reaches_the_ground_truth_and_the_pattern_reads_no_map() {
    let registry = builtin();
    let mut oracles = Vec::new();
    for info in registry.info() {
        let access = registry.defaults(info.name).unwrap().world_access();
        let sees_truth = access.reads::<GroundTruthSeat>()
            || access.reads::<Scene>()
            || access.reads::<NodeMarker>()
            || access.reads::<ScenePart>();
        assert_eq!(sees_truth, info.reads_ground_truth, "{}: reads the ground truth: {sees_truth}", info.name);
        if info.reads_ground_truth {
            assert!(access.reads::<GroundTruthSeat>(), "{} reads it through its seat", info.name);
            oracles.push(info.name);
        }
        if info.name.starts_with("pattern") {
            let reads_map = access.reads::<Perception>()
                || access.reads::<TrackedNode>()
                || access.reads::<SensorFrame>()
                || access.reads::<DetectionsThisView>()
                || access.reads::<ViewUtility>()
                || access.reads::<NodeVisibilityThisView>();
            assert!(!reads_map, "{} reads the map, the tracks or the images", info.name);
        }
    }
    assert_eq!(oracles, ["oracle"]);
    let random = registry.defaults("random").unwrap().world_access();
    assert!(random.reads::<Perception>() && random.reads::<TrackedNode>());
}

fn node_trial(dir: &std::path::Path, planner: &str) -> Vec<serde_json::Value> {
    let json = dir.join(format!("{planner}.json"));
    let out = run(&[
        "run",
        "--planner",
        planner,
        "--views",
        "5",
        "--seed",
        "3",
        "--no-record",
        "--metrics",
        json.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{planner}: {}", String::from_utf8_lossy(&out.stderr));
    metrics(&json)["views"].as_array().unwrap().clone()
}

/// On the default node trial the pattern makes no utility call, the local pattern never moves
/// more than 0.1 m per view, and the greedy oracle, one step ahead with the truth, covers at
/// least as much of the ROI as the pattern after its first move.
#[test]
fn the_pattern_calls_no_utility_and_the_oracle_sees_the_most_at_once() {
    let dir = scratch_dir("references");
    let pattern = node_trial(&dir, "pattern");
    let local = node_trial(&dir, "pattern_local");
    let oracle = node_trial(&dir, "oracle");
    for views in [&pattern, &local, &oracle] {
        assert_eq!(views.len(), 6);
        assert!(views.iter().all(|v| v["utility_calls"].as_u64() == Some(0)));
    }
    let camera = |v: &serde_json::Value| -> [f64; 3] {
        let c = v["camera_m"].as_array().unwrap();
        [0, 1, 2].map(|k| c[k].as_f64().unwrap())
    };
    for w in local.windows(2) {
        let (a, b) = (camera(&w[0]), camera(&w[1]));
        let d = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
        assert!(d <= 0.1 + 1e-9, "a local move of {d} m");
    }
    let moved = |views: &[serde_json::Value]| views.windows(2).filter(|w| camera(&w[0]) != camera(&w[1])).count();
    assert!(moved(&pattern) >= 4 && moved(&local) >= 4, "the patterns move: {} and {}", moved(&pattern), moved(&local));
    let coverage = |views: &[serde_json::Value], k: usize| views[k]["roi_coverage"].as_f64().unwrap();
    assert!(
        coverage(&oracle, 1) >= coverage(&pattern, 1),
        "oracle {} against pattern {} at view 1",
        coverage(&oracle, 1),
        coverage(&pattern, 1)
    );
    assert!(coverage(&oracle, 5) > coverage(&oracle, 0));
}
