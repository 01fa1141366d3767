//! Planners as the app registers them: each planner crate implements [`Planner`] once (its name,
//! its typed parameters with their defaults and checks, its random stream's tag and its
//! plugin), and a [`PlannerRegistry`] is the one list of planners that the configuration, the
//! command line, the experiments and the report read.
//!
//! A trial configuration names its planner with a [`PlannerSpec`] (name and parameters as
//! written); [`PlannerRegistry::resolve`] reads the parameters into the planner's own type,
//! rejecting unknown fields, checks them, and returns a [`PlannerChoice`]: the planner with its
//! parameters, which writes the spec back with every field and adds the planner's plugin.

use std::fmt;
use std::sync::Arc;

use bevy::app::PluginGroupBuilder;
use bevy::prelude::*;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::config::PlannerSpec;
use crate::ConfigError;

/// One planner: implemented once by its crate, registered by one line in the app.
pub trait Planner: Send + Sync + 'static {
    /// The name trial files, `--planner` and results files use (`gradient`).
    const NAME: &'static str;
    /// The name tables and figures print (`GradientNBV`).
    const DISPLAY_NAME: &'static str;
    /// One line for `--help`: what the planner does and its utility calls per view.
    const SUMMARY: &'static str;
    /// Tag of the planner's random stream: the registry seeds [`crate::planner::PlannerRng`] with
    /// it ([`crate::planner::planner_rng`]) for the planner's systems to draw from; `None` when
    /// it draws nothing.
    const SEED_TAG: Option<u64>;
    /// Whether `nbv experiment` and `nbv compare` run it when no `--planners` are given (the
    /// planners the tables compare; a scripted sweep or a driver from outside are not).
    const RUNS_BY_DEFAULT: bool = false;
    /// The comparisons this planner is the reference of ([`Reference`]): at most one planner
    /// of a registry holds each.
    const REFERENCE_FOR: &'static [Reference] = &[];
    /// Whether the planner reads the scene's ground truth, through
    /// [`crate::planner::GroundTruthSeat`]: an oracle, a reference no real planner can be. The
    /// registry inserts the seat for such a planner alone, and tables mark it.
    const READS_GROUND_TRUTH: bool = false;
    /// The planner's parameters; its `Default` is the planner's default, and it should reject
    /// unknown fields (`#[serde(deny_unknown_fields)]`) so a typo is an error.
    type Params: Clone + fmt::Debug + PartialEq + Default + Serialize + DeserializeOwned + Send + Sync + 'static;
    /// The planner's plugin, running it with `params`.
    type Plugin: Plugin;

    /// The plugin that runs the planner with `params`.
    fn plugin(params: Self::Params) -> Self::Plugin;

    /// Checks `params`; the error names the field's path inside the parameters (`probes`).
    fn validate(_params: &Self::Params) -> Result<(), ConfigError> {
        Ok(())
    }

    /// Rewrites a parameter map written by an older version into today's form before it is
    /// read (e.g. a field that was added with another default); `params` is never `Null`.
    fn upgrade(_params: &mut serde_json::Value) {}

    /// The planner's own `nbv run` flags: shorthands for some of its parameters (their ids
    /// must not clash with another planner's or the command's). None by default.
    #[cfg(feature = "clap")]
    fn flags() -> Vec<clap::Arg> {
        Vec::new()
    }

    /// The parameters that the flags of [`Planner::flags`] in `matches` stand for, the others at
    /// their defaults; called only when one of them was given on the command line.
    #[cfg(feature = "clap")]
    fn params_from_flags(_matches: &clap::ArgMatches) -> Self::Params {
        Self::Params::default()
    }
}

