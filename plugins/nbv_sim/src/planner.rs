//! The planner API: what a planner plugin reads and writes.
//!
//! A planner is a Bevy plugin that adds its systems to [`crate::NbvSet::Plan`] with the run
//! condition [`planning_needed`]. It reads [`crate::Perception`] (the voxel grid), the tracks ([`crate::TrackedNodes`]),
//! the camera entity's [`crate::CurrentView`] and [`ViewConstraints`], and writes its proposal for the next view into
//! [`PlannerOutput`]. Utility evaluations go through [`PlannerOutput::evaluate`] so they are
//! counted (the paper's "ray-tracing calls").
//!
//! The camera is carried by something (the arm, or nothing in the free-camera mode) that may
//! not reach every viewpoint. Before proposing, a planner asks [`PlannerOutput::reachable`]
//! (which consults [`Reachability`] and counts each refusal as a motion failure) and reacts
//! within [`MAX_MOTION_TRIES`] tries: GradientNBV halves its step, SamplingNBV takes its next
//! best candidate, Random draws again.

use bevy::prelude::*;
use nalgebra::Vector3;

use nbv_core::camera::{CameraIntrinsics, Viewpoint};
use nbv_core::grid::{GridSpec, Roi, VoxelGrid};
use std::borrow::Borrow;

use nbv_core::tracker::{nearest, Track};
use nbv_core::utility::{GainMeasure, RequestKey, Utility, UtilityConfig, UtilityRequest};
use nbv_core::CoreError;

use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::{CurrentView, Perception, TrialSeed, ViewBudget};

pub use nbv_scene::region::{CAMERA_REGION_HALF_M, REGION_GAP_M};

/// Where viewpoints may go: p_c ∈ V^C (an axis-aligned box), p_t ∈ the ROI.
#[derive(Resource, Clone, Copy, Debug, PartialEq)]
pub struct ViewConstraints {
    /// Lower corner of V^C, metres.
    pub camera_min_m: Vector3<f64>,
    /// Upper corner of V^C, metres.
    pub camera_max_m: Vector3<f64>,
    /// The ROI (p_t's region).
    pub roi: Roi,
}

impl ViewConstraints {
    /// V^C as the box [`CAMERA_REGION_HALF_M`] around `start`, shrunk along each axis where it
    /// would reach into the grid box `grid` so that V^C ∩ V^T = ∅ with a [`REGION_GAP_M`] gap.
    pub fn around_start(start: &Viewpoint, grid: &GridSpec, roi: Roi) -> Self {
        Self::around_start_within(start, grid, roi, Vector3::from(CAMERA_REGION_HALF_M))
    }

    /// [`around_start`](Self::around_start) with V^C's half-extents `half_m` (metres) instead
    /// of [`CAMERA_REGION_HALF_M`].
    pub fn around_start_within(start: &Viewpoint, grid: &GridSpec, roi: Roi, half_m: Vector3<f64>) -> Self {
        let (lo, hi) = nbv_scene::region::camera_region(&start.camera_m, &grid.min_m, &grid.max_m(), &half_m);
        Self { camera_min_m: lo, camera_max_m: hi, roi }
    }

    /// Projects a viewpoint onto the constraints (p_c into V^C, p_t into the ROI).
    pub fn project(&self, v: &Viewpoint) -> Viewpoint {
        let c = Vector3::from_fn(|k, _| v.camera_m[k].clamp(self.camera_min_m[k], self.camera_max_m[k]));
        Viewpoint::new(c, self.roi.clamp(&v.target_m))
    }

    /// Checks that a viewpoint is finite and satisfies the constraints (1 µm tolerance).
    pub fn check(&self, v: &Viewpoint) -> Result<(), CoreError> {
        v.validate()?;
        let eps = 1e-6;
        let inside =
            (0..3).all(|k| v.camera_m[k] >= self.camera_min_m[k] - eps && v.camera_m[k] <= self.camera_max_m[k] + eps);
        if !inside {
            return Err(CoreError::InvalidViewpoint(format!(
                "camera {:?} is outside the camera region V^C [{:?}, {:?}]",
                v.camera_m.as_slice(),
                self.camera_min_m.as_slice(),
                self.camera_max_m.as_slice()
            )));
        }
        if (self.roi.clamp(&v.target_m) - v.target_m).norm() > eps {
            return Err(CoreError::InvalidViewpoint(format!("target {:?} is outside the ROI", v.target_m.as_slice())));
        }
        Ok(())
    }
}

