//! End-to-end: plants from mesh files through the real binary — the preset round trip gives the
//! preset's per-view results, a folder of plants runs the node protocol, and every kind of bad
//! file ends with one `error:` line and exit code 1.

use crate::common;

use std::path::Path;

use common::*;

fn example_obj() -> &'static str {
    concat!(env!("CARGO_MANIFEST_DIR"), "/assets/plants/example.obj")
}

#[test]
fn an_exported_preset_runs_exactly_like_the_preset_in_every_written_format() {
    let dir = scratch_dir("plant-round-trip");
    let run_views = |scene: &[&str], metrics_path: &Path| {
        let mut args = vec!["run", "--seed", "2", "--target-node", "middle", "--planner", "gradient", "--views", "3"];
        args.extend(scene);
        args.extend(["--no-record", "--metrics", metrics_path.to_str().unwrap()]);
        let out = run(&args);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        metrics(metrics_path)["views"].clone()
    };
    let from_preset = run_views(&["--plant", "stage4"], &dir.join("preset.json"));
    assert_eq!(from_preset.as_array().unwrap().len(), 4);
    for ext in ["glb", "obj", "ply"] {
        let file = dir.join(format!("plant.{ext}"));
        let out = run(&["plant", "export", "--plant", "stage4", "--seed", "2", "--out", file.to_str().unwrap()]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let from_mesh = run_views(&["--plant-mesh", file.to_str().unwrap()], &dir.join(format!("{ext}.json")));
        assert_eq!(from_mesh, from_preset, "{ext}: per-view results differ from the preset's");
    }
    // Any other extension is refused with one error line, and nothing is written.
    let stl = dir.join("plant.stl");
    let (code, errors) = errors_of(&["plant", "export", "--out", stl.to_str().unwrap()]);
    assert_eq!(code, Some(1));
    assert_eq!(errors.len(), 1, "{errors:?}");
    assert!(errors[0].contains(".glb, .obj or .ply"), "{}", errors[0]);
    assert!(!stl.exists());
}

#[test]
fn a_folder_of_plants_runs_the_node_protocol() {
    let dir = scratch_dir("plant-folder");
    let plants = dir.join("plants");
    std::fs::create_dir_all(&plants).unwrap();
    std::fs::copy(example_obj(), plants.join("a-example.obj")).unwrap();
    let glb = plants.join("b-stage2.glb");
    assert!(run(&["plant", "export", "--plant", "stage2", "--out", glb.to_str().unwrap()]).status.success());
    let results = dir.join("nodes.jsonl");
    let out = run(&[
        "experiment",
        "nodes",
        "--quick",
        "--planners",
        "random",
        "--plants",
        plants.to_str().unwrap(),
        "--out",
        results.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let lines: Vec<serde_json::Value> =
        std::fs::read_to_string(&results).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    // Two plants × 3 nodes × 2 rotations in the quick subset.
    assert_eq!(lines.len(), 12);
    let scenes: std::collections::BTreeSet<String> =
        lines.iter().map(|l| l["config"]["scene"]["path"].as_str().unwrap().to_string()).collect();
    assert_eq!(scenes.len(), 2, "{scenes:?}");
    assert!(lines.iter().all(|l| l["views"].as_array().unwrap().len() == 6));
}

/// Runs `nbv run --plant-mesh path` (with `extra` options) and expects one `error:` line
/// containing `needle` and exit code 1.
fn fails_with(path: &Path, extra: &[&str], needle: &str) {
    let mut args = vec!["run", "--plant-mesh", path.to_str().unwrap(), "--no-record", "--views", "1"];
    args.extend(extra);
    let (code, errors) = errors_of(&args);
    assert_eq!(code, Some(1), "{}: {errors:?}", path.display());
    assert_eq!(errors.len(), 1, "{errors:?}");
    assert!(errors[0].contains(needle), "{:?} does not say {needle:?}", errors[0]);
}

#[test]
fn bad_plant_files_end_with_one_error_line() {
    let dir = scratch_dir("plant-bad");
    let example = std::fs::read_to_string(example_obj()).unwrap();
    let write = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    fails_with(&dir.join("missing.glb"), &[], "missing.glb");
    fails_with(&write("plant.stl", "solid\n"), &[], "unknown mesh format");
    fails_with(&write("corrupt.glb", "not a glb"), &[], "not a valid glTF file");
    fails_with(
        &write("no-node.obj", &example.replace("leaf_node.0", "leaflet").replace("fruit_node.1", "fruit")),
        &[],
        "no node",
    );
    fails_with(&write("nan.obj", &example.replace("v 0.20 -0.05 0.78", "v inf -0.05 0.78")), &[], "non-finite");
    fails_with(&write("flat.obj", &example.replace("v 0.09 0.0 0.97", "v 0.05 0.0 0.97")), &[], "degenerate");
    fails_with(&write("renamed.obj", &example.replace("o stem", "o Cube")), &[], "\"Cube\" is not a plant part");
    // Millimetres read as metres: the plant is 1000 times too tall for any node to be reached.
    fails_with(Path::new(example_obj()), &["--mesh-units", "mm"], "no node lies within the reachable height band");
}