/// A comparison the ablation and the targets make against one planner's trials, paired per
/// trial. The registry names which planner is each ([`Planner::REFERENCE_FOR`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, strum::EnumIter, strum::IntoStaticStr)]
#[strum(serialize_all = "snake_case")]
pub enum Reference {
    /// The baseline whose ROI coverage, F1 and occluded-node recall every variant's are paired
    /// against (SamplingNBV: the paper's best coverage).
    Coverage,
    /// The planner whose trajectory length bounds every variant's (GradientNBV: the paper's
    /// shortest path).
    Path,
    /// The floor: a planner that reads no map and spreads its views over the camera region
    /// anywhere (the fixed pattern). A planner that does not beat it gains nothing by planning.
    Floor,
    /// The floor at the local planners' motion: the fixed pattern limited to their largest move
    /// per view.
    LocalFloor,
    /// The ceiling: a planner that reads the ground truth ([`Planner::READS_GROUND_TRUTH`]) and
    /// takes each view's largest true gain (the greedy oracle).
    Ceiling,
    /// The planner the commands run when none is named: `nbv run` (the embedded default trial)
    /// and `nbv scan`'s local phase (ScreenedNBV). `nbv bench` profiles it beside the
    /// [`Coverage`](Self::Coverage) and [`Path`](Self::Path) references.
    CommandDefault,
    /// The planner whose trajectory `nbv diagnose` follows by default while it ranks local
    /// candidates (SamplingNBV, whose own candidates are the ones ranked).
    Diagnosed,
    /// The smallest planner: a fixed sweep with no utility call, for what needs a trial but no
    /// planning (`nbv scenes`' view 0).
    Minimal,
}

/// The parameters of a planner that takes none: written as the planner's bare name.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoParams {}

/// A registered planner with its parameter type erased.
trait RegisteredPlanner: Send + Sync {
    fn info(&self) -> PlannerInfo;
    fn resolve(&self, params: &serde_json::Value) -> Result<PlannerChoice, ConfigError>;
    #[cfg(feature = "clap")]
    fn flags(&self) -> Vec<clap::Arg>;
    #[cfg(feature = "clap")]
    fn spec_from_flags(&self, matches: &clap::ArgMatches) -> PlannerSpec;
}

struct Registered<P>(std::marker::PhantomData<fn() -> P>);

impl<P: Planner> RegisteredPlanner for Registered<P> {
    fn info(&self) -> PlannerInfo {
        PlannerInfo::of::<P>()
    }

    fn resolve(&self, params: &serde_json::Value) -> Result<PlannerChoice, ConfigError> {
        let at = |path: String| {
            if path == "." {
                format!("planner.{}", P::NAME)
            } else {
                format!("planner.{}.{path}", P::NAME)
            }
        };
        let params: P::Params = if params.is_null() {
            P::Params::default()
        } else {
            let mut params = params.clone();
            P::upgrade(&mut params);
            serde_path_to_error::deserialize(params)
                .map_err(|e| ConfigError::new(at(e.path().to_string()), e.inner().to_string()))?
        };
        P::validate(&params).map_err(|e| e.within(&format!("planner.{}", P::NAME)))?;
        Ok(PlannerChoice(Arc::new(Configured::<P> { params })))
    }

    #[cfg(feature = "clap")]
    fn flags(&self) -> Vec<clap::Arg> {
        P::flags()
    }

    #[cfg(feature = "clap")]
    fn spec_from_flags(&self, matches: &clap::ArgMatches) -> PlannerSpec {
        Configured::<P> { params: P::params_from_flags(matches) }.spec()
    }
}

/// A planner with its checked parameters, type erased.
trait ConfiguredPlanner: Send + Sync {
    fn info(&self) -> PlannerInfo;
    fn spec(&self) -> PlannerSpec;
    fn add_to(&self, group: PluginGroupBuilder) -> PluginGroupBuilder;
    fn add_to_app(&self, app: &mut App);
}

struct Configured<P: Planner> {
    params: P::Params,
}

impl<P: Planner> ConfiguredPlanner for Configured<P> {
    fn info(&self) -> PlannerInfo {
        PlannerInfo::of::<P>()
    }

    fn spec(&self) -> PlannerSpec {
        let params = serde_json::to_value(&self.params).expect("planner parameters serialise to JSON");
        // A planner without parameters is written as its bare name.
        let params = if params.as_object().is_some_and(|m| m.is_empty()) { serde_json::Value::Null } else { params };
        PlannerSpec { name: P::NAME.to_string(), params }
    }

    fn add_to(&self, group: PluginGroupBuilder) -> PluginGroupBuilder {
        let mut group = group.add(P::plugin(self.params.clone()));
        if let Some(tag) = P::SEED_TAG {
            group = group.add(crate::planner::PlannerRngPlugin { tag });
        }
        if P::READS_GROUND_TRUTH {
            group = group.add(crate::planner::GroundTruthSeatPlugin);
        }
        group
    }

    fn add_to_app(&self, app: &mut App) {
        app.add_plugins(P::plugin(self.params.clone()));
        if let Some(tag) = P::SEED_TAG {
            app.add_plugins(crate::planner::PlannerRngPlugin { tag });
        }
        if P::READS_GROUND_TRUTH {
            app.add_plugins(crate::planner::GroundTruthSeatPlugin);
        }
    }
}

