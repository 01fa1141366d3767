//! # planner_external
//!
//! A planner whose viewpoints come from outside the app. Once per planned view, its system hands
//! a [`PlanningView`] (the view just taken, its metrics, the map and tracks, the constraints) to
//! the trial's [`Driver`], which may evaluate the utility on the current map and ask whether the
//! carrier can take a viewpoint, then answers with a [`Proposal`]. The Python package drives
//! trials through it (a stepwise trial hands each view to Python and waits for the next
//! viewpoint), so a Python planner runs in the same app and systems as any Rust planner.
//!
//! The planners' constraints apply as they do to the built-in planners: a proposal outside the
//! camera region V^C or with p_t outside the ROI, or one the carrier refuses, is counted as a
//! motion failure and the camera stays for that view. Utility evaluations go through
//! [`PlannerOutput`], so they are counted in `utility_calls`.
//!
//! The driver is a non-send resource, [`ExternalDriver`], inserted by whoever builds the app;
//! without one the trial ends at its first planned view with an error.

use bevy::prelude::*;
use serde::{Deserialize, Serialize};

use nbv_core::camera::Viewpoint;
use nbv_core::tracker::Track;
use nbv_core::utility::{GainMeasure, Utility, UtilityRequest};
use nbv_core::CoreError;
use nbv_sim::config::TrialConfig;
use nbv_sim::planner::{
    planning_needed, target_track, InvalidMotion, MotionFailure, PlannerInputs, PlannerOutput, Reachability,
    ScoredMeasure, ViewConstraints,
};
use nbv_sim::registry::Planner;
use nbv_sim::{
    ConfigError, DetectionsThisView, NbvSet, Perception, PlannerSystems, SensorFrame, StopSignal, TrialLog,
    TrialWarning, ViewRecord,
};

/// The external planner as a registry lists it (`"planner": {"external": {"label": "mine"}}`).
/// The command line's registry does not hold it: it needs a driver, which only a library user
/// (the Python package) provides.
pub struct ExternalPlanner;

impl Planner for ExternalPlanner {
    const NAME: &'static str = "external";
    const DISPLAY_NAME: &'static str = "External";
    const SUMMARY: &'static str =
        "Viewpoints from a driver outside the app (a Python planner); utility calls as it makes them";
    const SEED_TAG: Option<u64> = None;
    type Params = ExternalParams;
    type Plugin = ExternalPlannerPlugin;

    fn plugin(params: ExternalParams) -> ExternalPlannerPlugin {
        ExternalPlannerPlugin { params }
    }

    fn validate(params: &ExternalParams) -> Result<(), ConfigError> {
        validate_label(&params.label).map_err(|problem| ConfigError::new("label", problem))
    }
}

/// Checks a planner label: the name results lines and reports carry.
pub fn validate_label(label: &str) -> Result<(), String> {
    let ok = !label.is_empty()
        && label.len() <= 64
        && label.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '+' | '.'));
    if ok {
        Ok(())
    } else {
        Err(format!("must be 1 to 64 characters of A–Z, a–z, 0–9, '_', '-', '+' or '.', got {label:?}"))
    }
}

/// The external planner's parameters.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExternalParams {
    /// The planner's name in results lines and reports (the user's name for their planner).
    pub label: String,
    /// The gain measure each view's recorded utility is scored in (the objective the driver
    /// optimises, so the record shows what it saw).
    pub objective: GainMeasure,
}

impl Default for ExternalParams {
    fn default() -> Self {
        Self { label: "external".into(), objective: GainMeasure::RaySum }
    }
}

/// What a driver answers for a planned view.
#[derive(Clone, Debug, PartialEq)]
pub enum Proposal {
    /// Move the camera to this viewpoint (checked against the constraints and the carrier).
    Move(Viewpoint),
    /// Keep the current viewpoint for the next view.
    Stay,
    /// End the trial now, keeping the views taken so far (its result is marked incomplete).
    Stop,
}

/// Answers each planned view with the next viewpoint.
pub trait Driver: 'static {
    /// Called once per planned view, on the app's thread, with the view just taken.
    fn plan(&mut self, view: &mut PlanningView<'_>) -> Proposal;

    /// Called once with the trial's last view, which nothing plans from (its map, tracks and
    /// metrics are the trial's final state).
    fn finish(&mut self, _view: &mut PlanningView<'_>) {}
}

/// The trial's driver (a non-send resource: a driver may hold a channel's receiving end).
pub struct ExternalDriver(pub Box<dyn Driver>);

/// A utility evaluation a driver asks for.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct UtilityQuery {
    /// Where to evaluate.
    pub viewpoint: Viewpoint,
    /// I_s (the paper's ray sum) or the voxel gain G.
    pub measure: GainMeasure,
    /// Also compute ∂/∂ξ (the value is the same bits either way).
    pub gradient: bool,
    /// The prior margin around the ROI, metres (0: the paper's prior on the ROI alone; see
    /// `UtilityRequest::with_prior_margin`).
    pub prior_margin_m: f64,
}