/// Most proposals a planner tries per view before it keeps the current viewpoint.
pub const MAX_MOTION_TRIES: usize = 5;

pub use nbv_core::motion::{Contact, InvalidMotion, MotionFailure, OutOfReach, PathPoint, Unreachable};

/// Answers whether the camera can move from where it is to a viewpoint.
pub trait MotionCheck: Send + Sync + 'static {
    /// `Ok` when the camera's carrier can move it to `view` now.
    fn check(&self, view: &Viewpoint) -> Result<(), MotionFailure>;

    /// True when the carrier can hold the camera at `view` at all, wherever it stands now: a
    /// pose of its own there that is free of collisions, whatever path leads to it. A property
    /// of the carrier and the scene, so the same for every start (by default [`Self::check`],
    /// right for a carrier whose reach does not depend on where it is).
    fn can_hold(&self, view: &Viewpoint) -> bool {
        self.check(view).is_ok()
    }
}

/// The free camera: every finite viewpoint is reachable.
struct FreeCamera;

impl MotionCheck for FreeCamera {
    fn check(&self, view: &Viewpoint) -> Result<(), MotionFailure> {
        view.validate().map_err(|e| MotionFailure::Invalid(InvalidMotion::Viewpoint(e)))
    }
}

/// The motion check in use (a resource; the arm plugin replaces the free camera's).
#[derive(Resource, Clone)]
pub struct Reachability(pub Arc<dyn MotionCheck>);

impl Default for Reachability {
    fn default() -> Self {
        Self(Arc::new(FreeCamera))
    }
}

/// The gain measure the trial's planner optimises (a planner plugin inserts it; default: the
/// paper's ray sum). Each view's recorded utility and gain image are scored with it, so the
/// recording shows what the planner saw.
#[derive(Resource, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ScoredMeasure(pub GainMeasure);

/// What the planner proposes this tick, and what it did to get there.
#[derive(Resource, Default, Debug, Clone)]
pub struct PlannerOutput {
    /// The next viewpoint ξ_{k+1}; `None` keeps the current one.
    pub proposal: Option<Viewpoint>,
    /// Utility evaluations made this tick.
    pub utility_calls: u64,
    /// Gradient ∂I_s/∂ξ at the current view, when the planner computed one.
    pub gradient: Option<nalgebra::Vector6<f64>>,
    /// Evaluated or drawn candidates with their utility (`NaN` when not evaluated).
    pub candidates: Vec<(Viewpoint, f64)>,
    /// Utility of the current view, when the planner computed it.
    pub current_utility: Option<f64>,
    /// Proposals refused by the motion check this tick.
    pub motion_failures: u32,
    /// The last refusal's reason.
    pub last_motion_failure: Option<MotionFailure>,
    /// Every evaluation made this tick (without a gain image) under its request's key: the
    /// next view's score is one of them when the planner evaluated the view it proposed
    /// (see [`PlannerOutput::evaluated`]).
    pub evaluations: Vec<(RequestKey, Utility)>,
}

impl PlannerOutput {
    /// Evaluates what `request` asks (value or value and gradient, ray sum or voxel gain) and
    /// counts the call.
    pub fn evaluate_with(&mut self, request: UtilityRequest) -> Result<Utility, CoreError> {
        let what = match (request.gradient, request.measure) {
            (true, GainMeasure::RaySum) => "utility + gradient",
            (false, GainMeasure::RaySum) => "utility value",
            (true, GainMeasure::VoxelGain | GainMeasure::VoxelGainChord) => "voxel gain + gradient",
            (false, GainMeasure::VoxelGain | GainMeasure::VoxelGainChord) => "voxel gain value",
        };
        let u = self.counted(what, request.viewpoint, || request.evaluate().map(|e| e.utility))?;
        if !request.gain_image {
            self.evaluations.push((request.key(), u));
        }
        Ok(u)
    }

    /// The result of an evaluation made this tick whose request had this key: the same bits
    /// as evaluating it again, as long as the map has not changed (the key holds its version).
    pub fn evaluated(&self, key: &RequestKey) -> Option<&Utility> {
        self.evaluations.iter().find(|(k, _)| k == key).map(|(_, u)| u)
    }