/// A planner with its parameters, read and checked by a registry: what a trial runs.
#[derive(Clone)]
pub struct PlannerChoice(Arc<dyn ConfiguredPlanner>);

impl PlannerChoice {
    /// The planner's name.
    pub fn name(&self) -> &'static str {
        self.0.info().name
    }

    /// The name tables print.
    pub fn display_name(&self) -> &'static str {
        self.0.info().display_name
    }

    /// The spec with every parameter written out (a bare name for a planner without any), as
    /// results files record it.
    pub fn spec(&self) -> PlannerSpec {
        self.0.spec()
    }

    /// Adds the planner's plugin, with its parameters, to a plugin group.
    pub fn add_to(&self, group: PluginGroupBuilder) -> PluginGroupBuilder {
        self.0.add_to(group)
    }

    /// Adds the planner's plugin, with its parameters, to an app.
    pub fn add_to_app(&self, app: &mut App) {
        self.0.add_to_app(app)
    }

    /// What the planner's systems (and their run conditions) may read or write of a world:
    /// its plugins alone in an empty app, every system's access as Bevy computes it to
    /// schedule them. Tests ask it which planners can see the ground truth or the map.
    pub fn world_access(&self) -> WorldAccess {
        let mut app = App::new();
        self.add_to_app(&mut app);
        let mut access = bevy::ecs::query::Access::default();
        let world = app.world_mut();
        world.resource_scope(|world, mut schedules: Mut<Schedules>| {
            for (_, schedule) in schedules.iter_mut() {
                let systems = &mut schedule.graph_mut().systems;
                let keys: Vec<_> = systems.iter().map(|(key, _, _)| key).collect();
                for key in keys {
                    if let Some(system) = systems.get_mut(key) {
                        access.extend(system.initialize(world).combined_access());
                    }
                    for condition in systems.get_conditions_mut(key).into_iter().flatten() {
                        access.extend(condition.condition.initialize(world).combined_access());
                    }
                }
            }
        });
        WorldAccess { world: std::mem::take(app.world_mut()), access }
    }
}

/// What a planner's systems may touch of a world ([`PlannerChoice::world_access`]).
pub struct WorldAccess {
    world: World,
    access: bevy::ecs::query::Access,
}

impl WorldAccess {
    /// True when some system of the planner reads (or writes) `T`, a resource or a component.
    pub fn reads<T: 'static>(&self) -> bool {
        self.access.has_read_all()
            || self.world.components().get_id(std::any::TypeId::of::<T>()).is_some_and(|id| self.access.has_read(id))
    }
}

impl fmt::Debug for PlannerChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "PlannerChoice({})", serde_json::to_string(&self.spec()).unwrap_or_default())
    }
}

impl PartialEq for PlannerChoice {
    fn eq(&self, other: &Self) -> bool {
        self.spec() == other.spec()
    }
}

/// One planner's entry as the command line and the report list it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PlannerInfo {
    /// Its name ([`Planner::NAME`]).
    pub name: &'static str,
    /// Its printed name ([`Planner::DISPLAY_NAME`]).
    pub display_name: &'static str,
    /// Its one-line summary ([`Planner::SUMMARY`]).
    pub summary: &'static str,
    /// Its random stream's tag ([`Planner::SEED_TAG`]).
    pub seed_tag: Option<u64>,
    /// Whether the experiments run it by default ([`Planner::RUNS_BY_DEFAULT`]).
    pub runs_by_default: bool,
    /// The comparisons it is the reference of ([`Planner::REFERENCE_FOR`]).
    pub reference_for: &'static [Reference],
    /// Whether it reads the ground truth: an oracle ([`Planner::READS_GROUND_TRUTH`]).
    pub reads_ground_truth: bool,
}

impl PlannerInfo {
    /// Planner `P`'s entry.
    fn of<P: Planner>() -> Self {
        Self {
            name: P::NAME,
            display_name: P::DISPLAY_NAME,
            summary: P::SUMMARY,
            seed_tag: P::SEED_TAG,
            runs_by_default: P::RUNS_BY_DEFAULT,
            reference_for: P::REFERENCE_FOR,
            reads_ground_truth: P::READS_GROUND_TRUTH,
        }
    }
}

/// The planners an app can run, in the order tables and figures list them.
#[derive(Default)]
pub struct PlannerRegistry {
    planners: Vec<Box<dyn RegisteredPlanner>>,
}

