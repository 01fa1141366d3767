//! The planners this app runs, in the order its tables and figures list them: the one list that
//! trial files, `--planner`, the experiments and the report read, passed to each of them. A new
//! planner is its own crate implementing [`nbv_sim::registry::Planner`], plus one line in
//! [`builtin`]; or, from a crate that uses the app as a library, the app's `cli::main_with`
//! given `builtin()` and it.

use nbv_sim::config::PlannerSpec;
use nbv_sim::registry::PlannerChoice;
pub use nbv_sim::registry::PlannerRegistry;

/// The planners of this repository.
pub fn builtin() -> PlannerRegistry {
    PlannerRegistry::new()
        .with::<planner_gradient::GradientNbv>()
        .with::<planner_sampling::SamplingNbv>()
        .with::<planner_screened::ScreenedNbv>()
        .with::<planner_random::RandomPlanner>()
        .with::<planner_pattern::FixedPattern>()
        .with::<planner_pattern::LocalPattern>()
        .with::<planner_oracle::GreedyOracle>()
        .with::<planner_scripted::ScriptedPlanner>()
}

/// What the app's command line, tables and figures read of a registry: of the one passed to
/// them (the app's `cli::main_with` takes it; the app's own is [`builtin`]).
pub trait PlannerRegistryExt {
    /// The registered planner called `name` with its defaults, written out in full.
    ///
    /// # Panics
    /// When no planner has that name: for names the command line has already checked.
    fn default_spec(&self, name: &str) -> PlannerSpec;

    /// The registered planner called `name` with its defaults.
    ///
    /// # Panics
    /// When no planner has that name: for names the command line has already checked.
    fn default_choice(&self, name: &str) -> PlannerChoice;

    /// Where tables and figures place the planner (unregistered names after every
    /// registered one).
    fn table_order(&self, name: &str) -> usize;

    /// The name tables print (the name itself for an unregistered planner).
    fn display_name<'a>(&self, name: &'a str) -> &'a str;

    /// Values for an option that names planners: the registered names, each with its summary
    /// in `--help`.
    fn name_parser(&self) -> clap::builder::PossibleValuesParser;
}

impl PlannerRegistryExt for PlannerRegistry {
    fn default_spec(&self, name: &str) -> PlannerSpec {
        self.default_choice(name).spec()
    }

    fn default_choice(&self, name: &str) -> PlannerChoice {
        self.defaults(name).unwrap_or_else(|e| panic!("{e}"))
    }

    fn table_order(&self, name: &str) -> usize {
        self.position(name).unwrap_or(usize::MAX)
    }

    fn display_name<'a>(&self, name: &'a str) -> &'a str {
        self.get(name).map_or(name, |p| p.display_name)
    }

    fn name_parser(&self) -> clap::builder::PossibleValuesParser {
        clap::builder::PossibleValuesParser::new(
            self.info().map(|p| clap::builder::PossibleValue::new(p.name).help(p.summary)),
        )
    }
}

/// A planner as results files name it: a registered planner's name, or the label of one run
/// from outside the app (a Python planner's). Written as the bare name.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(transparent)]
pub struct PlannerName(String);

impl PlannerName {
    /// The name as written.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl From<&str> for PlannerName {
    fn from(name: &str) -> Self {
        Self(name.to_owned())
    }
}

impl From<String> for PlannerName {
    fn from(name: String) -> Self {
        Self(name)
    }
}

impl std::fmt::Display for PlannerName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl PartialEq<str> for PlannerName {
    fn eq(&self, other: &str) -> bool {
        self.0 == other
    }
}