    /// Evaluates the utility and its gradient at `view` and counts the call.
    pub fn evaluate(
        &mut self,
        grid: &VoxelGrid,
        camera: &CameraIntrinsics,
        view: &Viewpoint,
        config: &UtilityConfig,
    ) -> Result<Utility, CoreError> {
        self.evaluate_with(UtilityRequest::new(grid, camera, view, config))
    }

    /// Evaluates only the utility's value at `view` (no gradient, same value; see
    /// [`UtilityRequest::value_only`]) and counts the call.
    pub fn evaluate_value(
        &mut self,
        grid: &VoxelGrid,
        camera: &CameraIntrinsics,
        view: &Viewpoint,
        config: &UtilityConfig,
    ) -> Result<Utility, CoreError> {
        self.evaluate_with(UtilityRequest::new(grid, camera, view, config).value_only())
    }

    /// Counts one utility call and logs its cost.
    fn counted(
        &mut self,
        what: &str,
        view: &Viewpoint,
        call: impl FnOnce() -> Result<Utility, CoreError>,
    ) -> Result<Utility, CoreError> {
        self.utility_calls += 1;
        let started = std::time::Instant::now();
        let u = call()?;
        debug!(
            "{what} {:.4} at {view:?}: {} of {} rays marched, {} samples, {:.1} ms",
            u.value,
            u.rays_marched,
            u.rays,
            u.samples,
            started.elapsed().as_secs_f64() * 1e3
        );
        Ok(u)
    }

    /// Asks whether the camera can move to `view`; a refusal is counted as a motion failure.
    pub fn reachable(&mut self, reach: &Reachability, view: &Viewpoint) -> bool {
        self.reach(reach, view).is_ok()
    }

    /// Asks the carrier whether the camera can move to `view`, and why not; a refusal is
    /// counted as a motion failure and kept as [`Self::last_motion_failure`].
    pub fn reach(&mut self, reach: &Reachability, view: &Viewpoint) -> Result<(), MotionFailure> {
        reach.0.check(view).inspect_err(|e| {
            debug!("motion check refused {view:?}: {e}");
            self.motion_failures += 1;
            self.last_motion_failure = Some(e.clone());
        })
    }
}

/// What every planner reads: the utility's settings, the current view, the map and tracks, the
/// constraints and the carrier's answer to "can the camera go there?". Planner systems take it
/// as one parameter and add their own state and [`PlannerOutput`].
#[derive(bevy::ecs::system::SystemParam)]
pub struct PlannerInputs<'w, 's> {
    /// The utility's settings (the trial's).
    pub utility: Res<'w, crate::UtilitySettings>,
    /// The view just taken (the camera entity's).
    pub view: Single<'w, 's, &'static CurrentView>,
    /// The camera (its intrinsics).
    pub sensor: Single<'w, 's, &'static crate::SensorCamera>,
    /// The voxel grid.
    pub perception: Res<'w, Perception>,
    /// The tracked nodes.
    pub tracked: crate::TrackedNodes<'w, 's>,
    /// V^C and the ROI.
    pub constraints: Res<'w, ViewConstraints>,
    /// The carrier's motion check.
    pub reach: Res<'w, Reachability>,
}

/// True while a supervisor (a whole-plant scan between its nodes) chooses the next view itself:
/// the planner systems do not run ([`planning_needed`] is false). The supervisor sets it in
/// [`crate::SupervisorSystems`] every view tick; a trial never sets it.
#[derive(Resource, Default, Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlannerSuspended(pub bool);

/// The ROI (and with it the grid and [`ViewConstraints`]) changed before this tick's planning:
/// planners drop the state they keep for one ROI (a step size, a momentum).
#[derive(Message, Debug, Clone, Copy)]
pub struct RoiChanged {
    /// The new ROI.
    pub roi: Roi,
}

/// Run condition: true on every tick except the last view's (nothing left to plan) and those a
/// supervisor plans ([`PlannerSuspended`]).
pub fn planning_needed(view: Single<&CurrentView>, budget: Res<ViewBudget>, suspended: Res<PlannerSuspended>) -> bool {
    view.index < budget.0 && !suspended.0
}

