//! The `nbv` command line: its subcommands and the dispatch to each. The leaf of the app: no
//! other module imports it; the options several commands share are in [`crate::options`].

mod experiment;
mod run;
mod scan;

use anyhow::Result;
use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};

use crate::options::{ExperimentArgs, RunArgs, ScanArgs};
use crate::planners::{self, PlannerRegistry, PlannerRegistryExt};
use crate::report::{self, ablation};
use crate::tools::{bench, compare, diagnose, plant, scenes};
use crate::Finished;
use nbv_sim::registry::Reference;

/// Headless simulation of a robot arm with an RGB-D camera planning viewpoints to see occluded
/// tomato-plant nodes (GradientNBV, ICRA 2024). With no subcommand, runs `nbv run` with its
/// defaults: preset stage2, its middle node (hidden from view 0), 5 views, the ScreenedNBV
/// planner, recorded to recordings/stage2-screened-seed0.rrd.
#[derive(Parser, Debug)]
#[command(name = "nbv", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run one trial, print its per-view table and record it to Rerun.
    Run(RunArgs),
    /// Run several planners (by default those the experiments run) on one and the same
    /// trial and print them side by side; records nothing.
    Compare(compare::CompareArgs),
    /// Measure fusion, utility + gradient and rendering on this machine as one JSON line, or
    /// (--trials) where whole trials spend their time, per pipeline stage.
    Bench(bench::BenchArgs),
    /// Run the paper's occlusion (Table I) or node (Table II) experiment as a resumable batch.
    Experiment(ExperimentArgs),
    /// Merge results files into tables (Markdown, CSV) and PNG plots.
    Report(report::ReportArgs),
    /// One row per planner variant (planner + the parameters it ran with) of both experiments,
    /// beside SamplingNBV on the same trials, and the coverage-against-path figure.
    Ablation(ablation::AblationArgs),
    /// Plant presets as files: `nbv plant export --plant stage4 --out plant.glb`.
    Plant(plant::PlantArgs),
    /// How well the ray sum I_s and the voxel gain G (both visit models) rank local candidates
    /// by what they really gain (ROI coverage, target visibility) on copies of the map; counted
    /// in no results.
    Diagnose(diagnose::DiagnoseArgs),
    /// Scan a whole plant: a global sweep finds the nodes, then a local planner takes
    /// next-best views of each tracked node in turn, on the same map; prints every node found
    /// or missed against the plant's truth and records the scan.
    Scan(ScanArgs),
    /// Measure how hard an experiment's scenes are at view 0 (ROI coverage, targets hidden),
    /// per plant preset or occluder side, as a Markdown table.
    Scenes(scenes::ScenesArgs),
}

/// The options that name one registered planner, by subcommand: their values are the
/// registry's names.
const PLANNER_OPTIONS: [(&str, &str, Reference); 3] = [
    ("run", "planner", Reference::CommandDefault),
    ("diagnose", "planner", Reference::Diagnosed),
    ("scan", "local_planner", Reference::CommandDefault),
];

/// The options that name several registered planners, by subcommand: their values are the
/// registry's names, and they default to those that run by default.
const PLANNER_LIST_OPTIONS: [(&str, &str); 2] = [("experiment", "planners"), ("compare", "planners")];

