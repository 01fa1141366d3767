//! # planner_random
//!
//! The paper's Random baseline (§V): one local candidate, p_c and p_t each uniform within 0.1 m
//! of the current ones and projected onto the constraints, taken without evaluating it. When
//! the arm cannot take it, another is drawn, up to [`MAX_MOTION_TRIES`] draws.

use bevy::prelude::*;
use rand_chacha::ChaCha8Rng;

use nbv_sim::planner::{
    anchored_view, draw_candidate, planner_rng, planning_needed, PlannerInputs, PlannerOutput, MAX_MOTION_TRIES,
};
use nbv_sim::registry::{NoParams, Planner};
use nbv_sim::{NbvSet, PlannerSystems, Trial};

/// Sampling radius around the current p_c and p_t, metres (paper: 0.1).
pub const RADIUS_M: f64 = 0.1;

/// Tag of the random planner's stream ("RAND").
pub const SEED_TAG: u64 = 0x5241_4E44;

/// The Random baseline as the app registers it (`"planner": "random"`).
pub struct RandomPlanner;

impl Planner for RandomPlanner {
    const NAME: &'static str = "random";
    const DISPLAY_NAME: &'static str = "Random";
    const SUMMARY: &'static str = "Random: one local candidate, no utility call";
    const SEED_TAG: Option<u64> = Some(SEED_TAG);
    const RUNS_BY_DEFAULT: bool = true;
    type Params = NoParams;
    type Plugin = RandomPlannerPlugin;

    fn plugin(_: NoParams) -> RandomPlannerPlugin {
        RandomPlannerPlugin
    }
}

/// Adds the random planner.
pub struct RandomPlannerPlugin;

/// The planner's random stream.
#[derive(Resource)]
struct RandomState(ChaCha8Rng);

impl Plugin for RandomPlannerPlugin {
    fn build(&self, app: &mut App) {
        app.add_systems(Startup, seed_random)
            .add_systems(Update, plan_random.in_set(NbvSet::Plan).in_set(PlannerSystems).run_if(planning_needed));
    }
}

/// Seeds the planner's stream from the trial's seed, once the app runs (so the plugin may be
/// added before or after the sim's).
fn seed_random(trial: Res<Trial>, mut commands: Commands) {
    commands.insert_resource(RandomState(planner_rng(trial.0.seed, SEED_TAG)));
}

fn plan_random(inputs: PlannerInputs, mut state: ResMut<RandomState>, mut out: ResMut<PlannerOutput>) {
    let PlannerInputs { view, perception, constraints, reach, .. } = inputs;
    let current = anchored_view(&view.view, &perception.tracker, &constraints);
    for _ in 0..MAX_MOTION_TRIES {
        let candidate = draw_candidate(&mut state.0, &current, &constraints, RADIUS_M);
        out.candidates.push((candidate, f64::NAN));
        if out.reachable(&reach, &candidate) {
            out.proposal = Some(candidate);
            return;
        }
    }
}
