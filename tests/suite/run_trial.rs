//! End-to-end: the real `nbv` binary runs trials, records them, and rejects bad input.

use crate::common;

use common::*;

#[test]
fn a_run_writes_a_readable_recording_with_the_documented_paths() {
    let dir = scratch_dir("record");
    let rrd = dir.join("run.rrd");
    let json = dir.join("m.json");
    let out = run(&["run", "--views", "2", "--record", rrd.to_str().unwrap(), "--metrics", json.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("coverage%"), "per-view table printed: {stdout}");

    let paths = entity_paths(&rrd);
    for p in [
        "/world",
        "/world/scene/stem",
        "/world/scene/leaflet",
        "/world/roi",
        "/world/ground_truth/nodes",
        "/world/ground_truth/target",
        "/world/camera",
        "/world/camera/image",
        "/world/camera/image/rgb",
        "/world/camera/image/depth",
        "/world/camera/image/segmentation",
        "/world/camera/image/gain",
        "/world/detections",
        "/world/tracks",
        "/world/trajectory",
        "/world/map/occupied",
        "/metrics/roi_coverage",
        "/metrics/f1",
        "/metrics/gain_image_scale_bits",
        // The recording's properties name the planner, its parameters and its objective.
        "/__properties/planner",
    ] {
        assert!(paths.contains(p), "{p} missing from {paths:?}");
    }
    // The layout the viewer opens on: a viewport, the 3D world (two views), four camera images
    // and three metric time series, activated as the recording's default.
    let (layout, activated) = blueprint_of(&rrd);
    assert!(layout.contains("/viewport"), "a blueprint viewport in {layout:?}");
    let views = layout.iter().filter(|p| p.strip_prefix("/view/").is_some_and(|id| !id.contains('/'))).count();
    assert_eq!(views, 9, "9 views (the world framed on the ROI and whole) in {layout:?}");
    assert!(activated, "the blueprint is activated as the default layout");
    // The work view's eye is set in the same blueprint store, as a property of one view.
    let eyes: Vec<_> = layout.iter().filter(|p| p.starts_with("/view/") && p.ends_with("/EyeControls3D")).collect();
    assert_eq!(eyes.len(), 1, "one framed 3D view in {layout:?}");
    let framed_view = eyes[0].trim_end_matches("/EyeControls3D");
    assert!(layout.contains(framed_view), "the eye belongs to a view of the layout: {framed_view}");
    if rerun_cli_available() {
        let v = std::process::Command::new("rerun").args(["rrd", "verify", rrd.to_str().unwrap()]).output().unwrap();
        assert!(v.status.success(), "rerun rrd verify: {}", String::from_utf8_lossy(&v.stderr));
    }

    let m = metrics(&json);
    assert_eq!(m["trial"]["seed"], 0);
    let views = m["views"].as_array().unwrap();
    assert_eq!(views.len(), 3, "views 0, 1, 2");
    for key in [
        "view",
        "roi_coverage",
        "f1",
        "precision",
        "recall",
        "utility_calls",
        "trajectory_m",
        "target_detected",
        "target_sigma_m",
        "utility",
    ] {
        assert!(views[0].get(key).is_some(), "{key} missing");
    }
    // Coverage never decreases as views are added.
    let cov: Vec<f64> = views.iter().map(|v| v["roi_coverage"].as_f64().unwrap()).collect();
    assert!(cov.windows(2).all(|w| w[1] >= w[0]), "{cov:?}");
    assert!(cov[2] > cov[0]);
}

#[test]
fn the_same_seed_gives_the_same_numbers() {
    let dir = scratch_dir("determinism");
    let once = |name: &str, seed: &str| {
        let json = dir.join(name);
        let out = run(&[
            "run",
            "--views",
            "2",
            "--no-record",
            "--seed",
            seed,
            "--plant",
            "stage2",
            "--metrics",
            json.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        metrics(&json)["views"].clone()
    };
    assert_eq!(once("a.json", "7"), once("b.json", "7"));
    assert_ne!(once("a.json", "7"), once("c.json", "8"));
}

fn assert_clean_failure(args: &[&str], expected: &str, dir: &std::path::Path) {
    let out = run(args);
    assert!(!out.status.success(), "{args:?} should fail");
    let stderr = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    assert!(lines.iter().any(|l| l.contains(expected)), "{args:?}: expected {expected:?} in {stderr}");
    assert!(lines.len() <= 3, "{args:?}: a short error, got {stderr}");
    let files: Vec<_> = std::fs::read_dir(dir).unwrap().collect();
    assert!(files.is_empty(), "{args:?} left files behind: {files:?}");
}

#[test]
fn bad_input_fails_clearly_and_writes_nothing() {
    let dir = scratch_dir("bad-input");
    let rrd = dir.join("x.rrd");
    let r = rrd.to_str().unwrap();
    assert_clean_failure(&["run", "--plant", "stage42", "--record", r], "unknown plant preset", &dir);
    assert_clean_failure(&["run", "--views", "0", "--record", r], "views must be at least 1", &dir);
    assert_clean_failure(&["run", "--views", "-3", "--record", r], "views must be at least 1", &dir);
    assert_clean_failure(&["run", "--target-node", "99", "--record", r], "does not exist", &dir);
    let objective = ["run", "--planner", "random", "--objective", "voxel_gain", "--record", r];
    assert_clean_failure(&objective, "--objective: planner random evaluates no utility", &dir);
    let blocker = std::env::temp_dir().join(format!("nbv-e2e-{}-blocker", std::process::id()));
    std::fs::write(&blocker, b"a file, not a directory").unwrap();
    let inside_file = blocker.join("x.rrd");
    assert_clean_failure(&["run", "--record", inside_file.to_str().unwrap()], "cannot", &dir);
    let _ = std::fs::remove_file(&blocker);
}

#[test]
fn ctrl_c_leaves_a_readable_recording() {
    let dir = scratch_dir("ctrl-c");
    let rrd = dir.join("stopped.rrd");
    let json = dir.join("stopped.json");
    let child = nbv()
        .args([
            "run",
            "--views",
            "200",
            "--no-images",
            "--record",
            rrd.to_str().unwrap(),
            "--metrics",
            json.to_str().unwrap(),
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until a few views have been recorded.
    let start = std::time::Instant::now();
    while std::fs::metadata(&rrd).map(|m| m.len()).unwrap_or(0) < 200_000 && start.elapsed().as_secs() < 60 {
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let status = std::process::Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(status.success());
    let out = child.wait_with_output().unwrap();
    // Stopped early, everything written: exit status 130, so a script can tell.
    assert_eq!(out.status.code(), Some(130), "{}", String::from_utf8_lossy(&out.stderr));
    let paths = entity_paths(&rrd);
    assert!(paths.contains("/world/camera"));
    let m = metrics(&json);
    let n = m["views"].as_array().unwrap().len();
    assert!((1..201).contains(&n), "{n} views recorded");
    assert_eq!(m["completed"], false);
}

#[test]
fn configuration_mistakes_are_errors_that_name_the_field() {
    let dir = scratch_dir("config-mistakes");
    let json = dir.join("trial.json");
    let out = run(&["run", "--no-record", "--free-camera", "--views", "1", "--metrics", json.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let trial = metrics(&json)["trial"].clone();
    let write = |name: &str, edit: &dyn Fn(&mut serde_json::Value)| {
        let mut c = trial.clone();
        edit(&mut c);
        let p = dir.join(name);
        std::fs::write(&p, serde_json::to_string(&c).unwrap()).unwrap();
        p
    };
    let cases: Vec<(std::path::PathBuf, &str)> = vec![
        (write("viewz.json", &|c| c["viewz"] = 7.into()), "at viewz: unknown field `viewz`"),
        (write("grid.json", &|c| c["grid_resolution_m"] = (-0.002).into()), "grid_resolution_m"),
        (write("robot.json", &|c| c["robot"]["speed_fractoin"] = 0.3.into()), "at robot.speed_fractoin: unknown field"),
        (
            write("step-sise.json", &|c| c["planner"] = serde_json::json!({ "gradient": { "step_sise": 0.5 } })),
            "at planner.gradient.step_sise: unknown field `step_sise`",
        ),
        (
            write("negative.json", &|c| {
                c["planner"] =
                    serde_json::json!({ "gradient": { "optimizer": { "kind": "ascent", "step_size": -1.0 } } })
            }),
            "planner.gradient.optimizer.step_size: must be a positive finite number, got -1",
        ),
        (
            write("sampling-params.json", &|c| c["planner"] = serde_json::json!({ "sampling": { "candidate": 20 } })),
            "at planner.sampling.candidate: unknown field `candidate`, expected `objective` or `candidates`",
        ),
        (
            write("random-params.json", &|c| c["planner"] = serde_json::json!({ "random": { "candidates": 20 } })),
            "at planner.random.candidates: unknown field `candidates`, there are no fields",
        ),
        (
            write("objective.json", &|c| c["planner"] = serde_json::json!({ "screened": { "objective": "voxel" } })),
            "at planner.screened.objective: unknown variant `voxel`",
        ),
        (write("planner-name.json", &|c| c["planner"] = "gradiant".into()), "unknown planner \"gradiant\""),
        (
            // The legacy `planner_params` key is upgraded only beside a bare planner name, as
            // older versions wrote it; beside today's form it is a mistake.
            write("stray-params.json", &|c| {
                c["planner"] = serde_json::json!({ "gradient": {} });
                c["planner_params"] = serde_json::json!({ "max_step_m": 0.1 });
            }),
            "at planner_params: unknown field `planner_params`",
        ),
        (
            write("target-node.json", &|c| c["scene"]["target_node"] = "midle".into()),
            // Named however the file orders its keys: `scene.target_node: …` or `scene: target_node: …`.
            "target_node: target node \"midle\" is not bottom, middle, top or a node index",
        ),
        (
            write("screened-params.json", &|c| c["planner"] = serde_json::json!({ "screened": { "probes": 0 } })),
            "planner.screened.probes: must lie in 1..=candidates (16), got 0",
        ),
    ];
    for (path, needle) in cases {
        let (code, errors) = errors_of(&["run", "--no-record", "--config", path.to_str().unwrap()]);
        assert_eq!(code, Some(1), "{}", path.display());
        assert_eq!(errors.len(), 1, "{errors:?}");
        assert!(errors[0].contains(needle), "{:?} does not say {needle:?}", errors[0]);
    }
    for bad in ["nan", "inf", "-0.1"] {
        let (code, errors) = errors_of(&["run", "--planner", "gradient", "--no-record", "--step-size", bad]);
        assert_ne!(code, Some(0), "--step-size {bad}");
        assert!(errors.iter().any(|e| e.contains("must be a positive finite number")), "{errors:?}");
    }
    let (code, errors) =
        errors_of(&["experiment", "nodes", "--jobs", "0", "--out", dir.join("x.jsonl").to_str().unwrap()]);
    assert_eq!(code, Some(1));
    assert!(errors[0].contains("--jobs must be at least 1"), "{errors:?}");
    // An experiment seed from 2^20 up would share its trials' random streams with a smaller
    // seed's: refused before any trial runs, by every command that takes one.
    let out = dir.join("seed.jsonl");
    let experiment = ["experiment", "nodes", "--quick", "--seed", "1048576", "--out", out.to_str().unwrap()];
    for args in [&experiment[..], &["diagnose", "nodes", "--quick", "--seed", "1048576"][..]] {
        let (code, errors) = errors_of(args);
        assert_ne!(code, Some(0), "{args:?}");
        assert_eq!(errors.len(), 1, "{errors:?}");
        assert!(errors[0].contains("--seed") && errors[0].contains("below 1048576"), "{errors:?}");
    }
    assert!(!out.exists(), "nothing is written for a refused seed");
}

#[test]
fn any_planner_takes_its_parameters_on_the_command_line() {
    let dir = scratch_dir("planner-params");
    let json = dir.join("m.json");
    let out = run(&[
        "run",
        "--no-record",
        "--views",
        "1",
        "--planner",
        "screened",
        "--planner-params",
        r#"{"candidates":24,"probes":3}"#,
        "--metrics",
        json.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let params = &metrics(&json)["trial"]["planner"]["screened"];
    assert_eq!((params["candidates"].as_u64(), params["probes"].as_u64()), (Some(24), Some(3)), "{params}");
    assert!(params["radius_m"].is_number(), "the fields left out keep their defaults: {params}");
    let (code, errors) =
        errors_of(&["run", "--no-record", "--planner", "sampling", "--planner-params", r#"{"candidate":5}"#]);
    assert_eq!(code, Some(1), "{errors:?}");
    assert_eq!(errors.len(), 1, "{errors:?}");
    assert!(errors[0].contains("--planner-params: planner.sampling.candidate: unknown field"), "{errors:?}");
}

/// A port nothing listens on: bound, then closed, so the OS refuses connections to it.
fn closed_port() -> u16 {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    listener.local_addr().unwrap().port()
}

#[test]
fn a_viewer_address_nobody_answers_ends_the_run_at_once_with_one_error() {
    let dir = scratch_dir("connect-closed");
    let json = dir.join("m.json");
    let addr = format!("127.0.0.1:{}", closed_port());
    let started = std::time::Instant::now();
    let out = run(&["run", "--views", "1", "--connect", &addr, "--metrics", json.to_str().unwrap()]);
    // The probe waits at most 3 s per address; 10 s is the promise the README makes.
    assert!(started.elapsed() < std::time::Duration::from_secs(10), "took {:?}", started.elapsed());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    let errors: Vec<_> = stderr.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(errors.len(), 1, "one error line: {stderr}");
    assert!(errors[0].contains(&addr), "the error names the address: {}", errors[0]);
    assert!(!stderr.contains("ERROR"), "no log noise besides the error line: {stderr}");
    assert!(!json.exists(), "no trial ran, so no metrics");
}

#[test]
fn a_viewer_that_goes_away_mid_run_costs_the_stream_not_the_results() {
    let dir = scratch_dir("connect-vanish");
    let json = dir.join("m.json");
    // Accepts the probe's connection, then closes: every later connection is refused, as when a
    // viewer is shut while the trial runs.
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    let acceptor = std::thread::spawn(move || {
        let (conn, _) = listener.accept().unwrap();
        drop(conn);
        drop(listener);
    });
    let started = std::time::Instant::now();
    let out = run(&["run", "--views", "1", "--no-images", "--connect", &addr, "--metrics", json.to_str().unwrap()]);
    let took = started.elapsed();
    acceptor.join().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "the run stands: {stderr}");
    // The closed viewer refuses the end-of-run probe, so the run does not wait out the 20 s
    // flush timeout meant for a live viewer that is still receiving (the run itself takes
    // well under a second; 12 s leaves a loaded host room).
    assert!(took < std::time::Duration::from_secs(12), "the run waited {took:?} for a closed viewer");
    assert!(
        stderr.lines().any(|l| l.starts_with("warning:") && l.contains("viewer stopped answering")),
        "one warning says the stream is incomplete: {stderr}"
    );
    let m = metrics(&json);
    assert_eq!(m["views"].as_array().unwrap().len(), 2, "views 0 and 1 kept");
    // Typed in the file: its kind, and its text.
    assert!(m["warnings"]
        .as_array()
        .unwrap()
        .iter()
        .any(|w| w["kind"] == "recording" && w["message"].as_str().unwrap().contains("viewer")));
}

#[test]
fn the_default_trial_shows_a_planner_finding_a_hidden_target() {
    let dir = scratch_dir("default-trial");
    let json = dir.join("m.json");
    let out = run(&["run", "--no-record", "--metrics", json.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let m = metrics(&json);
    assert_eq!(m["trial"]["planner"].as_object().map(|p| p.contains_key("screened")), Some(true), "{}", m["trial"]);
    let views = m["views"].as_array().unwrap();
    assert_eq!(views[0]["target_detected"], false, "the target starts hidden");
    assert!(views.iter().any(|v| v["target_detected"] == true), "and is found");
    assert!(views.last().unwrap()["utility_calls"].as_u64().unwrap() > 0, "by evaluating the utility");
    // The table is followed by the command that compares the planners on this trial, and that
    // command runs.
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout.lines().find_map(|l| l.strip_prefix("compare the planners on this trial: ")).expect("hint");
    let mut words: Vec<&str> = line.split(' ').skip(1).collect();
    // The same trial, shortened to one view and two cheap planners.
    let views = words.iter().position(|w| *w == "--views").expect("the hint names the views");
    words[views + 1] = "1";
    words.extend(["--planners", "random,scripted"]);
    let out = run(&words);
    assert!(out.status.success(), "{line}: {}", String::from_utf8_lossy(&out.stderr));
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(table.contains("stage2 · seed 0 · 1 views"), "{table}");
    for name in ["Random", "Scripted sweep"] {
        assert_eq!(table.lines().filter(|l| l.starts_with(name)).count(), 1, "{name} row in {table}");
    }
}

#[test]
fn a_profiled_run_lists_every_stage_and_computes_the_same_numbers() {
    let dir = scratch_dir("profile");
    let (profiled, plain) = (dir.join("p.json"), dir.join("n.json"));
    let args = ["run", "--views", "1", "--planner", "gradient", "--no-record", "--metrics"];
    let out = run(&[&args[..], &[profiled.to_str().unwrap(), "--profile"]].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    for stage in ["set-up", "start-up", "move", "sense", "visibility", "detect", "score", "fuse", "plan", "evaluate"] {
        assert!(stdout.lines().any(|l| l.starts_with(stage)), "{stage} row in {stdout}");
    }
    // The shares add up to the total's 100 % (rounded to one decimal each).
    let shares: Vec<f64> = stdout
        .lines()
        .skip_while(|l| !l.starts_with("stage "))
        .skip(1)
        .take_while(|l| !l.starts_with("total"))
        .map(|l| l.split_whitespace().rev().nth(1).unwrap().parse().unwrap())
        .collect();
    assert_eq!(shares.len(), 14, "{stdout}");
    assert!((shares.iter().sum::<f64>() - 100.0).abs() < 0.1 * shares.len() as f64, "{shares:?}");
    let out = run(&[&args[..], &[plain.to_str().unwrap()]].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(metrics(&profiled)["views"], metrics(&plain)["views"], "profiling changes no result");
}