/// The command line's definition with `registry`'s planners: the values (and their `--help`)
/// of the options that name planners, the default planner lists, and each planner's own `nbv
/// run` options ([`nbv_sim::registry::Planner::flags`]).
pub fn command_with(registry: &PlannerRegistry) -> clap::Command {
    // Each subcommand is changed in place, so `--help` keeps their order.
    Cli::command().mut_subcommands(|mut sub| {
        let name = sub.get_name().to_owned();
        for (_, id, role) in PLANNER_OPTIONS.iter().filter(|(s, ..)| *s == name) {
            sub = sub.mut_arg(id, |a| {
                let a = a.value_parser(registry.name_parser());
                match registry.reference(*role) {
                    Some(p) => a.default_value(p.name),
                    None => a,
                }
            });
        }
        for (_, id) in PLANNER_LIST_OPTIONS.iter().filter(|(s, _)| *s == name) {
            sub = sub.mut_arg(id, |a| {
                a.value_parser(registry.name_parser()).default_value(registry.runs_by_default().join(","))
            });
        }
        if name == "run" {
            // A planner's options are shorthands for its parameters, so they conflict with
            // `--planner-params` and `--config`.
            let flags = registry.flag_ids();
            sub = flags.into_iter().fold(registry.add_flags(sub), |sub, id| {
                sub.mut_arg(id, |a| a.conflicts_with_all(["planner_params", "config"]))
            });
        }
        sub
    })
}

/// The command line's definition with the app's own planners, for the generated CLI reference
/// and the docs' tests.
pub fn command() -> clap::Command {
    command_with(&planners::builtin())
}

/// Parses `args` (the program's name first) as an `nbv` command line of `registry`'s planners:
/// `nbv run`'s planner options are read into the spec of the planner `--planner` names, and
/// another planner's are an error.
fn parse_from<I, T>(registry: &PlannerRegistry, args: I) -> std::result::Result<Cli, clap::Error>
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    let mut command = command_with(registry);
    let matches = command.try_get_matches_from_mut(args)?;
    let mut cli = Cli::from_arg_matches(&matches).map_err(|e| e.format(&mut command))?;
    if let (Some(Command::Run(run)), Some(("run", run_matches))) = (&mut cli.command, matches.subcommand()) {
        run.planner_flags = registry
            .spec_from_flags(run.planner.as_deref().unwrap_or_default(), run_matches)
            .map_err(|e| command.error(clap::error::ErrorKind::ArgumentConflict, e))?;
    }
    Ok(cli)
}

/// Checks that `args` (the program's name first) parse as an `nbv` command line, without
/// running anything.
pub fn check_args<I, T>(args: I) -> std::result::Result<(), clap::Error>
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    parse_from(&planners::builtin(), args).map(|_| ())
}

/// The CLI reference (docs/cli.md): every command's and subcommand's `--help` text, in order.
pub fn reference_markdown() -> String {
    use std::fmt::Write as _;
    fn walk(cmd: &mut clap::Command, path: &str, out: &mut String) {
        let name = if path.is_empty() { cmd.get_name().to_string() } else { format!("{path} {}", cmd.get_name()) };
        let _ = writeln!(out, "## `{name}`\n\n```text\n{}\n```\n", cmd.render_long_help().to_string().trim_end());
        let mut subs: Vec<clap::Command> = cmd.get_subcommands().filter(|s| s.get_name() != "help").cloned().collect();
        for sub in &mut subs {
            walk(sub, &name, out);
        }
    }
    let mut out = String::from(
        "# CLI reference\n\nEvery command's `--help`, generated from the command line's definition: \
         `NBV_UPDATE_DOCS=1 cargo test --release --test suite docs::` rewrites this page, and `cargo test` \
         fails when it is out of date.\n\n",
    );
    let mut root = command();
    root.build();
    walk(&mut root, "", &mut out);
    out
}

/// Parses the command line, runs the command with the app's own planners, and exits: 0 when
/// done, 130 when Ctrl-C stopped it (what was done is written), 1 with one `error:` line on
/// failure.
pub fn main() {
    main_with(planners::builtin())
}

/// [`main`] with `planners` as the registry: a crate that uses the app as a library runs its
/// own planner through every command (`nbv experiment --planners slide,gradient`, the report's
/// tables and figures) with `main_with(nbv_lab::planners::builtin().with::<Slide>())`.
pub fn main_with(planners: PlannerRegistry) {
    let cli = parse_from(&planners, std::env::args_os()).unwrap_or_else(|e| e.exit());
    match dispatch(&planners, cli) {
        Ok(Finished::Completed) => {}
        Ok(Finished::Interrupted) => std::process::exit(130),
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::exit(1);
        }
    }
}

