//! # planner_sampling
//!
//! SamplingNBV (paper §V): N_c = 10 local candidates (`candidates`), p_c and p_t each uniform
//! within 0.1 m of the current ones and projected onto the constraints; I_s is evaluated for each
//! (N_c utility calls per view) and the best one is taken. With `objective: voxel_gain` (or
//! `voxel_gain_chord`) the candidates are ranked by the voxel gain G instead (an ablation: does the objective alone
//! change SamplingNBV?). When the arm cannot take it (unreachable or colliding), the next best is
//! tried, down the ranking; when none can be taken the camera stays.

use bevy::prelude::*;

use nbv_core::camera::Viewpoint;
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
    let candidates = out.candidates.clone();
    let proposal = best_reachable(&candidates, |c| out.reachable(&reach, c));
    out.proposal = proposal;
}

/// The best candidate the carrier can take: `candidates` (viewpoint, gain) ranked by gain, best
/// first, and offered to `reachable` in that order until one is taken. The sort is stable, so
/// ties keep the earlier candidate and the choice is deterministic.
fn best_reachable(candidates: &[(Viewpoint, f64)], mut reachable: impl FnMut(&Viewpoint) -> bool) -> Option<Viewpoint> {
    let mut ranked = candidates.to_vec();
    ranked.sort_by(|a, b| b.1.total_cmp(&a.1));
    ranked.into_iter().map(|(c, _)| c).find(|c| reachable(c))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;
    use nbv_sim::config::{OccluderSide, PlannerSpec, RobotConfig, TrialConfig};

    fn at(y: f64) -> Viewpoint {
        Viewpoint::new(Vector3::new(0.0, y, 1.0), Vector3::new(0.5, 0.0, 1.0))
    }

    #[test]
    fn the_best_candidate_the_carrier_takes_wins_and_ties_keep_the_earlier() {
        let (a, b, c, d) = (at(0.0), at(0.1), at(0.2), at(0.3));
        let candidates = [(a, 1.0), (b, 3.0), (c, 3.0), (d, 2.0)];
        assert_eq!(best_reachable(&candidates, |_| true), Some(b));
        let mut asked = Vec::new();
        let none = best_reachable(&candidates, |v| {
            asked.push(*v);
            false
        });
        assert_eq!(none, None, "nothing the carrier takes: the camera stays");
        assert_eq!(asked, vec![b, c, d, a], "offered best first, the tie in draw order");
        assert_eq!(best_reachable(&candidates, |v| *v != b), Some(c));
        assert_eq!(best_reachable(&candidates, |v| *v == a), Some(a));
    }

    /// A three-view trial on the small occlusion scene, free camera, `candidates` per view.
    fn trial(candidates: usize, seed: u64) -> nbv_sim::TrialResult {
        let mut config = TrialConfig::occlusion(Some(OccluderSide::Top));
        config.camera = config.camera.downscaled(4);
        config.robot = RobotConfig::free_camera();
        config.views = 3;
        config.seed = seed;
        config.planner = PlannerSpec::with_params("sampling", serde_json::json!({ "candidates": candidates }));
        let registry = nbv_sim::registry::PlannerRegistry::new().with::<SamplingNbv>();
        let mut app = nbv_sim::free_camera_trial(config, &registry).unwrap();
        nbv_sim::run_trial(&mut app).1.expect("a result")
    }

    #[test]
    fn each_view_evaluates_its_candidates_and_moves_at_most_the_sampling_radius() {
        let result = trial(3, 7);
        assert!(result.completed && result.warnings.is_empty(), "{:?}", result.warnings);
        for (k, v) in result.views.iter().enumerate() {
            assert_eq!(v.utility_calls, 3 * k as u64, "view {k}: three candidates, three calls");
        }
        // A candidate's p_c is drawn within RADIUS_M of the current one and projected onto the
        // (convex) camera region, which brings it no farther.
        for w in result.views.windows(2) {
            assert!(w[1].trajectory_m - w[0].trajectory_m <= RADIUS_M + 1e-12, "{w:?}");
        }
        assert!(result.views[3].trajectory_m > 0.0, "the camera moved");
        assert_eq!(trial(3, 7).views, result.views, "same seed, same trial");
        assert_ne!(trial(3, 8).views, result.views, "another seed, other candidates");
    }
}
