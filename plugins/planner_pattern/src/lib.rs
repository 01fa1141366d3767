//! # planner_pattern
//!
//! The fixed pattern: a floor for the planners. It never reads the map, the tracks or the
//! images and makes no utility call; its views depend on the trial's constraints alone.
//!
//! **The rule** (fixed before any result was seen):
//! - Candidate camera positions: an 11 × 11 × 11 lattice over the camera region V^C
//!   ([`camera_region_lattice`]); the camera always looks at the ROI centre.
//! - [`FixedPattern`] (`pattern`, moves anywhere in V^C): at the first view it picks as many
//!   positions as the trial has views left, one at a time, each maximising the smallest angle
//!   it subtends at the ROI centre with the start and with those picked before it (greedy
//!   farthest point, [`spread::spread`]). It visits them along the shortest open path from
//!   the start ([`spread::short_order`]).
//! - [`LocalPattern`] (`pattern_local`, moves of at most `max_move_m`, by default the paper's
//!   0.1 m local radius, which bounds SamplingNBV's, ScreenedNBV's and Random's moves): at each
//!   view, of the lattice positions within `max_move_m` of the camera, the one of greatest
//!   smallest angle at the ROI centre to every position the camera has been at.
//! - A position the camera's carrier refuses is replaced by the nearest lattice position (the
//!   anywhere pattern) or the next of the ranking (the local one), up to
//!   [`MAX_MOTION_TRIES`] tries; then the camera stays.

pub mod spread;

use bevy::prelude::*;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use nbv_core::camera::Viewpoint;
use nbv_core::grid::Roi;
use nbv_sim::planner::{
    camera_region_lattice, planning_needed, PlannerOutput, Reachability, ViewConstraints, MAX_MOTION_TRIES,
    PAPER_CANDIDATE_RADIUS_M,
};
use nbv_sim::registry::{NoParams, Planner, Reference};
use nbv_sim::{ConfigError, CurrentView, NbvSet, PlannerSystems, ViewBudget};

/// The pattern moving anywhere in V^C, as the app registers it (`"planner": "pattern"`).
pub struct FixedPattern;

impl Planner for FixedPattern {
    const NAME: &'static str = "pattern";
    const DISPLAY_NAME: &'static str = "FixedPattern";
    const SUMMARY: &'static str =
        "Map-blind floor: views spread over the camera region by angle at the ROI, visited along the shortest path; no utility call";
    const SEED_TAG: Option<u64> = None;
    const RUNS_BY_DEFAULT: bool = true;
    const REFERENCE_FOR: &'static [Reference] = &[Reference::Floor];
    type Params = NoParams;
    type Plugin = PatternPlugin;

    fn plugin(_: NoParams) -> PatternPlugin {
        PatternPlugin { max_move_m: None }
    }
}

/// The pattern limited to short moves, as the app registers it (`"planner": "pattern_local"`).
pub struct LocalPattern;

/// [`LocalPattern`]'s parameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LocalPatternParams {
    /// The longest camera move per view, metres (default: the paper's local radius, 0.1 m).
    pub max_move_m: f64,
}

impl Default for LocalPatternParams {
    fn default() -> Self {
        Self { max_move_m: PAPER_CANDIDATE_RADIUS_M }
    }
}

impl Planner for LocalPattern {
    const NAME: &'static str = "pattern_local";
    const DISPLAY_NAME: &'static str = "FixedPattern 0.1 m";
    const SUMMARY: &'static str =
        "Map-blind floor at the local planners' motion: each move of at most 0.1 m, away from the views taken; no utility call";
    const SEED_TAG: Option<u64> = None;
    const RUNS_BY_DEFAULT: bool = true;
    const REFERENCE_FOR: &'static [Reference] = &[Reference::LocalFloor];
    type Params = LocalPatternParams;
    type Plugin = PatternPlugin;

    fn plugin(params: LocalPatternParams) -> PatternPlugin {
        PatternPlugin { max_move_m: Some(params.max_move_m) }
    }

    fn validate(params: &LocalPatternParams) -> Result<(), ConfigError> {
        ConfigError::require_positive("max_move_m", params.max_move_m)
    }
}