/// The map around the ROI: probabilities of the voxels of the ROI's voxel box, grown by a margin,
/// in C order (x slowest, z fastest), as numpy wants them.
#[derive(Clone, Debug, PartialEq)]
pub struct RoiMap {
    /// Centre of the first voxel, metres.
    pub origin_m: [f64; 3],
    /// Voxel edge, metres.
    pub resolution_m: f64,
    /// Voxels along x, y, z.
    pub dims: [usize; 3],
    /// Occupancy probability p_o of each voxel (0.5: never observed).
    pub occupancy: Vec<f32>,
    /// Semantic probability p_s of each voxel (the probability the utility's entropy reads; 1
    /// outside the ROI, certain background).
    pub semantic: Vec<f32>,
    /// Whether each voxel has been observed at least once.
    pub observed: Vec<bool>,
    /// Whether each voxel belongs to the ROI.
    pub in_roi: Vec<bool>,
}

/// The view's images, row-major (`height` rows of `width` pixels).
#[derive(Clone, Debug, PartialEq)]
pub struct ViewImages {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// sRGB colour, 3 bytes a pixel.
    pub rgb: Vec<u8>,
    /// Depth z in metres (0: no return within range; NaN: nearer than the minimum range).
    pub depth_m: Vec<f32>,
    /// The detector's node masks: 0 none, 1 fruit node, 2 leaf node (the highest-scoring mask
    /// wins where masks overlap).
    pub nodes: Vec<u8>,
}

/// What a driver sees of a planned view, and what it can ask.
pub struct PlanningView<'a> {
    trial: &'a TrialConfig,
    sensor: &'a nbv_sim::SensorCamera,
    utility: &'a nbv_core::utility::UtilityConfig,
    view: Viewpoint,
    index: usize,
    perception: &'a Perception,
    tracks: Vec<&'a Track>,
    constraints: &'a ViewConstraints,
    reach: &'a Reachability,
    log: &'a TrialLog,
    sensed: &'a SensedImages<'a>,
    out: &'a mut PlannerOutput,
}

/// The frame and detections a view's images are made of.
struct SensedImages<'a> {
    frame: &'a SensorFrame,
    detections: &'a DetectionsThisView,
}

impl<'a> PlanningView<'a> {
    /// The view a planner system's inputs describe.
    fn new(
        trial: &'a TrialConfig,
        inputs: &'a PlannerInputs<'_, '_>,
        log: &'a TrialLog,
        sensed: &'a SensedImages<'a>,
        out: &'a mut PlannerOutput,
    ) -> Self {
        Self {
            trial,
            sensor: &inputs.sensor,
            utility: &inputs.utility.0,
            view: inputs.view.view,
            index: inputs.view.index,
            perception: &inputs.perception,
            tracks: inputs.tracked.tracks(),
            constraints: &inputs.constraints,
            reach: &inputs.reach,
            log,
            sensed,
            out,
        }
    }
}

