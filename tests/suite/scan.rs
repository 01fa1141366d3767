//! End-to-end tests of `nbv scan` and `nbv experiment plants` on the real binary.

use crate::common;

use common::{entity_paths, errors_of, run, scratch_dir};

fn report(path: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).expect("report written")).expect("valid JSON")
}

/// Runs `nbv scan` with `args`, unrecorded, its report written to `json`, and reads the report.
fn scan_report(json: &std::path::Path, args: &[&str]) -> serde_json::Value {
    let mut argv = vec!["scan"];
    argv.extend_from_slice(args);
    argv.extend_from_slice(&["--no-record", "--out", json.to_str().unwrap()]);
    let out = run(&argv);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    report(json)
}

/// A small scan (young plant, 4 sweep views, 1 local view per node, 10 views in all) does
/// every phase: it sweeps, visits nodes with the local planner on their own ROI, uses its whole
/// budget, finds nodes, and records the queue and the ROI.
#[test]
fn a_scan_sweeps_visits_nodes_and_records_its_queue() {
    let dir = scratch_dir("scan");
    let (rrd, json) = (dir.join("scan.rrd"), dir.join("scan.json"));
    let out = run(&[
        "scan",
        "--plant",
        "stage2",
        "--views",
        "9",
        "--sweep-views",
        "4",
        "--local-views",
        "1",
        "--local-planner",
        "screened",
        "--no-images",
        "--record",
        rrd.to_str().unwrap(),
        "--out",
        json.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("reachable nodes localised within 2 cm"), "{stdout}");
    assert!(stdout.contains("the arm can view") && stdout.contains("not counted, outside the region"), "{stdout}");
    assert!(stdout.contains("in the detector's sight from such a probe"), "{stdout}");
    let r = report(&json);
    let views = r["report"]["views"].as_array().unwrap();
    // The budget is used to the end: views 0 ..= 9.
    assert_eq!(views.len(), 10);
    let phases: Vec<&str> = views.iter().map(|v| v["phase"]["phase"].as_str().unwrap()).collect();
    assert!(phases[..4].iter().all(|p| *p == "sweep"), "{phases:?}");
    assert!(phases[4..].iter().any(|p| *p == "track" || *p == "stem_gap"), "a local phase ran: {phases:?}");
    let visits = r["report"]["visits"].as_array().unwrap();
    assert!(
        visits.iter().any(|v| v["views"].as_u64().unwrap() >= 1 && v["end"].is_string()),
        "a node was visited: {visits:?}"
    );
    // Each visit's views fit its local budget: the start view plus one planned view.
    assert!(visits.iter().all(|v| v["views"].as_u64().unwrap() <= 2), "{visits:?}");
    // stage2 is a young plant whose nodes the sweep alone finds (87–100 % on seeds 0 and 1).
    let nodes = r["report"]["nodes"].as_array().unwrap();
    assert!(!nodes.is_empty());
    let found: Vec<_> = nodes.iter().filter(|n| n["found"].as_bool().unwrap()).collect();
    assert!(found.len() * 2 >= nodes.len(), "at least half the reachable nodes found: {nodes:?}");
    // The arm reaches a view of every node in its band (996 of 996 over the plant experiment's
    // 96 scans): a pose within its joint limits, free of collisions, holds the camera there.
    assert!(nodes.iter().all(|n| n["viewable"] == true), "{nodes:?}");
    // Each node says whether one of those probes has it in the detector's sight.
    assert!(nodes.iter().all(|n| n["in_sight"].is_boolean()), "{nodes:?}");
    let outside = &r["report"]["outside_region"];
    assert!(outside["below"]["viewable"].as_u64() <= outside["below"]["nodes"].as_u64(), "{outside}");
    for n in &found {
        assert!(n["error_m"].as_f64().unwrap() <= 0.02 && n["found_at_view"].as_u64().unwrap() <= 9, "{n}");
    }
    // The scan found them with its local planner's utility calls and no false track piling up.
    assert!(views.last().unwrap()["utility_calls"].as_u64().unwrap() > 0);
    let paths = entity_paths(&rrd);
    for p in ["/world/scan/roi", "/world/scan/queue", "/world/scan/visited", "/world/tracks", "/world/camera"] {
        assert!(paths.contains(p), "{p} missing from {paths:?}");
    }
}

/// Global next-best views: after the sweep's first view, each global view is the reachable
/// candidate of greatest gain, scored by one value call per candidate (36: 12 lattice points,
/// straight and turned by ±30°), and the views differ from the fixed sweep's.
#[test]
fn a_global_next_best_view_scores_every_candidate_and_takes_the_best() {
    let dir = scratch_dir("scan-nbv");
    let scan = |global: &str| {
        let args = ["--plant", "stage2", "--views", "3", "--sweep-views", "4", "--sweep-only", "--global", global];
        scan_report(&dir.join(format!("{global}.json")), &args)
    };
    let nbv = scan("nbv-ray-sum");
    let views = nbv["report"]["views"].as_array().unwrap();
    assert_eq!(views.len(), 4);
    let calls: Vec<u64> = views.iter().map(|v| v["utility_calls"].as_u64().unwrap()).collect();
    assert_eq!(calls, [0, 36, 72, 108], "one call per candidate and global view");
    assert_eq!(nbv["report"]["settings"]["global"]["kind"], "next_best_view");
    let sweep = scan("sweep");
    let camera = |r: &serde_json::Value, k: usize| r["report"]["views"][k]["camera_m"].clone();
    assert_eq!(camera(&nbv, 0), camera(&sweep, 0), "both start at the sweep's first view");
    assert!((1..4).any(|k| camera(&nbv, k) != camera(&sweep, k)), "the views are chosen, not swept");
    // Every global view lies at the standoff from a point of the stem's plane (x = 0.65 m).
    for k in 1..4 {
        let c = camera(&nbv, k);
        let x = c[0].as_f64().unwrap();
        assert!(x < 0.65 - 0.3 && x > 0.65 - 0.46, "view {k} at {c}");
    }
}

/// The same scan twice gives the same report, bit for bit (timings aside).
#[test]
fn the_same_scan_gives_the_same_report() {
    let dir = scratch_dir("scan-repeat");
    let scan = |name: &str| {
        let args = ["--plant", "stage1", "--views", "5", "--sweep-views", "3", "--local-views", "1"];
        let mut r = scan_report(&dir.join(name), &args);
        for k in ["scan_s", "set_up_s", "evaluate_s"] {
            r.as_object_mut().unwrap().remove(k);
        }
        r["report"].as_object_mut().unwrap().remove("replay_s");
        r
    };
    assert_eq!(scan("a.json"), scan("b.json"));
}

/// The smallest plant file: a stem with a leaf node at 0.80 m and a fruit node at 1.00 m, both in
/// plain view. Both are reachable, both are found within 2 cm with their class, no track is
/// false, and their cubes are mostly seen.
#[test]
fn a_hand_built_plant_scores_as_known() {
    let dir = scratch_dir("scan-example");
    let json = dir.join("scan.json");
    let plant = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/plants/example.obj");
    let r = scan_report(&json, &["--plant-mesh", plant, "--views", "5", "--sweep-views", "3", "--local-views", "1"]);
    let nodes = r["report"]["nodes"].as_array().unwrap();
    let ids: Vec<u64> = nodes.iter().map(|n| n["node"].as_u64().unwrap()).collect();
    assert_eq!(ids, [0, 1], "{nodes:?}");
    assert_eq!(nodes[0]["class"], "leaf");
    assert_eq!(nodes[1]["class"], "fruit");
    for n in nodes {
        assert!(n["found"].as_bool().unwrap(), "{n}");
        // The detector localises the visible face of the 24 mm node cube: within 2 cm.
        assert!(n["error_m"].as_f64().unwrap() <= 0.02, "{n}");
        assert!(n["coverage"].as_f64().unwrap() > 50.0, "{n}");
        assert_eq!(n["best_visible"].as_f64().unwrap(), 1.0, "in plain view: {n}");
    }
    assert_eq!(r["report"]["false_tracks"], 0);
    assert_eq!(r["report"]["tracks"], 2);
}

#[test]
fn bad_scan_settings_fail_with_one_error_naming_the_field() {
    for (args, field) in [
        (vec!["scan", "--sweep-views", "0", "--no-record"], "scan.sweep_views"),
        (vec!["scan", "--local-sigma-m", "-1", "--no-record"], "scan.local_sigma_m"),
        (vec!["scan", "--local-camera-half-m", "0.2,-0.1,0.1", "--no-record"], "scan.local_camera_half_m"),
        (vec!["scan", "--region-height-m", "1.2,0.6", "--no-record"], "scan.region_height_m"),
        (vec!["experiment", "plants", "--quick", "--scan-region-height-m", "0.5,inf"], "scan.region_height_m"),
        (vec!["experiment", "nodes", "--quick", "--scan-region-height-m", "0.2,1.9"], "--scan-region-height-m"),
    ] {
        let (code, errors) = errors_of(&args);
        assert_eq!(code, Some(1), "{args:?}");
        assert_eq!(errors.len(), 1, "{args:?}: {errors:?}");
        assert!(errors[0].contains(field), "{args:?}: {errors:?}");
    }
    let (code, errors) = errors_of(&["scan", "--local-camera-half-m", "0.2,0.1", "--no-record"]);
    assert_eq!(code, Some(2), "clap rejects two numbers");
    assert!(errors.iter().any(|e| e.contains("3 comma-separated numbers")), "{errors:?}");
}

/// A taller region counts the nodes above and below the trials' band as reachable: every node
/// of the default region is still there, with the same height, and more join it.
#[test]
fn a_taller_region_counts_the_nodes_outside_the_band() {
    let dir = scratch_dir("scan-height");
    let scan_with = |name: &str, views: &str, extra: &[&str]| {
        let mut args = vec!["--plant", "stage4", "--views", views, "--sweep-views", "3", "--sweep-only"];
        args.extend_from_slice(extra);
        scan_report(&dir.join(name), &args)
    };
    let scan = |name: &str, extra: &[&str]| scan_with(name, "1", extra);
    let heights = |r: &serde_json::Value| -> Vec<(u64, f64)> {
        let nodes = r["report"]["nodes"].as_array().unwrap();
        nodes.iter().map(|n| (n["node"].as_u64().unwrap(), n["height_m"].as_f64().unwrap())).collect()
    };
    let band = scan("band.json", &[]);
    let tall = scan("tall.json", &["--region-height-m", "0.2,1.9"]);
    assert_eq!(tall["report"]["settings"]["region_height_m"], serde_json::json!([0.2, 1.9]));
    let (in_band, in_tall) = (heights(&band), heights(&tall));
    assert!(in_band.iter().all(|n| in_tall.contains(n)), "{in_band:?} ⊄ {in_tall:?}");
    assert!(in_band.iter().all(|(_, z)| (0.55..=1.45).contains(z)), "{in_band:?}");
    assert!(in_tall.iter().all(|(_, z)| (0.2..=1.9).contains(z)), "{in_tall:?}");
    // What the band left outside is now inside: as many more nodes as it counted below and
    // above it (none lie beside the region).
    let outside = &band["report"]["outside_region"];
    let left_out = outside["below"]["nodes"].as_u64().unwrap() + outside["above"]["nodes"].as_u64().unwrap();
    let tall_outside = &tall["report"]["outside_region"];
    let still_out = tall_outside["below"]["nodes"].as_u64().unwrap() + tall_outside["above"]["nodes"].as_u64().unwrap();
    assert!(left_out > 0, "stage4 has nodes outside the band: {outside}");
    assert_eq!(in_tall.len() as u64 + still_out, in_band.len() as u64 + left_out, "{outside} {tall_outside}");
    assert!(in_tall.len() > in_band.len(), "{in_band:?} {in_tall:?}");
    // Up to 2 m the sweep's top row (its camera 1.73 m high, level) is out of the arm's reach:
    // the scan takes that view tilted up from below instead, and keeps its whole budget.
    let top = scan_with("top.json", "2", &["--region-height-m", "0.4,2.0"]);
    let cameras: Vec<Vec<f64>> = top["report"]["views"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v["camera_m"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect())
        .collect();
    assert_eq!(cameras.len(), 3, "{cameras:?}");
    assert!(cameras[..2].iter().all(|c| c[0] == 0.2), "level views 0.45 m in front: {cameras:?}");
    assert!(cameras[2][0] > 0.2 && cameras[2][2] < 1.7, "the top view, tilted: {cameras:?}");
}

/// The quick plant-scan experiment runs both arms on the same scans, resumes without redoing
/// them, and reports a table with the paired difference and the found-against-views figure.
#[test]
fn the_plant_scan_experiment_runs_resumes_and_reports() {
    let dir = scratch_dir("plants");
    let results = dir.join("plants.jsonl");
    let args = ["experiment", "plants", "--quick", "--planners", "random", "--out", results.to_str().unwrap()];
    let out = run(&args);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let lines = std::fs::read_to_string(&results).unwrap();
    assert_eq!(lines.lines().count(), 6, "3 plants × 2 arms");
    let again = run(&args);
    assert!(
        String::from_utf8_lossy(&again.stderr).contains("6 already in"),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    assert_eq!(std::fs::read_to_string(&results).unwrap(), lines, "nothing re-run");
    let report_dir = dir.join("report");
    let out = run(&["report", results.to_str().unwrap(), "--out", report_dir.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let table = std::fs::read_to_string(report_dir.join("plants.md")).unwrap();
    assert!(table.contains("| sweep alone | 3 |"), "{table}");
    assert!(table.contains("| sweep + Random | 3 |") && table.contains("(n 3)"), "{table}");
    assert!(table.contains("Found of the nodes in the detector's sight from a probe"), "{table}");
    assert!(report_dir.join("plants-found.svg").exists() && report_dir.join("plants-found.png").exists());
}