/// Runs the command line `args` (the program's name first) with `planners` as the registry, in
/// this process, and returns instead of exiting: [`main_with`] for a test or a notebook.
pub fn run_with<I, T>(planners: PlannerRegistry, args: I) -> crate::Result<Finished>
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    let cli = parse_from(&planners, args)?;
    dispatch(&planners, cli).map_err(Into::into)
}

/// Runs the parsed command with `registry`'s planners.
fn dispatch(registry: &PlannerRegistry, cli: Cli) -> Result<Finished> {
    let done = |r: Result<()>| r.map(|()| Finished::Completed);
    match cli.command {
        None => run::run(registry, RunArgs::default()),
        Some(Command::Run(args)) => run::run(registry, args),
        Some(Command::Compare(args)) => compare::run(registry, args),
        Some(Command::Bench(args)) => done(bench::run(registry, args)),
        Some(Command::Experiment(args)) => experiment::run(registry, args),
        Some(Command::Report(args)) => done(report::run(registry, args)),
        Some(Command::Ablation(args)) => done(ablation::run(registry, args)),
        Some(Command::Scenes(args)) => done(scenes::run(args)),
        Some(Command::Diagnose(args)) => done(diagnose::run(registry, args)),
        Some(Command::Plant(args)) => done(plant::run(args)),
        Some(Command::Scan(args)) => scan::run(registry, args),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::files::load_config;
    use nbv_sim::config::{PlannerSpec, TrialConfig};

    /// A file of its own in the temporary directory, removed when dropped.
    struct TempFile(std::path::PathBuf);

    impl TempFile {
        fn with(name: &str, text: &str) -> Self {
            let path = std::env::temp_dir().join(format!("nbv-cli-{}-{name}", std::process::id()));
            std::fs::write(&path, text).unwrap();
            Self(path)
        }
    }

    impl Drop for TempFile {
        fn drop(&mut self) {
            let _ = std::fs::remove_file(&self.0);
        }
    }

    #[test]
    fn a_configuration_loads_from_a_metrics_file_a_results_line_or_itself() {
        let mut config = TrialConfig::default_plant();
        config.seed = 17;
        config.planner = planners::builtin().default_spec("sampling");
        let bare = serde_json::to_value(&config).unwrap();
        let metrics = serde_json::json!({"trial": bare, "views": []});
        let line = serde_json::json!({"experiment": "nodes", "config": bare});
        let results = format!("{line}\n{}\n", serde_json::json!({"experiment": "nodes", "config": {}}));
        for (name, text) in
            [("bare.json", bare.to_string()), ("metrics.json", metrics.to_string()), ("results.jsonl", results)]
        {
            let file = TempFile::with(name, &text);
            assert_eq!(load_config(&planners::builtin(), &file.0).unwrap(), config, "{name}");
        }
    }

    #[test]
    fn a_bad_configuration_names_its_file_and_field() {
        // As `nbv run --metrics` writes it: the scene's `kind` first (a map with sorted keys would
        // put `base_m` before it, and the error could then only name `scene`).
        let text = serde_json::to_string(&TrialConfig::default_plant()).unwrap();
        let bad = text.replace("\"base_m\":[0.65,0.0,0.0]", "\"base_m\":[0.6,0.0]");
        assert_ne!(bad, text);
        let file = TempFile::with("bad-scene.json", &format!("{{\"trial\":{bad}}}"));
        let e = load_config(&planners::builtin(), &file.0).unwrap_err().to_string();
        assert!(e.contains("is not a valid trial configuration at scene.base_m"), "{e}");
        let file = TempFile::with("not-json.json", "{ nope");
        assert!(load_config(&planners::builtin(), &file.0).unwrap_err().to_string().contains("is not JSON: "));
        let missing = std::env::temp_dir().join("nbv-cli-no-such-file.json");
        assert!(load_config(&planners::builtin(), &missing).unwrap_err().to_string().starts_with("cannot read"));
    }

    /// `nbv run ARGS`'s trial configuration.
    fn run_config(args: &[&str]) -> Result<TrialConfig> {
        let registry = planners::builtin();
        let cli = parse_from(&registry, ["nbv", "run"].iter().chain(args))?;
        let Some(Command::Run(run)) = cli.command else { unreachable!("nbv run parses as Run") };
        run.config(&registry)
    }

    #[test]
    fn a_planners_own_options_are_its_parameters_and_only_its() {
        let planner = |args: &[&str]| run_config(args).map(|c| c.planner);
        // GradientNBV's options come from its crate, through the registry.
        let fixed = planner(&["--planner", "gradient", "--step-size", "0.1", "--fixed-step"]).unwrap();
        let params = serde_json::json!({"optimizer": {"kind": "ascent", "step_size": 0.1}, "settle": false});
        let written = planners::builtin().resolve(&PlannerSpec::with_params("gradient", params)).unwrap().spec();
        assert_eq!(fixed, written);
        // None given: the planner's defaults; another planner's option is an error naming both.
        assert_eq!(planner(&["--planner", "gradient"]).unwrap(), planners::builtin().default_spec("gradient"));
        let wrong = planner(&["--planner", "sampling", "--step-size", "0.1"]).unwrap_err().to_string();
        assert!(wrong.contains("--step-size is a flag of GradientNBV, not of the planner sampling"), "{wrong}");
        assert!(planner(&["--planner", "gradient", "--planner-params", "{}", "--fixed-step"]).is_err());
        // --objective is the planner's own `objective` parameter, read by its type.
        let voxel = planner(&["--planner", "sampling", "--objective", "voxel_gain"]).unwrap();
        assert_eq!(voxel.params["objective"], "voxel_gain");
        let none = planner(&["--planner", "random", "--objective", "voxel_gain"]).unwrap_err();
        assert_eq!(format!("{none:#}"), "--objective: planner random evaluates no utility");
    }

    #[test]
    fn a_registry_without_the_default_planner_says_so() {
        let registry = PlannerRegistry::new().with::<planner_random::RandomPlanner>();
        let cli = parse_from(&registry, ["nbv", "run", "--planner", "random"]).unwrap();
        let Some(Command::Run(run)) = cli.command else { unreachable!("nbv run parses as Run") };
        assert_eq!(run.config(&registry).unwrap().planner.name, "random");
        let e = RunArgs::default().config(&registry).unwrap_err();
        assert!(format!("{e:#}").contains("--planner: no planner given"), "{e:#}");
    }

    #[test]
    fn a_failed_command_says_what_kind_of_failure_it_is() {
        use crate::ErrorKind;
        let kind = |args: &[&str]| {
            let args = ["nbv"].iter().chain(args).copied();
            run_with(planners::builtin(), args).map(|_| ()).unwrap_err()
        };
        assert_eq!(kind(&["run", "--viewz", "3"]).kind(), ErrorKind::Usage);
        let params = kind(&["run", "--planner", "screened", "--planner-params", r#"{"probes":0}"#, "--no-record"]);
        assert_eq!(params.kind(), ErrorKind::InvalidInput);
        assert_eq!(params.find::<nbv_sim::ConfigError>().map(|c| c.field.as_str()), Some("planner.screened.probes"));
        let mesh = kind(&["run", "--scene", "occlusion", "--plant-mesh", "plant.glb", "--no-record"]);
        assert_eq!(
            (mesh.kind(), mesh.to_string().as_str()),
            (ErrorKind::InvalidInput, "--plant-mesh needs --scene plant")
        );
        let missing = std::env::temp_dir().join("nbv-cli-no-such-config.json");
        let io = kind(&["run", "--config", missing.to_str().unwrap()]);
        assert_eq!(io.kind(), ErrorKind::Io, "{io}");
        assert!(io.to_string().starts_with("cannot read"), "{io}");
    }
}
