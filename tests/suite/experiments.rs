//! End-to-end: the quick experiment subsets reproduce the paper's qualitative claims, and the
//! batch runner resumes and shards without losing or repeating trials.

use crate::common;

use std::collections::HashMap;

use common::*;

/// Mean of `key` at view `k` per planner, from a results file.
fn means(path: &std::path::Path, key: &str, k: usize) -> HashMap<String, f64> {
    let mut sums: HashMap<String, (f64, usize)> = HashMap::new();
    for line in std::fs::read_to_string(path).unwrap().lines() {
        let t: serde_json::Value = serde_json::from_str(line).unwrap();
        let v = t["views"][k][key].as_f64().unwrap();
        let e = sums.entry(t["planner"].as_str().unwrap().to_string()).or_default();
        e.0 += v;
        e.1 += 1;
    }
    sums.into_iter().map(|(p, (s, n))| (p, s / n as f64)).collect()
}

#[test]
fn quick_node_experiment_shows_the_papers_claims() {
    let dir = scratch_dir("exp-nodes");
    let out = dir.join("nodes.jsonl");
    let run_out = run(&["experiment", "nodes", "--quick", "--out", out.to_str().unwrap()]);
    assert!(run_out.status.success(), "{}", String::from_utf8_lossy(&run_out.stderr));
    assert_eq!(
        std::fs::read_to_string(&out).unwrap().lines().count(),
        108,
        "18 trials × 6 planners: the four compared and the two floors"
    );
    let last = 5;
    let cov = means(&out, "roi_coverage", last);
    let f1 = means(&out, "f1", last);
    let calls = means(&out, "utility_calls", last);
    let traj = means(&out, "trajectory_m", last);
    let (g, s, r) = ("gradient", "sampling", "random");
    // GradientNBV and SamplingNBV explore the ROI and reconstruct the node about equally well…
    assert!((cov[g] - cov[s]).abs() < 5.0, "coverage {cov:?}");
    assert!((f1[g] - f1[s]).abs() < 5.0, "F1 {f1:?}");
    // …both better than Random…
    assert!(cov[g] > cov[r] && cov[s] > cov[r], "coverage {cov:?}");
    assert!(f1[g] > f1[r] && f1[s] > f1[r], "F1 {f1:?}");
    // …with ten times fewer utility calls. On the greenhouse-occlusion canopy GradientNBV's
    // path is no longer shorter than SamplingNBV's (quick subset: 0.344 vs 0.341 m; the
    // paper's 28 % shorter path does not reproduce, see the README): it stays within 10 % of
    // it and under half a metre after 5 views.
    assert_eq!(calls[g], 5.0);
    assert_eq!(calls[s], 50.0);
    assert!(traj[g] < 1.1 * traj[s] && traj[g] < 0.5, "trajectory {traj:?}");
    // ScreenedNBV explores and reconstructs as SamplingNBV does (the same 5-point tolerance as
    // above: about two standard errors on 18 trials), better than Random, with 3 calls per view.
    let c = "screened";
    assert!((cov[c] - cov[s]).abs() < 5.0 && cov[c] > cov[r], "coverage {cov:?}");
    assert!((f1[c] - f1[s]).abs() < 5.0 && f1[c] > f1[r], "F1 {f1:?}");
    assert_eq!(calls[c], 15.0);

    let report_dir = dir.join("report");
    let readme = dir.join("README.md");
    std::fs::write(
        &readme,
        "# Title\n\n<!-- nbv report: nodes begin -->\nold table\n<!-- nbv report: nodes end -->\n\nkept\n",
    )
    .unwrap();
    // `nbv report` of these results into `report_dir`, rewriting the blocks of `page`.
    let report_with_page = |page: &std::path::Path| {
        run(&[
            "report",
            out.to_str().unwrap(),
            "--out",
            report_dir.to_str().unwrap(),
            "--readme",
            page.to_str().unwrap(),
        ])
    };
    let rep = report_with_page(&readme);
    assert!(rep.status.success(), "{}", String::from_utf8_lossy(&rep.stderr));
    let md = std::fs::read_to_string(report_dir.join("nodes.md")).unwrap();
    assert!(md.contains("ROI coverage") && md.contains("GradientNBV") && md.contains("**"), "{md}");
    // The paper's Table II value sits beside ours (SamplingNBV's coverage after 5 views: 86.1).
    assert!(md.contains("(86.1)"), "{md}");
    // The planners are set beside the floors, paired, with the anytime measures; the pattern
    // moves far further than the local planners, its local twin no further than 0.1 m a view.
    assert!(md.contains("#### Against the references: `nodes`") && md.contains("Δ cov @5 vs FixedPattern"), "{md}");
    let (p, l) = ("pattern", "pattern_local");
    assert!(traj[p] > 2.0 * traj[s] && traj[l] <= 0.5 + 1e-9, "trajectory {traj:?}");
    assert_eq!(calls[p] + calls[l], 0.0);
    let csv = std::fs::read_to_string(report_dir.join("nodes.csv")).unwrap();
    assert!(csv.starts_with("experiment,planner,metric,view,mean,se,n,paper\n"), "{csv}");
    // The README's generated block is replaced, the rest of the file kept.
    let text = std::fs::read_to_string(&readme).unwrap();
    assert!(!text.contains("old table") && text.contains("kept") && text.contains("| SamplingNBV |"), "{text}");
    // The headline needs both experiments: a page with only that block is an error for the
    // node results alone, and is left as it was.
    let headline_only = dir.join("headline.md");
    let before = "<!-- nbv report: headline begin -->\nold\n<!-- nbv report: headline end -->\n";
    std::fs::write(&headline_only, before).unwrap();
    let rep = report_with_page(&headline_only);
    assert!(!rep.status.success());
    assert!(String::from_utf8_lossy(&rep.stderr).contains("has no generated block for these results"));
    assert_eq!(std::fs::read_to_string(&headline_only).unwrap(), before);
    for figure in ["roi_coverage", "f1", "recall", "sigma", "trajectory_m", "coverage_vs_path", "trajectories"] {
        let svg = std::fs::read_to_string(report_dir.join(format!("nodes-{figure}.svg"))).unwrap();
        let doc = roxmltree::Document::parse(&svg).unwrap_or_else(|e| panic!("nodes-{figure}.svg is not XML: {e}"));
        let texts: Vec<String> = doc
            .descendants()
            .filter(|n| n.has_tag_name("text"))
            .filter_map(|n| n.text())
            .map(|t| t.trim().to_string())
            .collect();
        // Real text in mixed case: the axis label and the planners' names in the legend.
        let axis = match figure {
            "trajectories" => "x (m)",
            "coverage_vs_path" => "Camera path so far (m)",
            _ => "Views",
        };
        assert!(texts.iter().any(|t| t == axis), "{figure}: no axis label {axis:?} in {texts:?}");
        assert!(texts.iter().any(|t| t == "SamplingNBV"), "{figure}: no legend in {texts:?}");
        let bytes = std::fs::read(report_dir.join(format!("nodes-{figure}.png"))).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "nodes-{figure}.png is a PNG");
    }
}