impl PlannerRegistry {
    /// An empty registry.
    pub fn new() -> Self {
        Self::default()
    }

    /// The registry with planner `P` added after the others.
    ///
    /// # Panics
    /// When a planner of the same name, or one drawing from the same seed tag, is registered
    /// already: two planners would read each other's files, or share a random stream.
    pub fn with<P: Planner>(mut self) -> Self {
        for other in self.info() {
            assert_ne!(other.name, P::NAME, "planner {} is registered twice", P::NAME);
            if let (Some(a), Some(b)) = (other.seed_tag, P::SEED_TAG) {
                assert_ne!(a, b, "planners {} and {} share seed tag {a:#x}", other.name, P::NAME);
            }
            for role in P::REFERENCE_FOR {
                assert!(
                    !other.reference_for.contains(role),
                    "planners {} and {} are both the {} reference",
                    other.name,
                    P::NAME,
                    <&str>::from(role)
                );
            }
        }
        self.planners.push(Box::new(Registered::<P>(std::marker::PhantomData)));
        self
    }

    /// Every planner's entry, in registration order.
    pub fn info(&self) -> impl Iterator<Item = PlannerInfo> + '_ {
        self.planners.iter().map(|p| p.info())
    }

    /// Every planner's name, in registration order.
    pub fn names(&self) -> Vec<&'static str> {
        self.info().map(|p| p.name).collect()
    }

    /// The names of the planners the experiments run by default, in registration order.
    pub fn runs_by_default(&self) -> Vec<&'static str> {
        self.info().filter(|p| p.runs_by_default).map(|p| p.name).collect()
    }

    /// The entry of the planner called `name`.
    pub fn get(&self, name: &str) -> Option<PlannerInfo> {
        self.info().find(|p| p.name == name)
    }

    /// The position of the planner called `name` in the registry (tables' order).
    pub fn position(&self, name: &str) -> Option<usize> {
        self.info().position(|p| p.name == name)
    }

    /// Reads and checks a spec's parameters into the planner's own type. The error names the
    /// field (`planner.screened.probes: must lie in 1..=candidates (16), got 0`), or the
    /// planners there are when the name is unknown.
    pub fn resolve(&self, spec: &PlannerSpec) -> Result<PlannerChoice, ConfigError> {
        let planner = self.planners.iter().find(|p| p.info().name == spec.name).ok_or_else(|| {
            ConfigError::new(
                "planner",
                format!("unknown planner {:?} (expected one of {})", spec.name, self.names().join(", ")),
            )
        })?;
        planner.resolve(&spec.params)
    }

    /// The planner called `name` with its defaults.
    pub fn defaults(&self, name: &str) -> Result<PlannerChoice, ConfigError> {
        self.resolve(&PlannerSpec::named(name))
    }

    /// The planner that is the reference of `role`, if one registered is.
    pub fn reference(&self, role: Reference) -> Option<PlannerInfo> {
        self.info().find(|p| p.reference_for.contains(&role))
    }

    /// `command` with every planner's own flags ([`Planner::flags`]) added, each planner's
    /// under its display name as the heading.
    ///
    /// # Panics
    /// When two flags share an id: the command line could not tell them apart.
    #[cfg(feature = "clap")]
    pub fn add_flags(&self, mut command: clap::Command) -> clap::Command {
        let mut seen: Vec<String> = command.get_arguments().map(|a| a.get_id().to_string()).collect();
        for planner in &self.planners {
            let name = planner.info().display_name;
            for arg in planner.flags() {
                let id = arg.get_id().to_string();
                assert!(!seen.contains(&id), "{name}'s flag {id} is taken already");
                seen.push(id);
                command = command.arg(arg.help_heading(name));
            }
        }
        command
    }

    /// The ids of every planner's own flags ([`Planner::flags`]), for options that conflict
    /// with them.
    #[cfg(feature = "clap")]
    pub fn flag_ids(&self) -> Vec<clap::Id> {
        self.planners.iter().flat_map(|p| p.flags()).map(|a| a.get_id().clone()).collect()
    }

    /// The spec of `planner` that the flags given on the command line in `matches` stand for:
    /// `None` when none of its flags was given, an error when a flag of another planner was.
    #[cfg(feature = "clap")]
    pub fn spec_from_flags(&self, planner: &str, matches: &clap::ArgMatches) -> Result<Option<PlannerSpec>, FlagError> {
        let given = |arg: &clap::Arg| {
            matches.try_get_raw(arg.get_id().as_str()).is_ok()
                && matches.value_source(arg.get_id().as_str()) == Some(clap::parser::ValueSource::CommandLine)
        };
        let mut spec = None;
        for p in &self.planners {
            let info = p.info();
            let Some(flag) = p.flags().into_iter().find(|a| given(a)) else { continue };
            if info.name != planner {
                return Err(FlagError {
                    flag: flag.get_long().map_or_else(|| flag.get_id().to_string(), |l| format!("--{l}")),
                    owner: info.display_name,
                    planner: planner.to_string(),
                });
            }
            spec = Some(p.spec_from_flags(matches));
        }
        Ok(spec)
    }
}