/// The tracker's track of the target: the one nearest the ROI centre and inside the ROI.
pub fn target_track<'a, T: Borrow<Track>>(tracks: &'a [T], roi: &Roi) -> Option<&'a Track> {
    nearest(tracks, &roi.centre_m, roi.edge_m * 0.5 * 3f64.sqrt()).filter(|t| roi.contains(&t.mean_m))
}

/// A planner's own random stream, seeded from the trial seed and the planner's tag
/// ([`nbv_core::seed::planner`]), so planners never share (and perturb) each other's draws.
pub fn planner_rng(trial_seed: u64, planner_tag: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(nbv_core::seed::planner(trial_seed, planner_tag))
}

/// The random stream of the trial's planner: seeded by the planner registry from the trial's
/// seed and the planner's [`crate::registry::Planner::SEED_TAG`] (with [`planner_rng`]), so a
/// planner that draws reads it and writes no seeding of its own. A planner plugin added without
/// the registry needs [`PlannerRngPlugin`] beside it.
#[derive(Resource)]
pub struct PlannerRng(pub ChaCha8Rng);

/// Seeds [`PlannerRng`] from the trial with the planner's tag, once the app runs (so it may be
/// added before or after the sim's plugin).
pub struct PlannerRngPlugin {
    /// The planner's seed tag.
    pub tag: u64,
}

impl Plugin for PlannerRngPlugin {
    fn build(&self, app: &mut App) {
        let tag = self.tag;
        app.add_systems(Startup, move |seed: Res<TrialSeed>, mut commands: Commands| {
            commands.insert_resource(PlannerRng(planner_rng(seed.0, tag)));
        });
    }
}

/// The scene's ground truth, for an oracle alone: the registry adds [`GroundTruthSeatPlugin`],
/// which inserts this resource, only for a planner that declares
/// [`crate::registry::Planner::READS_GROUND_TRUTH`], so no other planner's system can read it.
/// It cannot be made outside this crate.
#[derive(Resource, Clone)]
pub struct GroundTruthSeat(std::sync::Arc<crate::scene::SceneTruth>);

impl GroundTruthSeat {
    /// The trial's scene: its parts' geometry, its nodes and the target.
    pub fn truth(&self) -> &crate::scene::SceneTruth {
        &self.0
    }
}

/// Inserts [`GroundTruthSeat`] from the trial's scene once the app runs; the registry adds it
/// beside an oracle's plugin.
pub(crate) struct GroundTruthSeatPlugin;

impl Plugin for GroundTruthSeatPlugin {
    fn build(&self, app: &mut App) {
        app.add_systems(Startup, |scene: Res<crate::scene::Scene>, mut commands: Commands| {
            commands.insert_resource(GroundTruthSeat(scene.0.clone()));
        });
    }
}

/// The paper's ascent step size α (§IV-D: 0.065), in m² per bit of mean gain per ROI ray.
pub const PAPER_STEP_SIZE: f64 = 0.065;

/// The paper's ascent step α ∂f/∂ξ on the mean gain per ROI ray f, before the cap
/// ([`cap_step`]) and the projection: GradientNBV's step, and ScreenedNBV's gradient probe.
/// `u` is the utility evaluated with `measure` on `grid`, with the trial's `settings`, and
/// `step_size_m2_per_bit` is α ([`PAPER_STEP_SIZE`]).
///
/// For the ray sum, f is I_s over the rays that can see the ROI (held fixed for the step). For
/// the voxel gain, f is G per ROI voxel times the samples a ray takes across the ROI: equal to
/// I_s per ROI ray on a clear ROI seen face on, so α keeps its meaning for both.
pub fn ascent_step(
    u: &Utility,
    measure: GainMeasure,
    grid: &VoxelGrid,
    settings: &UtilityConfig,
    step_size_m2_per_bit: f64,
) -> nalgebra::Vector6<f64> {
    let per_ray = match measure {
        GainMeasure::RaySum => 1.0 / u.roi_rays.max(1) as f64,
        GainMeasure::VoxelGain | GainMeasure::VoxelGainChord => {
            let samples_across = grid.roi().edge_m / settings.sample_spacing_m();
            samples_across / grid.roi_box().len().max(1) as f64
        }
    };
    u.gradient.map(|x| step_size_m2_per_bit * x * per_ray)
}

