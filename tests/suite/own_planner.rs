//! End-to-end: a planner written outside the app, through `nbv experiment` and `nbv report`.
//!
//! The planner is the code of docs/planners.md's "Write your own planner", word for word
//! (`tests/suite/docs.rs` checks it), and the app runs it the way a crate that uses the app as a
//! library would: `nbv_app::cli::run_with`, given the app's planners and this one.

use crate::common;

// docs/planners.md, "Write your own planner": begin
use bevy::prelude::*;
use nalgebra::Vector3;
use nbv_core::camera::Viewpoint;
use nbv_sim::planner::{planning_needed, PlannerOutput};
use nbv_sim::registry::{NoParams, Planner};
use nbv_sim::{CurrentView, NbvSet, PlannerSystems};

pub struct SlidePlanner;

impl Plugin for SlidePlanner {
    fn build(&self, app: &mut App) {
        app.add_systems(Update, slide.in_set(NbvSet::Plan).in_set(PlannerSystems).run_if(planning_needed));
    }
}

/// Slide the camera 2 cm along +y every view, still looking at the same point.
fn slide(view: Single<&CurrentView>, mut out: ResMut<PlannerOutput>) {
    let v = view.view;
    out.proposal = Some(Viewpoint::new(v.camera_m + Vector3::new(0.0, 0.02, 0.0), v.target_m));
}

/// The planner as the app registers it: `"planner": "slide"`, `--planner slide`.
pub struct Slide;

impl Planner for Slide {
    const NAME: &'static str = "slide";
    const DISPLAY_NAME: &'static str = "Slide";
    const SUMMARY: &'static str = "Slide: 2 cm along +y per view, no utility call";
    const SEED_TAG: Option<u64> = None; // draws nothing random
    type Params = NoParams;
    type Plugin = SlidePlanner;

    fn plugin(_: NoParams) -> SlidePlanner {
        SlidePlanner
    }
}
// docs/planners.md, "Write your own planner": end

fn planners() -> nbv_lab::planners::PlannerRegistry {
    nbv_lab::planners::builtin().with::<Slide>()
}

fn nbv(args: &[&str]) -> nbv_lab::Finished {
    let line = std::iter::once("nbv").chain(args.iter().copied());
    nbv_app::cli::run_with(planners(), line).unwrap_or_else(|e| panic!("nbv {args:?}: {e:#}"))
}

#[test]
fn a_planner_from_outside_the_app_runs_through_the_experiment_and_the_report() {
    let dir = common::scratch_dir("own_planner");
    let results = dir.join("nodes-quick.jsonl");
    let report = dir.join("report");
    let (results_arg, report_arg) = (results.to_str().unwrap(), report.to_str().unwrap());
    let finished =
        nbv(&["experiment", "nodes", "--quick", "--planners", "slide,random", "--jobs", "2", "--out", results_arg]);
    assert_eq!(finished, nbv_lab::Finished::Completed);
    let lines: Vec<serde_json::Value> =
        std::fs::read_to_string(&results).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let slide: Vec<&serde_json::Value> = lines.iter().filter(|l| l["planner"] == "slide").collect();
    assert_eq!((slide.len(), lines.len()), (18, 36), "every quick trial, for each planner");
    for line in &slide {
        // Each view 2 cm along +y of the one before, unless the arm refused the move.
        let views = line["views"].as_array().unwrap();
        let y: Vec<f64> = views.iter().map(|v| v["camera_m"][1].as_f64().unwrap()).collect();
        for pair in y.windows(2) {
            let step = pair[1] - pair[0];
            assert!((step - 0.02).abs() < 1e-9 || step.abs() < 1e-12, "camera y per view: {y:?}");
        }
    }
    assert_eq!(nbv(&["report", results_arg, "--out", report_arg]), nbv_lab::Finished::Completed);
    // The report names it as its crate does, and draws it in its registry colour.
    let table = std::fs::read_to_string(report.join("nodes.md")).unwrap();
    assert!(table.lines().any(|l| l.starts_with("| Slide ")), "{table}");
    use nbv_app::report::palette::PlannerColours;
    let colour = planners().colour("slide");
    let hex = format!("#{:02X}{:02X}{:02X}", colour.0, colour.1, colour.2);
    assert_ne!(colour, planners().colour("random"));
    let figures: Vec<std::path::PathBuf> = std::fs::read_dir(&report)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "svg"))
        .collect();
    assert!(!figures.is_empty());
    for svg in &figures {
        let text = std::fs::read_to_string(svg).unwrap();
        assert!(
            text.contains("Slide") && text.to_ascii_uppercase().contains(&hex),
            "{} has no Slide in {hex}",
            svg.display()
        );
    }
    // Each command reads the registry it is given, in the same process: without Slide, the
    // same results name it as they write it.
    let plain = dir.join("report-builtin");
    let line = ["nbv", "report", results_arg, "--out", plain.to_str().unwrap()];
    assert_eq!(nbv_app::cli::run_with(nbv_lab::planners::builtin(), line).unwrap(), nbv_lab::Finished::Completed);
    let table = std::fs::read_to_string(plain.join("nodes.md")).unwrap();
    assert!(table.lines().any(|l| l.starts_with("| slide ")), "{table}");
}