/// Adds the fixed pattern to [`NbvSet::Plan`].
pub struct PatternPlugin {
    /// The longest camera move per view, metres; `None` moves anywhere in V^C.
    pub max_move_m: Option<f64>,
}

impl Plugin for PatternPlugin {
    fn build(&self, app: &mut App) {
        app.insert_resource(PatternSettings { max_move_m: self.max_move_m })
            .init_resource::<PatternState>()
            .add_systems(Update, plan_pattern.in_set(NbvSet::Plan).in_set(PlannerSystems).run_if(planning_needed));
    }
}

/// The pattern's settings (its plugin's).
#[derive(Resource, Clone, Copy, Debug)]
struct PatternSettings {
    max_move_m: Option<f64>,
}

/// What the pattern keeps between views, for one ROI.
#[derive(Resource, Default, Debug)]
struct PatternState {
    /// The ROI and V^C the pattern was laid out for (a whole-plant scan swaps them).
    laid_out_for: Option<(Roi, Vector3<f64>, Vector3<f64>)>,
    /// The lattice over V^C.
    lattice: Vec<Vector3<f64>>,
    /// The positions to visit, in order (the anywhere pattern).
    plan: Vec<Vector3<f64>>,
    /// The view index at which the plan was laid out.
    first_view: usize,
    /// Every camera position taken since then.
    seen: Vec<Vector3<f64>>,
}

/// What the pattern reads: where the camera is, the constraints, the view budget and the
/// carrier's motion check; no map, no tracks, no images.
#[derive(bevy::ecs::system::SystemParam)]
struct PatternInputs<'w, 's> {
    settings: Res<'w, PatternSettings>,
    view: Single<'w, 's, &'static CurrentView>,
    constraints: Res<'w, ViewConstraints>,
    budget: Res<'w, ViewBudget>,
    reach: Res<'w, Reachability>,
}

fn plan_pattern(inputs: PatternInputs, mut state: ResMut<PatternState>, mut out: ResMut<PlannerOutput>) {
    let PatternInputs { settings, view, constraints, budget, reach } = inputs;
    let current = view.view.camera_m;
    let centre = constraints.roi.centre_m;
    let region = (constraints.roi, constraints.camera_min_m, constraints.camera_max_m);
    if state.laid_out_for != Some(region) {
        let lattice = camera_region_lattice(&constraints, spread::LATTICE_POINTS_PER_AXIS);
        let plan = match settings.max_move_m {
            None => {
                let left = budget.0.saturating_sub(view.index);
                spread::short_order(&current, &spread::spread(&current, &centre, &lattice, left))
            }
            Some(_) => Vec::new(),
        };
        *state = PatternState { laid_out_for: Some(region), lattice, plan, first_view: view.index, seen: Vec::new() };
    }
    if state.seen.last() != Some(&current) {
        state.seen.push(current);
    }
    let tries: Vec<Vector3<f64>> = match settings.max_move_m {
        None => {
            let Some(&goal) = state.plan.get(view.index - state.first_view) else { return };
            // The goal, then the lattice positions nearest it.
            let mut near = state.lattice.clone();
            near.sort_by(|a, b| (a - goal).norm().total_cmp(&(b - goal).norm()));
            std::iter::once(goal).chain(near.into_iter().filter(|p| *p != goal)).take(MAX_MOTION_TRIES).collect()
        }
        Some(max_move_m) => spread::local_ranked(&current, &centre, &state.lattice, &state.seen, max_move_m)
            .into_iter()
            .take(MAX_MOTION_TRIES)
            .collect(),
    };
    for p in tries {
        let candidate = Viewpoint::new(p, centre);
        out.candidates.push((candidate, f64::NAN));
        if out.reachable(&reach, &candidate) {
            out.proposal = Some(candidate);
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_local_pattern_checks_its_move() {
        assert!(LocalPattern::validate(&LocalPatternParams { max_move_m: 0.0 }).is_err());
        assert!(LocalPattern::validate(&LocalPatternParams::default()).is_ok());
        let read: LocalPatternParams = serde_json::from_str(r#"{"max_move_m": 0.05}"#).unwrap();
        assert_eq!(read.max_move_m, 0.05);
        assert!(serde_json::from_str::<LocalPatternParams>(r#"{"max_move": 0.05}"#).is_err());
    }
}