impl PartialEq<&str> for PlannerName {
    fn eq(&self, other: &&str) -> bool {
        self.0 == *other
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_planner_reads_its_own_defaults_back_and_no_two_share_a_stream() {
        let r = builtin();
        for name in r.names() {
            let spec = r.default_spec(name);
            let text = serde_json::to_string(&spec).unwrap();
            let read: PlannerSpec = serde_json::from_str(&text).unwrap();
            assert_eq!(r.resolve(&read).unwrap().spec(), spec, "{name}: {text}");
        }
        let tags: Vec<(&str, u64)> = r.info().filter_map(|p| p.seed_tag.map(|t| (p.name, t))).collect();
        let distinct: std::collections::BTreeSet<u64> = tags.iter().map(|(_, t)| *t).collect();
        assert_eq!(distinct.len(), tags.len(), "every planner that draws has a tag of its own: {tags:?}");
        for experiment_seed in [0, 1] {
            assert_eq!(nbv_core::seed::first_shared_seed(experiment_seed, 288, &tags), None);
        }
    }

    #[test]
    fn results_files_keep_their_planner_form() {
        // A planner without parameters is its bare name, one with parameters a map of them all.
        assert_eq!(serde_json::to_string(&builtin().default_spec("random")).unwrap(), r#""random""#);
        assert_eq!(
            serde_json::to_string(&builtin().default_spec("sampling")).unwrap(),
            r#"{"sampling":{"candidates":10,"objective":"ray_sum"}}"#
        );
        assert!(serde_json::to_value(builtin().default_spec("gradient")).unwrap()["gradient"]["optimizer"]
            ["step_size"]
            .as_f64()
            .is_some_and(|a| a == 0.065));
    }

    #[test]
    fn an_older_screened_map_reads_as_the_ray_sum_it_evaluated() {
        let mut full = serde_json::to_value(planner_screened::ScreenedParams::default()).unwrap();
        full.as_object_mut().unwrap().remove("objective");
        let old = builtin().resolve(&PlannerSpec::with_params("screened", full)).unwrap();
        assert_eq!(old.spec().params["objective"], "ray_sum");
        let partial =
            builtin().resolve(&PlannerSpec::with_params("screened", serde_json::json!({"probes": 3}))).unwrap();
        assert_eq!(
            partial.spec().params["objective"],
            "voxel_gain",
            "a hand-written partial map takes today's default"
        );
    }

    #[test]
    fn mistakes_in_a_planner_name_its_field() {
        let r = builtin();
        let resolve = |name: &str, params: serde_json::Value| r.resolve(&PlannerSpec::with_params(name, params));
        let typo = resolve("gradient", serde_json::json!({"step_sise": 0.5})).unwrap_err();
        assert!(typo.to_string().starts_with("planner.gradient.step_sise: unknown field `step_sise`"), "{typo}");
        let negative = resolve("gradient", serde_json::json!({"optimizer": {"kind": "ascent", "step_size": -1.0}}));
        assert_eq!(
            negative.unwrap_err().to_string(),
            "planner.gradient.optimizer.step_size: must be a positive finite number, got -1"
        );
        let probes = resolve("screened", serde_json::json!({"probes": 0})).unwrap_err().to_string();
        assert!(probes.starts_with("planner.screened.probes: must lie in 1..=candidates"), "{probes}");
        let adam = resolve(
            "gradient",
            serde_json::json!({"optimizer": {"kind": "adam", "learning_rate": 0.03, "beta1": 1.0, "beta2": 0.9}}),
        )
        .unwrap_err();
        assert_eq!(adam.field, "planner.gradient.optimizer.beta1", "{adam}");
        let nested = resolve("gradient", serde_json::json!({"optimizer": {"kind": "ascent"}})).unwrap_err();
        assert!(nested.to_string().starts_with("planner.gradient.optimizer: missing field `step_size`"), "{nested}");
        let objective = resolve("sampling", serde_json::json!({"objective": "voxel_gian"})).unwrap_err();
        assert!(
            objective.to_string().starts_with("planner.sampling.objective: unknown variant `voxel_gian`"),
            "{objective}"
        );
        assert_eq!(
            resolve("random", serde_json::json!({"candidates": 20})).unwrap_err().field,
            "planner.random.candidates"
        );
        assert_eq!(
            resolve("sampling", serde_json::json!({"candidates": 0})).unwrap_err().to_string(),
            "planner.sampling.candidates: must be at least 1, got 0"
        );
        let three = resolve("sampling", serde_json::json!({"candidates": 3})).unwrap();
        assert_eq!(three.spec().params["candidates"], 3);
        assert!(r.defaults("gradiant").unwrap_err().to_string().contains("unknown planner \"gradiant\""));
    }
}
