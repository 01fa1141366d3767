//! End-to-end: the ABB IRB 1200 carries the camera — recorded, collision-checked, and never
//! freezing a trial on a viewpoint it cannot take.

use crate::common;

use common::*;

fn camera_positions(m: &serde_json::Value) -> Vec<[f64; 3]> {
    m["views"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| {
            let c = v["camera_m"].as_array().unwrap();
            [c[0].as_f64().unwrap(), c[1].as_f64().unwrap(), c[2].as_f64().unwrap()]
        })
        .collect()
}

fn straight_line_m(c: &[[f64; 3]]) -> f64 {
    c.windows(2)
        .map(|w| ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2) + (w[1][2] - w[0][2]).powi(2)).sqrt())
        .sum()
}

#[test]
fn the_arm_moves_over_several_ticks_and_is_recorded() {
    let dir = scratch_dir("arm-record");
    let (rrd, json) = (dir.join("arm.rrd"), dir.join("arm.json"));
    let out = run(&[
        "run",
        "--planner",
        "gradient",
        "--views",
        "3",
        "--no-images",
        "--record",
        rrd.to_str().unwrap(),
        "--metrics",
        json.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("camera on the arm"));
    let rows = rows_per_path(&rrd);
    // The links are nested as the URDF's tree, each pose relative to its parent link.
    let chain = ["pedestal", "base_link", "link_1", "link_2", "link_3", "link_4", "link_5", "link_6"];
    let link_4 = format!("/world/robot/{}", chain[..6].join("/"));
    for depth in 1..=chain.len() {
        let path = format!("/world/robot/{}", chain[..depth].join("/"));
        assert!(rows.contains_key(&path), "{path} pose missing: {rows:?}");
    }
    assert!(rows.keys().any(|p| p.starts_with("/world/robot/pedestal/") && p.ends_with("/camera_link")), "{rows:?}");
    assert!(rows.contains_key(&format!("{link_4}/geometry/0")), "link geometry missing: {rows:?}");
    // One camera pose per view, but the arm's pose on every tick: more ticks than views.
    let views = rows["/world/camera"];
    assert_eq!(views, 4, "views 0..=3");
    assert!(rows[&link_4] > views + 2, "arm logged on {} ticks only", rows[&link_4]);

    let m = metrics(&json);
    assert_eq!(m["trial"]["robot"]["enabled"], true);
    // The camera's path along the joint motion is at least the straight line between views.
    let c = camera_positions(&m);
    let path = m["views"][3]["trajectory_m"].as_f64().unwrap();
    assert!(path >= straight_line_m(&c) - 1e-9, "{path} < {}", straight_line_m(&c));
}

#[test]
fn the_free_camera_travels_in_straight_lines() {
    let dir = scratch_dir("free-camera");
    let json = dir.join("free.json");
    let out = run(&[
        "run",
        "--planner",
        "random",
        "--views",
        "3",
        "--free-camera",
        "--no-record",
        "--metrics",
        json.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let m = metrics(&json);
    assert_eq!(m["trial"]["robot"]["enabled"], false);
    let c = camera_positions(&m);
    let path = m["views"][3]["trajectory_m"].as_f64().unwrap();
    assert!((path - straight_line_m(&c)).abs() < 1e-9, "{path} vs {}", straight_line_m(&c));
    assert!(m["views"].as_array().unwrap().iter().all(|v| v["motion_failures"] == 0));
}

/// In the dense stage-8 canopy, with leaves as obstacles, many proposals collide; every
/// registered planner reacts, the refusals are counted, and the trial still ends with all its
/// views.
#[test]
fn refused_viewpoints_are_counted_and_never_freeze_a_trial() {
    let dir = scratch_dir("arm-refusals");
    // The paper's planners' bounded reactions: MAX_MOTION_TRIES (5) tries per view, SamplingNBV
    // down its ranking of 10. (The others' bounds are their own parameters.)
    let tries_per_view = [("gradient", 5), ("sampling", 10), ("random", 5)];
    let registry = nbv_app::planners::builtin();
    assert!(tries_per_view.iter().all(|(p, _)| registry.get(p).is_some()), "a renamed planner");
    let mut total = 0;
    for planner in registry.names() {
        let json = dir.join(format!("{planner}.json"));
        let out = run(&[
            "run",
            "--planner",
            planner,
            "--plant",
            "stage8",
            "--leaves-are-obstacles",
            "--views",
            "4",
            "--no-record",
            "--metrics",
            json.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{planner}: {}", String::from_utf8_lossy(&out.stderr));
        let m = metrics(&json);
        assert_eq!(m["completed"], true);
        let views = m["views"].as_array().unwrap();
        assert_eq!(views.len(), 5);
        let f: Vec<u64> = views.iter().map(|v| v["motion_failures"].as_u64().unwrap()).collect();
        assert!(f.windows(2).all(|w| w[1] >= w[0]), "{planner}: failures only accumulate {f:?}");
        if let Some((_, per_view)) = tries_per_view.iter().find(|(p, _)| *p == planner) {
            assert!(f.windows(2).all(|w| w[1] - w[0] <= *per_view), "{planner}: {f:?}");
        }
        total += f[4];
    }
    assert!(total > 0, "stage8 has leaves in the way of some proposals");
}

#[test]
fn a_broken_urdf_is_reported_by_element_and_nothing_is_written() {
    let dir = scratch_dir("bad-urdf");
    let urdf = dir.join("bad.urdf");
    let good = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/abb_irb1200_5_09.urdf")).unwrap();
    std::fs::write(&urdf, good.replace(r#"<parent link="link_2"/>"#, r#"<parent link="link_two"/>"#)).unwrap();
    let rrd = dir.join("never.rrd");
    let out = run(&["run", "--urdf", urdf.to_str().unwrap(), "--record", rrd.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("joint joint_3") && err.contains("link_two"), "{err}");
    assert!(!rrd.exists(), "no recording for a run that never started");
    let missing = run(&["run", "--urdf", dir.join("nope.urdf").to_str().unwrap(), "--no-record"]);
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("nope.urdf"));
}
