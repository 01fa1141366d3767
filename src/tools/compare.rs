//! `nbv compare`: several planners on one and the same trial, side by side.
//!
//! Every planner runs the trial its options (or `--config`) describe, with its default
//! parameters and nothing recorded; the table gives what `nbv run` reports at its last view.
//! One trial shows how the planners behave, not which is better: the experiments measure that.

use std::path::PathBuf;
use std::sync::atomic::Ordering;

use anyhow::Result;
use clap::Args;

use nbv_sim::TrialResult;

use crate::options::TrialArgs;
use crate::planners::{PlannerRegistry, PlannerRegistryExt};
use crate::trial::{self, RecordTarget, RunOptions};
use crate::Finished;

/// Options of `nbv compare`.
#[derive(Args, Debug, Clone)]
pub struct CompareArgs {
    #[command(flatten)]
    trial: TrialArgs,
    /// The planners to run, comma-separated, in the table's order.
    // Its values and default are the registry's (`crate::cli::command_with`).
    #[arg(long, value_delimiter = ',')]
    planners: Vec<String>,
    /// Compare on the trial of this JSON file (a `--metrics` file, a results line or a bare
    /// configuration) instead of the options above; each planner replaces the file's.
    #[arg(long, value_name = "PATH.json")]
    config: Option<PathBuf>,
    /// Also write the table between the `<!-- nbv report: compare begin/end -->` markers of
    /// this Markdown file (the README's first-run table).
    #[arg(long, value_name = "PATH.md")]
    readme: Option<PathBuf>,
}

/// Runs `nbv compare` with `registry`'s planners.
pub fn run(registry: &PlannerRegistry, args: CompareArgs) -> Result<Finished> {
    // Each run replaces the base trial's planner.
    let base = match &args.config {
        Some(path) => crate::files::read_config(registry, path)?,
        None => args.trial.config(registry.default_spec(&args.planners[0])),
    };
    let stop = trial::stop_on_ctrl_c("stopping after this trial (Ctrl-C again to abort)…");
    let mut rows = Vec::new();
    for (i, planner) in args.planners.iter().enumerate() {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        let mut config = base.clone();
        config.planner = registry.default_spec(planner);
        let options =
            RunOptions { record: RecordTarget::None, log_images: false, with_logging: i == 0, single_threaded: false };
        eprintln!("[{}/{}] {} …", i + 1, args.planners.len(), registry.display_name(planner));
        let started = std::time::Instant::now();
        let result = trial::prepare_with(registry, config, &options, stop.clone())?.run()?;
        rows.push((result, started.elapsed().as_secs_f64()));
    }
    let table = comparison_table(registry, &rows);
    println!("{table}");
    println!("One trial: `nbv experiment nodes` compares the planners over 288 trials, with standard errors.");
    if let Some(path) = &args.readme {
        crate::report::rewrite_readme_block(path, "compare", &format!("```text\n{table}```\n"))?;
    }
    Ok(if rows.len() == args.planners.len() { Finished::Completed } else { Finished::Interrupted })
}

/// The table: one row per planner, first and last view.
fn comparison_table(registry: &PlannerRegistry, rows: &[(TrialResult, f64)]) -> String {
    let mut out = String::new();
    if let Some((first, _)) = rows.first() {
        let t = &first.trial;
        out.push_str(&format!(
            "{} · seed {} · {} views after view 0 · camera {}\n",
            t.scene.short_name(),
            t.seed,
            t.views,
            if t.robot.enabled { "on the arm" } else { "free" }
        ));
    }
    // The planner column is as wide as its longest name (at least 12).
    let name_w =
        rows.iter().map(|(r, _)| registry.display_name(&r.trial.planner.name).chars().count()).fold(12, usize::max);
    out.push_str(&format!(
        "{:<name_w$}  coverage %      F1 %           target found  path_m  calls  wall_s\n",
        "planner"
    ));
    for (result, seconds) in rows {
        let (Some(first), Some(last)) = (result.views.first(), result.views.last()) else { continue };
        let found = match result.views.iter().find(|v| v.target_detected) {
            Some(v) if v.view == 0 => "in view 0".to_string(),
            Some(v) => format!("at view {}", v.view),
            None => "never".to_string(),
        };
        out.push_str(&format!(
            "{:<name_w$}  {:>5.1} → {:>5.1}   {:>5.1} → {:>5.1}   {:>12}  {:>6.2}  {:>5}  {:>6.1}{}\n",
            registry.display_name(&result.trial.planner.name),
            first.roi_coverage,
            last.roi_coverage,
            first.f1,
            last.f1,
            found,
            last.trajectory_m,
            last.utility_calls,
            seconds,
            if result.completed { "" } else { "  (stopped early)" }
        ));
    }
    out
}