/// A planner's own flag was given for another planner.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{flag} is a flag of {owner}, not of the planner {planner}")]
pub struct FlagError {
    /// The flag as typed (`--step-size`).
    pub flag: String,
    /// The display name of the planner it belongs to.
    pub owner: &'static str,
    /// The planner that runs.
    pub planner: String,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A planner with parameters, for the registry's own tests.
    struct Stepper;

    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    struct StepperParams {
        step_m: f64,
        objective: String,
    }

    impl Default for StepperParams {
        fn default() -> Self {
            Self { step_m: 0.1, objective: "ray_sum".into() }
        }
    }

    struct Nothing;

    impl Plugin for Nothing {
        fn build(&self, _: &mut App) {}
    }

    impl Planner for Stepper {
        const NAME: &'static str = "stepper";
        const DISPLAY_NAME: &'static str = "Stepper";
        const SUMMARY: &'static str = "steps";
        const SEED_TAG: Option<u64> = Some(7);
        const REFERENCE_FOR: &'static [Reference] = &[Reference::Path];
        type Params = StepperParams;
        type Plugin = Nothing;

        fn plugin(_: StepperParams) -> Nothing {
            Nothing
        }

        #[cfg(feature = "clap")]
        fn flags() -> Vec<clap::Arg> {
            vec![clap::Arg::new("step_m").long("step-m").value_parser(clap::value_parser!(f64)).default_value("0.1")]
        }

        #[cfg(feature = "clap")]
        fn params_from_flags(matches: &clap::ArgMatches) -> StepperParams {
            StepperParams { step_m: *matches.get_one::<f64>("step_m").unwrap(), ..Default::default() }
        }

        fn validate(params: &StepperParams) -> Result<(), ConfigError> {
            ConfigError::require_positive("step_m", params.step_m)
        }

        fn upgrade(params: &mut serde_json::Value) {
            if let Some(map) = params.as_object_mut() {
                map.entry("objective").or_insert_with(|| "voxel_gain".into());
            }
        }
    }

    struct Idle;

    impl Planner for Idle {
        const NAME: &'static str = "idle";
        const DISPLAY_NAME: &'static str = "Idle";
        const SUMMARY: &'static str = "stays";
        const SEED_TAG: Option<u64> = None;
        type Params = NoParams;
        type Plugin = Nothing;

        fn plugin(_: NoParams) -> Nothing {
            Nothing
        }
    }

    fn registry() -> PlannerRegistry {
        PlannerRegistry::new().with::<Stepper>().with::<Idle>()
    }

    #[test]
    fn a_spec_resolves_to_typed_parameters_written_back_in_full() {
        let r = registry();
        assert_eq!(r.names(), ["stepper", "idle"]);
        let choice = r.resolve(&PlannerSpec::with_params("stepper", serde_json::json!({"step_m": 0.2}))).unwrap();
        // The upgrade ran before reading, and the written spec holds every field.
        assert_eq!(choice.spec().params, serde_json::json!({"step_m": 0.2, "objective": "voxel_gain"}));
        assert_eq!(
            r.defaults("stepper").unwrap().spec().params,
            serde_json::json!({"step_m": 0.1, "objective": "ray_sum"})
        );
        // A planner without parameters reads `{}` or nothing and writes its bare name.
        let idle = r.resolve(&PlannerSpec::with_params("idle", serde_json::json!({}))).unwrap();
        assert_eq!(idle.spec(), PlannerSpec::named("idle"));
        assert_eq!(idle, r.defaults("idle").unwrap());
    }