/// The per-view records of every trial in a results file, by trial index.
fn views_by_trial(path: &std::path::Path) -> std::collections::BTreeMap<u64, serde_json::Value> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .map(|t| (t["trial"].as_u64().unwrap(), t["views"].clone()))
        .collect()
}

#[test]
fn screened_planner_spends_three_calls_per_view_and_repeats_per_seed() {
    let dir = scratch_dir("exp-screened");
    // Shard 1/m of the 18 trials (trials 0, m, 2m, …): a third (0, 3, …, 15) where a mean over
    // trials is compared, a ninth (0 and 9, one per job on two cores) where trials are compared
    // one by one, so the test costs 18 trials rather than 90 (the quick node experiment runs
    // ScreenedNBV on all 18).
    let shard = |name: &str, m: u64, jobs: &str, seed: &str, params: &str| {
        let out = dir.join(name);
        let args = ["experiment", "nodes", "--quick", "--planners", "screened", "--jobs", jobs, "--seed", seed];
        let part = format!("1/{m}");
        let flags = ["--shard", &part, "--planner-params", params, "--out", out.to_str().unwrap()];
        let r = run(&[&args[..], &flags[..]].concat());
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
        let trials = views_by_trial(&out);
        assert_eq!(trials.keys().copied().collect::<Vec<u64>>(), (0..18).step_by(m as usize).collect::<Vec<u64>>());
        trials
    };
    let one_core = shard("a.jsonl", 3, "1", "0", "{}");
    // The trials of the ninth, as the one-core run has them.
    let one_core_ninth: std::collections::BTreeMap<u64, serde_json::Value> =
        one_core.iter().filter(|(t, _)| *t % 9 == 0).map(|(t, v)| (*t, v.clone())).collect();
    assert_eq!(one_core_ninth.len(), 2);
    for (trial, views) in &one_core {
        for (k, v) in views.as_array().unwrap().iter().enumerate() {
            // One gradient and two value-only evaluations per planned view, never more.
            assert_eq!(v["utility_calls"].as_u64().unwrap(), 3 * k as u64, "trial {trial} view {k}");
        }
    }
    // Same seed, same numbers, on one core or two; another seed, other numbers.
    assert_eq!(shard("b.jsonl", 9, "2", "0", "{}"), one_core_ninth, "seed 0 on two cores");
    assert_ne!(shard("c.jsonl", 9, "2", "1", "{}"), one_core_ninth, "seed 1");
    // The quadratic model costs no call and shortens the path: the learned trust length keeps
    // candidates off the sampling ball's edge (on this third 0.30 m against 0.39 m; on each
    // third 0.70–0.76 of the path without it).
    let curved = shard("d.jsonl", 3, "2", "0", r#"{"curvature_model": true}"#);
    let path = |trials: &std::collections::BTreeMap<u64, serde_json::Value>| {
        trials.values().map(|v| v.as_array().unwrap().last().unwrap()["trajectory_m"].as_f64().unwrap()).sum::<f64>()
            / trials.len() as f64
    };
    for (trial, views) in &curved {
        for (k, v) in views.as_array().unwrap().iter().enumerate() {
            assert_eq!(v["utility_calls"].as_u64().unwrap(), 3 * k as u64, "curvature model, trial {trial} view {k}");
        }
    }
    assert!(path(&curved) < 0.9 * path(&one_core), "{} m vs {} m", path(&curved), path(&one_core));
    // The other screening options cost no call either; the line search's shortened step is not
    // evaluated.
    let options = r#"{"rank_by_slope": true, "occlusion_screen": true, "range_model": true, "line_search": true}"#;
    for (trial, views) in &shard("e.jsonl", 9, "2", "0", options) {
        for (k, v) in views.as_array().unwrap().iter().enumerate() {
            assert_eq!(v["utility_calls"].as_u64().unwrap(), 3 * k as u64, "{options}, trial {trial} view {k}");
        }
    }
    // `nbv ablation` keeps each set of parameters as its own row, named by what it changed.
    let files = ["a.jsonl", "d.jsonl", "e.jsonl"].map(|f| dir.join(f).to_str().unwrap().to_string());
    let rep = dir.join("ablation");
    let mut args = vec!["ablation"];
    args.extend(files.iter().map(String::as_str));
    args.extend(["--out", rep.to_str().unwrap()]);
    let r = run(&args);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let md = std::fs::read_to_string(rep.join("ablation.md")).unwrap();
    let rows: Vec<&str> = md.lines().filter(|l| l.starts_with("| ScreenedNBV")).collect();
    assert_eq!(rows.len(), 3, "{md}");
    assert!(rows[0].starts_with("| ScreenedNBV |") && rows[1].contains("`curvature_model: true`"), "{md}");
    assert!(rows[2].contains("line_search: true") && rows[2].contains("rank_by_slope: true"), "{md}");
    let svg = std::fs::read_to_string(rep.join("nodes-tradeoff.svg")).unwrap();
    assert!(svg.contains("Trajectory distance after the last view (m)"), "no axis label in the trade-off figure");
}

#[test]
fn quick_occlusion_experiment_explores_the_occluded_side() {
    let dir = scratch_dir("exp-occlusion");
    let out = dir.join("occlusion.jsonl");
    let run_out = run(&["experiment", "occlusion", "--quick", "--out", out.to_str().unwrap()]);
    assert!(run_out.status.success(), "{}", String::from_utf8_lossy(&run_out.stderr));
    let start = means(&out, "roi_coverage", 0);
    let cov = means(&out, "roi_coverage", 10);
    let calls = means(&out, "utility_calls", 10);
    let (g, s, r) = ("gradient", "sampling", "random");
    assert!(cov[g] > start[g] + 30.0 && cov[s] > start[s] + 30.0, "{start:?} → {cov:?}");
    assert!((cov[g] - cov[s]).abs() < 10.0, "{cov:?}");
    assert!(cov[g] > cov[r] + 10.0 && cov[s] > cov[r] + 10.0, "{cov:?}");
    assert_eq!(calls[g] * 10.0, calls[s]);
}

/// The "**all**" row's view-0 ROI coverage (%) of `nbv scenes occlusion --quick` with `extra`.
fn start_coverage(extra: &[&str]) -> f64 {
    let mut args = vec!["scenes", "occlusion", "--quick"];
    args.extend_from_slice(extra);
    let out = run(&args);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let table = String::from_utf8_lossy(&out.stdout).into_owned();
    let all = table.lines().find(|l| l.starts_with("| **all**")).unwrap_or_else(|| panic!("{table}"));
    all.split('|').nth(3).unwrap().trim().parse().unwrap()
}

#[test]
fn a_target_that_fills_the_roi_hides_it_at_view_0() {
    // The default 3 cm sphere: the box hides half, the free space in front of the other half is
    // seen. A 7 cm sphere holds 83 % of the 6 cm ROI, so view 0 falls to the paper's 7–13 %.
    let default = start_coverage(&[]);
    let filled = start_coverage(&["--target-radius-m", "0.035"]);
    assert!((35.0..55.0).contains(&default), "{default}");
    assert!((7.0..13.0).contains(&filled), "{filled}");
    let out = run(&["scenes", "occlusion", "--quick", "--target-radius-m", "0.09"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--target-radius-m"));
}

#[test]
fn sweeps_resume_and_shard_without_losing_or_repeating_trials() {
    let dir = scratch_dir("exp-shards");
    let a = dir.join("a.jsonl");
    let b = dir.join("b.jsonl");
    let base = ["experiment", "occlusion", "--quick", "--planners", "random"];
    let with = |extra: &[&str]| {
        let mut v: Vec<&str> = base.to_vec();
        v.extend_from_slice(extra);
        let out = run(&v);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stderr).to_string()
    };
    with(&["--shard", "1/2", "--out", a.to_str().unwrap()]);
    with(&["--shard", "2/2", "--out", b.to_str().unwrap()]);
    let lines = |p: &std::path::Path| std::fs::read_to_string(p).unwrap().lines().map(String::from).collect::<Vec<_>>();
    assert_eq!(lines(&a).len() + lines(&b).len(), 4);
    // Resuming a shard that is complete runs nothing and keeps the file as it was.
    let before = lines(&a);
    let msg = with(&["--shard", "1/2", "--out", a.to_str().unwrap()]);
    assert!(msg.contains("0 to run"), "{msg}");
    assert_eq!(lines(&a), before);
    // An interrupted file (a torn last line) resumes with the missing trials only.
    let full = dir.join("full.jsonl");
    let mut text = lines(&a).join("\n");
    text.push_str("\n{\"experiment\": \"occlu");
    std::fs::write(&full, text).unwrap();
    let msg = with(&["--out", full.to_str().unwrap()]);
    assert!(msg.contains("2 to run"), "{msg}");
    let readable = lines(&full).iter().filter(|l| serde_json::from_str::<serde_json::Value>(l).is_ok()).count();
    assert_eq!(readable, 4, "every trial once, the torn line left aside");
    // Merging the shards gives the same numbers as the single file: every table cell and CSV
    // row, not only the trial count.
    let report = |files: &[&std::path::Path], name: &str| {
        let rep_dir = dir.join(name);
        let mut args = vec!["report"];
        args.extend(files.iter().map(|f| f.to_str().unwrap()));
        args.extend(["--out", rep_dir.to_str().unwrap()]);
        let out = run(&args);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let read = |f: &str| std::fs::read_to_string(rep_dir.join(f)).unwrap();
        (read("occlusion.md"), read("occlusion.csv"))
    };
    let (merged_md, merged_csv) = report(&[&a, &b], "rep-merged");
    let (single_md, single_csv) = report(&[&full], "rep-single");
    assert!(merged_md.contains("Random 4"), "{merged_md}");
    assert!(merged_csv.lines().count() > 10, "{merged_csv}");
    assert_eq!(merged_csv, single_csv, "the CSV of the merged shards and of the single file");
    assert_eq!(merged_md, single_md, "the tables of the merged shards and of the single file");
}

#[test]
fn a_results_line_replays_bit_for_bit() {
    // A sweep runs each trial on one core; `nbv run` uses every core. Both must give the same
    // numbers, and `--config` must read the recorded configuration back exactly.
    let dir = scratch_dir("exp-replay");
    let results = dir.join("r.jsonl");
    let out = run(&[
        "experiment",
        "occlusion",
        "--quick",
        "--planners",
        "gradient",
        "--shard",
        "1/4",
        "--out",
        results.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = std::fs::read_to_string(&results).unwrap();
    let line: serde_json::Value = serde_json::from_str(text.lines().next().unwrap()).unwrap();
    let line_path = dir.join("line.json");
    std::fs::write(&line_path, serde_json::to_string(&line).unwrap()).unwrap();
    let metrics_path = dir.join("m.json");
    let out = run(&[
        "run",
        "--config",
        line_path.to_str().unwrap(),
        "--no-record",
        "--metrics",
        metrics_path.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let replayed = metrics(&metrics_path);
    let (a, b) = (line["views"].as_array().unwrap(), replayed["views"].as_array().unwrap());
    assert_eq!(a.len(), b.len());
    assert!(a[a.len() - 1]["utility_calls"].as_f64().unwrap() > 0.0);
    for (k, (x, y)) in a.iter().zip(b).enumerate() {
        assert_eq!(x, y, "view {k} differs");
    }
    // A line as versions before the typed planner wrote it (`"planner": "gradient"` with its
    // parameters in `planner_params`) still replays, and `nbv report` still reads it.
    let mut legacy = line.clone();
    let (name, params) =
        legacy["config"]["planner"].as_object().unwrap().iter().next().map(|(k, v)| (k.clone(), v.clone())).unwrap();
    legacy["config"]["planner"] = name.into();
    legacy["config"]["planner_params"] = params;
    let legacy_path = dir.join("legacy.jsonl");
    std::fs::write(&legacy_path, serde_json::to_string(&legacy).unwrap() + "\n").unwrap();
    let legacy_metrics = dir.join("legacy-m.json");
    let out = run(&[
        "run",
        "--config",
        legacy_path.to_str().unwrap(),
        "--no-record",
        "--metrics",
        legacy_metrics.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(metrics(&legacy_metrics)["views"], line["views"], "the legacy line replays bit for bit");
    let out = run(&["report", legacy_path.to_str().unwrap(), "--out", dir.join("report").to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(!String::from_utf8_lossy(&out.stderr).contains("unreadable"), "{}", String::from_utf8_lossy(&out.stderr));
}

/// `nbv scenes --gallery` draws one captioned tile per scene group: the occlusion scene's four
/// sides in one row of the camera's image binned by 4 (240 × 135) under a caption strip.
#[test]
fn the_scene_gallery_has_a_tile_per_scene() {
    let dir = scratch_dir("gallery");
    let path = dir.join("occlusion.png");
    let out = run(&["scenes", "occlusion", "--quick", "--gallery", path.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    let (w, h) =
        (u32::from_be_bytes(bytes[16..20].try_into().unwrap()), u32::from_be_bytes(bytes[20..24].try_into().unwrap()));
    assert_eq!((w, h), (4 * 240, 135 + 24));
}
