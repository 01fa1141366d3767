//! `nbv scan`: one whole-plant scan, its summary, its recording and its report file.

use anyhow::{Context, Result};

use crate::options::ScanArgs;
use crate::planners::{PlannerRegistry, PlannerRegistryExt};
use crate::trial::scan::{peak_rss_bytes, run_scan, summary, ScanRunOptions};
use crate::trial::{self, RecordTarget};
use crate::Finished;

/// Runs `nbv scan` with a local planner of `registry` and prints its summary.
pub fn run(registry: &PlannerRegistry, args: ScanArgs) -> Result<Finished> {
    let (config, settings) = args.config(registry)?;
    let local = (!args.sweep_only).then(|| registry.default_choice(&config.planner.name));
    let record = if args.no_record {
        RecordTarget::None
    } else {
        let name = format!(
            "scan-{}-{}-seed{}.rrd",
            config.scene.short_name(),
            local.as_ref().map_or("sweep", |p| p.name()),
            config.seed
        );
        RecordTarget::File(args.record.clone().unwrap_or_else(|| std::path::Path::new("recordings").join(name)))
    };
    if let Some(path) = &args.out {
        crate::files::check_writable(path)?;
    }
    let stop = trial::stop_on_ctrl_c("stopping after this view (Ctrl-C again to abort)…");
    let options = ScanRunOptions {
        record: record.clone(),
        log_images: !args.no_images,
        profile: args.profile,
        single_threaded: args.profile,
    };
    let (outcome, profile) = run_scan(config, settings, local, &options, stop)?;
    println!("{}", summary(&outcome));
    if let Some(profile) = &profile {
        let set_up = std::time::Duration::from_secs_f64(outcome.set_up_s);
        println!("{}", crate::report::table::stage_profile_table(set_up, profile, outcome.report.views.len()));
    }
    for w in &outcome.warnings {
        eprintln!("warning: {w}");
    }
    if let Some(rss) = peak_rss_bytes() {
        println!("peak RSS {:.0} MB", rss as f64 / 1e6);
    }
    if let Some(path) = &args.out {
        let json = serde_json::to_string_pretty(&outcome).context("serialising the scan report")?;
        std::fs::write(path, json).with_context(|| format!("cannot write {}", path.display()))?;
        println!("report: {}", path.display());
    }
    if let RecordTarget::File(p) = &record {
        println!("recording: {}  (open with: rerun {})", p.display(), p.display());
    }
    Ok(if outcome.completed { Finished::Completed } else { Finished::Interrupted })
}