/// A choice as the command line writes it.
fn value_name(choice: impl clap::ValueEnum) -> String {
    choice.to_possible_value().expect("no choice is hidden").get_name().to_owned()
}

/// The `nbv compare` command that runs the planners on the trial these options describe.
pub fn command_for(args: &TrialArgs) -> String {
    let defaults = crate::options::RunArgs::default().trial;
    let mut words = vec!["nbv".to_string(), "compare".to_string()];
    let mut push = |flag: &str, value: Option<String>| {
        words.push(format!("--{flag}"));
        words.extend(value);
    };
    match args.scene {
        crate::options::SceneKind::Plant => match &args.plant_mesh {
            Some(path) => {
                push("plant-mesh", Some(path.display().to_string()));
                if args.mesh.mesh_units != defaults.mesh.mesh_units {
                    push("mesh-units", Some(value_name(args.mesh.mesh_units)));
                }
                if args.mesh.mesh_up != defaults.mesh.mesh_up {
                    push("mesh-up", Some(value_name(args.mesh.mesh_up)));
                }
            }
            None => push("plant", Some(args.plant.to_string())),
        },
        crate::options::SceneKind::Occlusion => {
            push("scene", Some("occlusion".into()));
            push("occluder", Some(args.occluder.map_or("none", <&str>::from).to_owned()));
            if args.target_radius_m != defaults.target_radius_m {
                push("target-radius-m", Some(args.target_radius_m.to_string()));
            }
        }
    }
    if args.scene == crate::options::SceneKind::Plant {
        push("target-node", Some(args.target_node.to_string()));
    }
    push("seed", Some(args.seed.to_string()));
    push("views", Some(args.views.to_string()));
    if args.free_camera {
        push("free-camera", None);
    }
    if let Some(urdf) = &args.urdf {
        push("urdf", Some(urdf.display().to_string()));
    }
    if args.leaves_are_obstacles {
        push("leaves-are-obstacles", None);
    }
    if args.fidelity != defaults.fidelity {
        push("fidelity", Some(args.fidelity.name().into()));
    }
    words.join(" ")
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Parser)]
    struct Parsed {
        #[command(flatten)]
        args: CompareArgs,
    }

    #[test]
    fn the_suggested_command_describes_the_same_trial() {
        for argv in [
            vec!["nbv"],
            vec!["nbv", "--plant", "stage7", "--target-node", "top", "--seed", "3", "--views", "2", "--free-camera"],
            vec!["nbv", "--scene", "occlusion", "--occluder", "bottom", "--target-radius-m", "0.02"],
            vec!["nbv", "--fidelity", "learning", "--seed", "2"],
            vec!["nbv", "--plant-mesh", "p.obj", "--mesh-units", "mm", "--mesh-up", "y", "--target-node", "2"],
        ] {
            let given = Parsed::parse_from(&argv).args.trial;
            let command = command_for(&given);
            let words: Vec<&str> = std::iter::once("nbv").chain(command.split(' ').skip(2)).collect();
            let again = Parsed::parse_from(&words).args.trial;
            let planner = crate::planners::builtin().default_spec("random");
            assert_eq!(
                serde_json::to_value(again.config(planner.clone())).unwrap(),
                serde_json::to_value(given.config(planner)).unwrap(),
                "{argv:?} → {command}"
            );
        }
    }
}
