//! # planner_random
//!
//! The paper's Random baseline (§V): one local candidate, p_c and p_t each uniform within 0.1 m
//! of the current ones and projected onto the constraints, taken without evaluating it. When
//! the arm cannot take it, another is drawn, up to [`MAX_MOTION_TRIES`] draws.

use bevy::prelude::*;

use nbv_sim::planner::{
    anchored_view, draw_candidate, planning_needed, PlannerInputs, PlannerOutput, PlannerRng, MAX_MOTION_TRIES,
};
use nbv_sim::registry::{NoParams, Planner};
use nbv_sim::{NbvSet, PlannerSystems};

/// Sampling radius around the current p_c and p_t, metres: the paper's.
pub const RADIUS_M: f64 = nbv_sim::planner::PAPER_CANDIDATE_RADIUS_M;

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

impl Plugin for RandomPlannerPlugin {
    fn build(&self, app: &mut App) {
        // The candidates' random stream is the registry's `PlannerRng`, seeded with `SEED_TAG`.
        app.add_systems(Update, plan_random.in_set(NbvSet::Plan).in_set(PlannerSystems).run_if(planning_needed));
    }
}

fn plan_random(inputs: PlannerInputs, mut rng: ResMut<PlannerRng>, mut out: ResMut<PlannerOutput>) {
    let PlannerInputs { view, tracked, constraints, reach, .. } = inputs;
    let current = anchored_view(&view.view, &tracked.tracks(), &constraints);
    for _ in 0..MAX_MOTION_TRIES {
        let candidate = draw_candidate(&mut rng.0, &current, &constraints, RADIUS_M);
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
    use nbv_sim::config::{OccluderSide, PlannerSpec, RobotConfig, TrialConfig};

    /// A four-view trial on the small occlusion scene, free camera.
    fn trial(seed: u64) -> Vec<nbv_sim::ViewRecord> {
        let mut config = TrialConfig::occlusion(Some(OccluderSide::Top));
        config.camera = config.camera.downscaled(4);
        config.robot = RobotConfig::free_camera();
        config.views = 4;
        config.seed = seed;
        config.planner = PlannerSpec::named(RandomPlanner::NAME);
        let registry = nbv_sim::registry::PlannerRegistry::new().with::<RandomPlanner>();
        let mut app = nbv_sim::free_camera_trial(config, &registry).unwrap();
        let result = nbv_sim::run_trial(&mut app).1.expect("a result");
        assert!(result.completed && result.warnings.is_empty(), "{:?}", result.warnings);
        result.views
    }

    #[test]
    fn it_never_evaluates_and_each_step_stays_within_the_sampling_radius() {
        let views = trial(3);
        assert!(views.iter().all(|v| v.utility_calls == 0 && v.motion_failures == 0), "{views:?}");
        // p_c is drawn in a ball of RADIUS_M around the current one, then projected onto the
        // (convex) camera region, which brings it no farther; the free camera takes it in a line.
        let steps: Vec<f64> = views.windows(2).map(|w| w[1].trajectory_m - w[0].trajectory_m).collect();
        assert!(steps.iter().all(|s| *s > 0.0 && *s <= RADIUS_M + 1e-12), "{steps:?}");
        assert_eq!(trial(3), views, "same seed, same draws");
        assert_ne!(trial(4), views, "another seed, other draws");
    }
}
