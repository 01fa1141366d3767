//! `nbv run`: one trial, its per-view table, its recording and its metrics file.

use anyhow::{Context, Result};

use crate::error::invalid_input;
use crate::files::{check_writable, read_config};
use crate::options::{RunArgs, SceneKind};
use crate::planners::PlannerRegistry;
use crate::report::table;
use crate::tools::compare;
use crate::trial::{self, RecordTarget, RunOptions};
use crate::Finished;

/// Runs one trial and reports it.
pub fn run(registry: &PlannerRegistry, args: RunArgs) -> Result<Finished> {
    let config = match &args.config {
        Some(path) => read_config(registry, path)?,
        None => {
            if args.trial.plant_mesh.is_some() && args.trial.scene != SceneKind::Plant {
                return Err(invalid_input("--plant-mesh needs --scene plant"));
            }
            args.config(registry)?
        }
    };
    let record = if args.no_record {
        RecordTarget::None
    } else if let Some(addr) = &args.connect {
        RecordTarget::Connect(addr.clone())
    } else {
        RecordTarget::File(args.record.clone().unwrap_or_else(|| trial::default_record_path(&config)))
    };
    if let Some(path) = &args.metrics {
        check_writable(path)?;
    }
    // A first Ctrl-C ends the trial after the current view, keeping the recording readable.
    let stop = trial::stop_on_ctrl_c("stopping after this view (Ctrl-C again to abort)…");
    let options = RunOptions {
        record: record.clone(),
        log_images: !args.no_images,
        with_logging: true,
        single_threaded: args.profile,
    };
    let started = std::time::Instant::now();
    let (result, profile) = if args.profile {
        let (result, set_up, profile) = trial::run_profiled(registry, config, &options, stop)?;
        (result, Some((set_up, profile)))
    } else {
        (trial::prepare_with(registry, config, &options, stop)?.run()?, None)
    };
    let elapsed = started.elapsed();
    println!("{}", table::per_view_table(&result));
    if let Some((set_up, profile)) = &profile {
        println!("{}", table::stage_profile_table(*set_up, profile, result.views.len()));
    }
    for w in &result.warnings {
        eprintln!("warning: {w}");
    }
    if let Some(path) = &args.metrics {
        let json = serde_json::to_string_pretty(&result).context("serialising metrics")?;
        std::fs::write(path, json).with_context(|| format!("cannot write metrics to {}", path.display()))?;
        println!("metrics: {}", path.display());
    }
    match &record {
        RecordTarget::File(p) => println!("recording: {}  (open with: rerun {})", p.display(), p.display()),
        RecordTarget::Connect(a) => println!("streamed to the Rerun viewer at {a}"),
        RecordTarget::None => {}
    }
    if let (Some(first), Some(last)) = (result.views.first(), result.views.last()) {
        let found = result
            .views
            .iter()
            .find(|v| v.target_detected)
            .map_or("never".to_string(), |v| format!("at view {}", v.view));
        println!(
            "{} views in {:.2} s{}: ROI coverage {:.1} → {:.1} %, F1 {:.1} → {:.1} %, target detected {found}, camera path {:.2} m, {} utility calls",
            result.views.len(),
            elapsed.as_secs_f64(),
            if result.completed { "" } else { " (stopped early)" },
            first.roi_coverage,
            last.roi_coverage,
            first.f1,
            last.f1,
            last.trajectory_m,
            last.utility_calls
        );
    }
    match &args.config {
        Some(path) => println!("compare the planners on this trial: nbv compare --config {}", path.display()),
        None => println!("compare the planners on this trial: {}", compare::command_for(&args.trial)),
    }
    Ok(if result.completed { Finished::Completed } else { Finished::Interrupted })
}
