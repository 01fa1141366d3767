//! # planner_sampling
//!
//! SamplingNBV (paper §V): N_c = 10 local candidates (`candidates`), p_c and p_t each uniform
//! within 0.1 m of the current ones and projected onto the constraints; I_s is evaluated for each
//! (N_c utility calls per view) and the best one is taken. With `objective: voxel_gain` (or
//! `voxel_gain_chord`) the candidates are ranked by the voxel gain G instead (an ablation: does the objective alone
//! change SamplingNBV?). When the arm cannot take it (unreachable or colliding), the next best is
//! tried, down the ranking; when none can be taken the camera stays.

use bevy::prelude::*;

use nbv_core::utility::UtilityRequest;
use nbv_sim::planner::{
    anchored_view, draw_candidate, planning_needed, PlannerInputs, PlannerOutput, PlannerRng, ScoredMeasure,
};
use nbv_sim::registry::Planner;
use nbv_sim::{NbvSet, PlannerSystems};

mod params;
pub use nbv_core::utility::GainMeasure;
pub use params::SamplingParams;

/// Tag of SamplingNBV's random stream ("SAMP").
pub const SEED_TAG: u64 = 0x5341_4D50;

/// SamplingNBV as the app registers it (`"planner": {"sampling": {…}}`).
pub struct SamplingNbv;

impl Planner for SamplingNbv {
    const NAME: &'static str = "sampling";
    const DISPLAY_NAME: &'static str = "SamplingNBV";
    const SUMMARY: &'static str = "SamplingNBV: best of 10 local candidates, 10 utility calls per view";
    const SEED_TAG: Option<u64> = Some(SEED_TAG);
    const RUNS_BY_DEFAULT: bool = true;
    const REFERENCE_FOR: &'static [nbv_sim::registry::Reference] =
        &[nbv_sim::registry::Reference::Coverage, nbv_sim::registry::Reference::Diagnosed];
    type Params = SamplingParams;
    type Plugin = SamplingPlannerPlugin;

    fn plugin(params: SamplingParams) -> SamplingPlannerPlugin {
        SamplingPlannerPlugin { params }
    }

    fn validate(params: &SamplingParams) -> Result<(), nbv_sim::ConfigError> {
        params.validate()
    }
}

/// Candidates per view by default (paper: N_c = 10).
pub const CANDIDATES: usize = 10;
/// Sampling radius around the current p_c and p_t, metres: the paper's.
pub const RADIUS_M: f64 = nbv_sim::planner::PAPER_CANDIDATE_RADIUS_M;

/// Adds SamplingNBV with its parameters.
#[derive(Default)]
pub struct SamplingPlannerPlugin {
    /// The planner's parameters.
    pub params: SamplingParams,
}

#[derive(Resource)]
struct SamplingState {
    params: SamplingParams,
}

impl Plugin for SamplingPlannerPlugin {
    fn build(&self, app: &mut App) {
        // The candidates' random stream is the registry's `PlannerRng`, seeded with `SEED_TAG`.
        app.insert_resource(ScoredMeasure(self.params.objective))
            .insert_resource(SamplingState { params: self.params })
            .add_systems(Update, plan_sampling.in_set(NbvSet::Plan).in_set(PlannerSystems).run_if(planning_needed));
    }
}

fn plan_sampling(
    inputs: PlannerInputs,
    state: Res<SamplingState>,
    mut rng: ResMut<PlannerRng>,
    mut out: ResMut<PlannerOutput>,
) {
    let PlannerInputs { utility, view, sensor, perception, tracked, constraints, reach } = inputs;
    let current = anchored_view(&view.view, &tracked.tracks(), &constraints);
    for _ in 0..state.params.candidates {
        let c = draw_candidate(&mut rng.0, &current, &constraints, RADIUS_M);
        let request = UtilityRequest::new(&perception.grid, &sensor.intrinsics, &c, &utility.0).value_only();
        let gain = match out.evaluate_with(request.with_measure(state.params.objective)) {
            Ok(u) => u.gain_bits,
            Err(e) => {
                warn!("sampling: candidate {c:?} could not be evaluated: {e}");
                continue;
            }
        };
        out.candidates.push((c, gain));
    }
    // Best first; the sort is stable, so ties keep the earlier candidate (deterministic).
    let mut ranked = out.candidates.clone();
    ranked.sort_by(|a, b| b.1.total_cmp(&a.1));
    out.proposal = ranked.into_iter().map(|(c, _)| c).find(|c| out.reachable(&reach, c));
}