impl PlanningView<'_> {
    /// The trial's configuration, as written.
    pub fn trial(&self) -> &TrialConfig {
        self.trial
    }

    /// The view just taken, ξ_k.
    pub fn viewpoint(&self) -> Viewpoint {
        self.view
    }

    /// The view index k (0: the predefined start view).
    pub fn index(&self) -> usize {
        self.index
    }

    /// The metrics of views 0 ..= k (view k's as just measured).
    pub fn records(&self) -> &[ViewRecord] {
        &self.log.records
    }

    /// The node tracker's tracks, in the order they started.
    pub fn tracks(&self) -> &[&Track] {
        &self.tracks
    }

    /// The track the planners take for the target (nearest the ROI centre, inside the ROI).
    pub fn target_track(&self) -> Option<&Track> {
        target_track(&self.tracks, &self.constraints.roi)
    }

    /// V^C and the ROI.
    pub fn constraints(&self) -> &ViewConstraints {
        self.constraints
    }

    /// The voxel map.
    pub fn perception(&self) -> &Perception {
        self.perception
    }

    /// Utility calls so far, this view's included.
    pub fn utility_calls(&self) -> u64 {
        self.log.utility_calls + self.out.utility_calls
    }

    /// Refused proposals so far, this view's included.
    pub fn motion_failures(&self) -> u32 {
        self.log.motion_failures + self.out.motion_failures
    }

    /// Evaluates the utility on the current map (counted in `utility_calls`). The request is
    /// the one the built-in planners make: the trial's utility settings, the query's measure and
    /// prior margin.
    pub fn utility(&mut self, query: &UtilityQuery) -> Result<Utility, CoreError> {
        query.viewpoint.validate()?;
        let request =
            UtilityRequest::new(&self.perception.grid, &self.sensor.intrinsics, &query.viewpoint, self.utility)
                .with_measure(query.measure)
                .with_prior_margin(query.prior_margin_m);
        let request = if query.gradient { request } else { request.value_only() };
        self.out.evaluate_with(request)
    }

    /// Whether the carrier can take the camera to `viewpoint` now; a refusal is counted as a
    /// motion failure, as the built-in planners' are, and returned.
    pub fn reachable(&mut self, viewpoint: &Viewpoint) -> Result<(), MotionFailure> {
        if let Err(e) = self.constraints.check(viewpoint) {
            let failure = MotionFailure::Invalid(InvalidMotion::Viewpoint(e));
            self.out.motion_failures += 1;
            self.out.last_motion_failure = Some(failure.clone());
            return Err(failure);
        }
        if self.out.reachable(self.reach, viewpoint) {
            Ok(())
        } else {
            Err(self.out.last_motion_failure.clone().expect("a refusal keeps its reason"))
        }
    }

    /// The view's colour, depth and node-mask images, when a frame was sensed.
    pub fn images(&self) -> Option<ViewImages> {
        let frame = self.sensed.frame.0.as_ref()?;
        let (width, height) = (frame.depth.width as usize, frame.depth.height as usize);
        // The labels fusion reads: the highest-scoring mask wins where masks overlap.
        let nodes = nbv_core::detection::label_image(width * height, &self.sensed.detections.masks)
            .iter()
            .map(|l| match l.class {
                None => 0,
                Some(nbv_core::class::NodeClass::Fruit) => 1,
                Some(nbv_core::class::NodeClass::Leaf) => 2,
            })
            .collect();
        Some(ViewImages {
            width,
            height,
            rgb: frame.color.iter().flatten().copied().collect(),
            depth_m: frame.depth.depth_m.clone(),
            nodes,
        })
    }

    /// The map of the ROI's voxel box grown by `margin` voxels on every side (clipped to the
    /// grid).
    pub fn roi_map(&self, margin: usize) -> RoiMap {
        let grid = &self.perception.grid;
        let spec = grid.spec();
        let roi = grid.roi_box();
        let lo: [usize; 3] = std::array::from_fn(|a| roi.lo[a].saturating_sub(margin));
        let hi: [usize; 3] = std::array::from_fn(|a| (roi.hi[a] + margin).min(spec.dims[a]));
        let dims: [usize; 3] = std::array::from_fn(|a| hi[a] - lo[a]);
        let n = dims.iter().product();
        let mut map = RoiMap {
            origin_m: spec.centre_of(lo).into(),
            resolution_m: spec.resolution_m,
            dims,
            occupancy: Vec::with_capacity(n),
            semantic: Vec::with_capacity(n),
            observed: Vec::with_capacity(n),
            in_roi: Vec::with_capacity(n),
        };
        for i in lo[0]..hi[0] {
            for j in lo[1]..hi[1] {
                for k in lo[2]..hi[2] {
                    let v = [i, j, k];
                    map.occupancy.push(grid.occupancy_prob(v) as f32);
                    map.semantic.push(grid.semantic(v).1 as f32);
                    map.observed.push(grid.is_observed(v));
                    map.in_roi.push(grid.is_roi(v));
                }
            }
        }
        map
    }
}

/// Adds the external planner to [`NbvSet::Plan`].
pub struct ExternalPlannerPlugin {
    /// The planner's parameters.
    pub params: ExternalParams,
}

impl Plugin for ExternalPlannerPlugin {
    fn build(&self, app: &mut App) {
        app.insert_resource(ScoredMeasure(self.params.objective)).add_systems(
            Update,
            (plan_external.run_if(planning_needed), finish_external.run_if(last_view))
                .in_set(NbvSet::Plan)
                .in_set(PlannerSystems),
        );
    }
}