/// Scales the camera part (`step[0..3]`) and the target part (`step[3..6]`) of a step in ξ so
/// that neither is longer than `max_m` (paper §IV-D's cap on a gradient step).
pub fn cap_step(step: &mut nalgebra::Vector6<f64>, max_m: f64) {
    for part in [0usize, 3] {
        let mut part = step.fixed_rows_mut::<3>(part);
        let n = part.norm();
        if n > max_m {
            part *= max_m / n;
        }
    }
}

/// A point drawn uniformly from the ball of `radius_m` around `centre`.
pub fn uniform_in_ball(rng: &mut impl Rng, centre: &Vector3<f64>, radius_m: f64) -> Vector3<f64> {
    loop {
        let v = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
        if v.norm_squared() <= 1.0 {
            return centre + v * radius_m;
        }
    }
}

/// The lattice of `n` points per axis over V^C (its corners included; x fastest, then y, then
/// z): the fixed pattern's and the oracle's candidate camera positions.
pub fn camera_region_lattice(constraints: &ViewConstraints, n: usize) -> Vec<Vector3<f64>> {
    let (lo, hi) = (constraints.camera_min_m, constraints.camera_max_m);
    let at = |k: usize, i: usize| {
        if n > 1 {
            lo[k] + (hi[k] - lo[k]) * i as f64 / (n - 1) as f64
        } else {
            0.5 * (lo[k] + hi[k])
        }
    };
    let mut points = Vec::with_capacity(n * n * n);
    for iz in 0..n {
        for iy in 0..n {
            for ix in 0..n {
                points.push(Vector3::new(at(0, ix), at(1, iy), at(2, iz)));
            }
        }
    }
    points
}

/// The paper's local-candidate radius (§V: 0.1 m): how far from the current p_c and p_t
/// SamplingNBV and the Random baseline draw their candidates ([`draw_candidate`]).
pub const PAPER_CANDIDATE_RADIUS_M: f64 = 0.1;

/// A local candidate (paper §V): p_c and p_t each uniform within `radius_m` of the current ones,
/// projected onto the constraints.
pub fn draw_candidate(
    rng: &mut impl Rng,
    current: &Viewpoint,
    constraints: &ViewConstraints,
    radius_m: f64,
) -> Viewpoint {
    let v = Viewpoint::new(
        uniform_in_ball(rng, &current.camera_m, radius_m),
        uniform_in_ball(rng, &current.target_m, radius_m),
    );
    constraints.project(&v)
}

/// The current view with p_t moved to the target track's estimate once the tracker has one
/// (paper §IV-E: the target node's position is assigned to p_t), kept inside the ROI.
pub fn anchored_view<T: Borrow<Track>>(current: &Viewpoint, tracks: &[T], constraints: &ViewConstraints) -> Viewpoint {
    match target_track(tracks, &constraints.roi) {
        Some(t) => constraints.project(&Viewpoint::new(current.camera_m, t.mean_m)),
        None => constraints.project(current),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_region_stays_out_of_the_grid() {
        let roi = Roi { centre_m: Vector3::new(0.6, 0.0, 1.0), edge_m: 0.06 };
        let grid = GridSpec::paper_default(roi.centre_m);
        let start = Viewpoint::new(roi.centre_m + Vector3::new(-0.35, 0.0, 0.0), roi.centre_m);
        let c = ViewConstraints::around_start(&start, &grid, roi);
        assert!(c.camera_max_m.x <= grid.min_m.x - REGION_GAP_M + 1e-12);
        assert!(c.check(&start).is_ok());
        let far = Viewpoint::new(Vector3::new(0.6, 0.0, 1.0), roi.centre_m + Vector3::new(0.1, 0.0, 0.0));
        assert!(c.check(&far).is_err());
        let p = c.project(&far);
        assert!(c.check(&p).is_ok());
        let nan = Viewpoint::new(Vector3::new(f64::NAN, 0.0, 0.0), roi.centre_m);
        assert!(c.check(&nan).is_err());
        // The lattice spans V^C corner to corner, x fastest, and stays inside it.
        let l = camera_region_lattice(&c, 3);
        assert_eq!(l.len(), 27);
        assert_eq!((l[0], l[26]), (c.camera_min_m, c.camera_max_m));
        assert_eq!(l[1].x, 0.5 * (c.camera_min_m.x + c.camera_max_m.x));
        assert!(l.iter().all(|p| c.check(&Viewpoint::new(*p, roi.centre_m)).is_ok()));
    }
}