    #[test]
    fn mistakes_name_the_field() {
        let r = registry();
        let typo = r.resolve(&PlannerSpec::with_params("stepper", serde_json::json!({"step_mm": 1}))).unwrap_err();
        assert_eq!(typo.field, "planner.stepper.step_mm", "{typo}");
        assert!(typo.problem.starts_with("unknown field `step_mm`"), "{typo}");
        let bad = r.resolve(&PlannerSpec::with_params("stepper", serde_json::json!({"step_m": -1.0}))).unwrap_err();
        assert_eq!(bad.to_string(), "planner.stepper.step_m: must be a positive finite number, got -1");
        let kind = r.resolve(&PlannerSpec::with_params("stepper", serde_json::json!(3))).unwrap_err();
        assert_eq!(kind.field, "planner.stepper", "{kind}");
        let unknown = r.defaults("stpper").unwrap_err();
        assert_eq!(unknown.to_string(), "planner: unknown planner \"stpper\" (expected one of stepper, idle)");
        let idle = r.resolve(&PlannerSpec::with_params("idle", serde_json::json!({"x": 1}))).unwrap_err();
        assert_eq!(idle.field, "planner.idle.x", "{idle}");
    }

    #[test]
    fn a_planner_that_draws_gets_its_stream_from_the_registry() {
        let started = |name: &str| {
            let mut app = App::new();
            app.insert_resource(crate::TrialSeed(11));
            registry().defaults(name).unwrap().add_to_app(&mut app);
            app.update();
            app.world_mut().remove_resource::<crate::planner::PlannerRng>()
        };
        let mut stream = started("stepper").expect("a planner with a seed tag has a PlannerRng").0;
        let mut expected = crate::planner::planner_rng(11, 7);
        use rand::Rng;
        assert_eq!(stream.random::<u64>(), expected.random::<u64>(), "seeded from the trial's seed and the tag");
        assert!(started("idle").is_none(), "a planner without a tag draws nothing");
    }

    #[test]
    #[should_panic(expected = "registered twice")]
    fn a_name_registers_once() {
        let _ = registry().with::<Idle>();
    }

    /// Idle again, under another name, claiming Stepper's reference role.
    struct Rival;

    impl Planner for Rival {
        const NAME: &'static str = "rival";
        const DISPLAY_NAME: &'static str = "Rival";
        const SUMMARY: &'static str = "also stays";
        const SEED_TAG: Option<u64> = None;
        const REFERENCE_FOR: &'static [Reference] = &[Reference::Path];
        type Params = NoParams;
        type Plugin = Nothing;

        fn plugin(_: NoParams) -> Nothing {
            Nothing
        }
    }

    #[test]
    fn each_reference_is_one_planner() {
        let r = registry();
        assert_eq!(r.reference(Reference::Path).map(|p| p.name), Some("stepper"));
        assert_eq!(r.reference(Reference::Coverage), None);
        let claimed = std::panic::catch_unwind(|| registry().with::<Rival>()).map(|_| ()).unwrap_err();
        let message = claimed.downcast_ref::<String>().cloned().unwrap_or_default();
        assert_eq!(message, "planners stepper and rival are both the path reference");
    }

    #[cfg(feature = "clap")]
    #[test]
    fn a_planners_own_flags_stand_for_its_parameters_and_only_its() {
        let r = registry();
        let command = r.add_flags(clap::Command::new("run").arg(clap::Arg::new("planner").long("planner")));
        let parse = |args: &[&str]| command.clone().try_get_matches_from(args).unwrap();
        let given = parse(&["run", "--step-m", "0.25"]);
        let spec = r.spec_from_flags("stepper", &given).unwrap().expect("a flag was given");
        assert_eq!(spec.params, serde_json::json!({"step_m": 0.25, "objective": "ray_sum"}));
        // Its default alone is not a given flag, so the planner keeps its defaults.
        assert_eq!(r.spec_from_flags("stepper", &parse(&["run"])).unwrap(), None);
        let wrong = r.spec_from_flags("idle", &given).unwrap_err();
        assert_eq!(wrong.to_string(), "--step-m is a flag of Stepper, not of the planner idle");
        assert_eq!(r.flag_ids(), [clap::Id::from("step_m")]);
    }

    #[cfg(feature = "clap")]
    #[test]
    #[should_panic(expected = "Stepper's flag step_m is taken already")]
    fn a_flag_may_not_shadow_the_commands_own() {
        let _ = registry().add_flags(clap::Command::new("run").arg(clap::Arg::new("step_m").long("step")));
    }
}