/// What the external planner's system writes besides its proposal: a warning when it has no
/// driver, and the stop a driver asks for.
#[derive(bevy::ecs::system::SystemParam)]
struct ExternalOutputs<'w> {
    out: ResMut<'w, PlannerOutput>,
    warnings: MessageWriter<'w, TrialWarning>,
    stop: Res<'w, StopSignal>,
}

/// Run condition: the view just taken is the trial's last.
fn last_view(view: Single<&nbv_sim::CurrentView>, budget: Res<nbv_sim::ViewBudget>) -> bool {
    view.index >= budget.0
}

/// Hands the trial's last view to the driver (nothing is planned from it).
fn finish_external(
    trial: Res<nbv_sim::Trial>,
    inputs: PlannerInputs,
    log: Res<TrialLog>,
    sensed: Sensed,
    driver: Option<NonSendMut<ExternalDriver>>,
    mut out: ResMut<PlannerOutput>,
) {
    let Some(mut driver) = driver else { return };
    let images = SensedImages { frame: &sensed.frame, detections: &sensed.detections };
    let mut last = PlanningView::new(&trial.0, &inputs, &log, &images, &mut out);
    driver.0.finish(&mut last);
}

/// What the view sensed: its frame and the detector's masks.
#[derive(bevy::ecs::system::SystemParam)]
struct Sensed<'w> {
    frame: Res<'w, SensorFrame>,
    detections: Res<'w, DetectionsThisView>,
}

fn plan_external(
    trial: Res<nbv_sim::Trial>,
    inputs: PlannerInputs,
    log: Res<TrialLog>,
    sensed: Sensed,
    driver: Option<NonSendMut<ExternalDriver>>,
    outputs: ExternalOutputs,
) {
    let ExternalOutputs { mut out, mut warnings, stop } = outputs;
    // After a stop (the driver's, or Ctrl-C) the app ends at the next tick's start and keeps the
    // views logged before it; a view sensed meanwhile is not the trial's, so nobody plans from it.
    if stop.requested() {
        return;
    }
    let Some(mut driver) = driver else {
        warnings.write(TrialWarning::Plugin {
            plugin: "external planner",
            message: format!(
                "view {}: no driver (the planner runs from the Python package); the trial stops",
                inputs.view.index
            ),
        });
        stop.0.store(true, std::sync::atomic::Ordering::Relaxed);
        return;
    };
    let images = SensedImages { frame: &sensed.frame, detections: &sensed.detections };
    let mut planning = PlanningView::new(&trial.0, &inputs, &log, &images, &mut out);
    let next = match driver.0.plan(&mut planning) {
        // A refused proposal is counted (by `reachable`, as the built-in planners' are) and the
        // camera stays for the next view.
        Proposal::Move(next) => planning.reachable(&next).is_ok().then_some(next),
        Proposal::Stay => None,
        Proposal::Stop => {
            stop.0.store(true, std::sync::atomic::Ordering::Relaxed);
            None
        }
    };
    out.proposal = next;
}

#[cfg(test)]
mod tests {
    use std::cell::RefCell;
    use std::rc::Rc;

    use super::*;
    use nalgebra::Vector3;
    use nbv_sim::config::{OccluderSide, PlannerSpec, RobotConfig};
    use nbv_sim::TrialResult;

    /// What a test driver saw: the views it planned from, and the one it finished with.
    #[derive(Default)]
    struct Seen {
        planned: Vec<usize>,
        finished: Vec<usize>,
        images: Vec<(usize, usize, usize)>,
    }

    /// Answers view k with `script(k, view)`, keeping what it saw.
    struct Scripted<F> {
        script: F,
        seen: Rc<RefCell<Seen>>,
    }

    impl<F: FnMut(usize, &mut PlanningView<'_>) -> Proposal + 'static> Driver for Scripted<F> {
        fn plan(&mut self, view: &mut PlanningView<'_>) -> Proposal {
            let mut seen = self.seen.borrow_mut();
            seen.planned.push(view.index());
            let images = view.images().expect("a sensed frame");
            assert_eq!(images.depth_m.len(), images.width * images.height);
            seen.images.push((images.width, images.height, images.nodes.len()));
            let map = view.roi_map(2);
            assert_eq!(map.occupancy.len(), map.dims.iter().product::<usize>());
            assert!(map.in_roi.iter().any(|r| *r) && map.in_roi.iter().any(|r| !r), "the ROI and a margin");
            drop(seen);
            (self.script)(view.index(), view)
        }

        fn finish(&mut self, view: &mut PlanningView<'_>) {
            self.seen.borrow_mut().finished.push(view.index());
        }
    }

    /// A trial of `views` views on the small occlusion scene, free camera, driven by `driver`
    /// (none: no driver inserted).
    fn trial(views: usize, driver: Option<Box<dyn Driver>>) -> TrialResult {
        let mut config = TrialConfig::occlusion(Some(OccluderSide::Top));
        config.camera = config.camera.downscaled(4);
        config.robot = RobotConfig::free_camera();
        config.views = views;
        config.planner = PlannerSpec::named(ExternalPlanner::NAME);
        let registry = nbv_sim::registry::PlannerRegistry::new().with::<ExternalPlanner>();
        let mut app = nbv_sim::free_camera_trial(config, &registry).unwrap();
        if let Some(driver) = driver {
            app.insert_non_send(ExternalDriver(driver));
        }
        nbv_sim::run_trial(&mut app).1.expect("a result")
    }

    #[test]
    fn a_drivers_moves_calls_refusals_and_stop_are_the_trials() {
        let seen = Rc::new(RefCell::new(Seen::default()));
        let script = |k: usize, view: &mut PlanningView<'_>| {
            let here = view.viewpoint();
            match k {
                0 => {
                    let query = UtilityQuery {
                        viewpoint: here,
                        measure: GainMeasure::RaySum,
                        gradient: false,
                        prior_margin_m: 0.0,
                    };
                    assert!(view.utility(&query).is_ok());
                    assert_eq!(view.utility_calls(), 1, "counted as it is made");
                    Proposal::Move(Viewpoint::new(here.camera_m + Vector3::new(0.0, 0.02, 0.0), here.target_m))
                }
                // Into the plant, outside V^C: refused, counted, and the camera stays.
                1 => Proposal::Move(Viewpoint::new(here.target_m, here.target_m + Vector3::new(0.1, 0.0, 0.0))),
                2 => Proposal::Stay,
                _ => Proposal::Stop,
            }
        };
        let result = trial(6, Some(Box::new(Scripted { script, seen: seen.clone() })));
        assert!(!result.completed, "the driver stopped it");
        let views = &result.views;
        assert_eq!(views.len(), 4, "views 0 ..= 3, the one the driver stopped at");
        let calls: Vec<u64> = views.iter().map(|v| v.utility_calls).collect();
        assert_eq!(calls, [0, 1, 1, 1]);
        let failures: Vec<u32> = views.iter().map(|v| v.motion_failures).collect();
        assert_eq!(failures, [0, 0, 1, 1]);
        let path: Vec<f64> = views.iter().map(|v| v.trajectory_m).collect();
        assert!((path[1] - 0.02).abs() < 1e-9 && path[3] == path[1], "one 2 cm move: {path:?}");
        let seen = seen.borrow();
        assert_eq!(seen.planned, [0, 1, 2, 3]);
        assert!(seen.finished.is_empty(), "a stopped trial has no last view to finish");
        assert!(seen.images.iter().all(|&(w, h, n)| w * h == n && n > 0), "{:?}", seen.images);
    }

    #[test]
    fn the_driver_finishes_with_the_last_view() {
        let seen = Rc::new(RefCell::new(Seen::default()));
        let result = trial(
            2,
            Some(Box::new(Scripted { script: |_, _: &mut PlanningView<'_>| Proposal::Stay, seen: seen.clone() })),
        );
        assert!(result.completed && result.warnings.is_empty(), "{:?}", result.warnings);
        assert_eq!((seen.borrow().planned.clone(), seen.borrow().finished.clone()), (vec![0, 1], vec![2]));
        assert!(result.views.iter().all(|v| v.trajectory_m == 0.0 && v.motion_failures == 0));
    }

    #[test]
    fn without_a_driver_the_trial_stops_at_its_first_planned_view_and_says_why() {
        let result = trial(3, None);
        assert!(!result.completed);
        assert_eq!(result.views.len(), 1, "view 0 only");
        assert_eq!(result.warnings.len(), 1, "{:?}", result.warnings);
        assert!(result.warnings[0].message.contains("no driver"), "{}", result.warnings[0]);
    }

    #[test]
    fn a_label_is_a_short_plain_name() {
        assert!(validate_label("my-planner_2.1+x").is_ok());
        for bad in ["", "has space", "ünïcode", &"x".repeat(65)] {
            assert!(validate_label(bad).is_err(), "{bad:?}");
        }
        let params = ExternalParams { label: "bad label".into(), ..ExternalParams::default() };
        assert_eq!(ExternalPlanner::validate(&params).unwrap_err().field, "label");
    }
}
