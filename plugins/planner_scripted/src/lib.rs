//! # planner_scripted
//!
//! A planner that ignores the map and moves the camera through a fixed sweep of viewpoints
//! across the camera region V^C, always looking at the ROI centre. It exercises the whole
//! pipeline end to end and is the smallest example of a planner plugin.

use bevy::prelude::*;
use nalgebra::Vector3;

use nbv_core::camera::Viewpoint;
use nbv_sim::planner::{planning_needed, PlannerInputs, PlannerOutput, ViewConstraints};
use nbv_sim::registry::{NoParams, Planner};
use nbv_sim::{NbvSet, PlannerSystems};

/// The scripted sweep as the app registers it (`"planner": "scripted"`).
pub struct ScriptedPlanner;

impl Planner for ScriptedPlanner {
    const NAME: &'static str = "scripted";
    const REFERENCE_FOR: &'static [nbv_sim::registry::Reference] = &[nbv_sim::registry::Reference::Minimal];
    const DISPLAY_NAME: &'static str = "Scripted sweep";
    const SUMMARY: &'static str = "A fixed sweep across the camera region, looking at the ROI (no utility calls)";
    const SEED_TAG: Option<u64> = None;
    type Params = NoParams;
    type Plugin = ScriptedPlannerPlugin;

    fn plugin(_: NoParams) -> ScriptedPlannerPlugin {
        ScriptedPlannerPlugin
    }
}

/// Adds the scripted planner to [`NbvSet::Plan`].
pub struct ScriptedPlannerPlugin;

impl Plugin for ScriptedPlannerPlugin {
    fn build(&self, app: &mut App) {
        app.add_systems(Update, plan_scripted.in_set(NbvSet::Plan).in_set(PlannerSystems).run_if(planning_needed));
    }
}

/// The k-th of `n` sweep viewpoints: a zig-zag over the y–z section through the middle of V^C
/// (about the start's distance from the ROI, clear of the plant's outer leaves).
pub fn sweep_view(constraints: &ViewConstraints, k: usize, n: usize) -> Viewpoint {
    let (lo, hi) = (constraints.camera_min_m, constraints.camera_max_m);
    let s = if n > 1 { k as f64 / (n - 1) as f64 } else { 0.5 };
    let y = lo.y + (hi.y - lo.y) * s;
    let z = if k.is_multiple_of(2) { lo.z + 0.25 * (hi.z - lo.z) } else { lo.z + 0.75 * (hi.z - lo.z) };
    let x = 0.5 * (lo.x + hi.x);
    Viewpoint::new(Vector3::new(x, y, z), constraints.roi.centre_m)
}

fn plan_scripted(inputs: PlannerInputs, budget: Res<nbv_sim::ViewBudget>, mut out: ResMut<PlannerOutput>) {
    let PlannerInputs { view, constraints, reach, .. } = inputs;
    // A sweep point the arm cannot take is skipped (the camera stays for that view).
    let next = sweep_view(&constraints, view.index, budget.0);
    out.proposal = out.reachable(&reach, &next).then_some(next);
}

#[cfg(test)]
mod tests {
    use super::*;
    use nbv_sim::config::{OccluderSide, PlannerSpec, RobotConfig, TrialConfig};

    #[test]
    fn the_sweep_zig_zags_across_the_camera_region_looking_at_the_roi() {
        let mut config = TrialConfig::occlusion(Some(OccluderSide::Left));
        config.camera = config.camera.downscaled(4);
        config.robot = RobotConfig::free_camera();
        config.views = 4;
        config.planner = PlannerSpec::named(ScriptedPlanner::NAME);
        let registry = nbv_sim::registry::PlannerRegistry::new().with::<ScriptedPlanner>();
        let mut app = nbv_sim::free_camera_trial(config, &registry).unwrap();
        let result = nbv_sim::run_trial(&mut app).1.expect("a result");
        assert!(result.completed && result.warnings.is_empty(), "{:?}", result.warnings);
        let constraints = *app.world().resource::<ViewConstraints>();
        let (lo, hi) = (constraints.camera_min_m, constraints.camera_max_m);
        // View k + 1 is the sweep's k-th point: the free camera takes every one of them.
        for (k, v) in result.views[1..].iter().enumerate() {
            let p = sweep_view(&constraints, k, 4);
            assert_eq!(v.camera_m, [p.camera_m.x, p.camera_m.y, p.camera_m.z], "view {}", k + 1);
            assert_eq!(v.target_m, [p.target_m.x, p.target_m.y, p.target_m.z]);
            assert!(constraints.check(&p).is_ok(), "{p:?}");
        }
        // From one side of the region to the other, alternately low and high, at mid-depth.
        let first = sweep_view(&constraints, 0, 4);
        let last = sweep_view(&constraints, 3, 4);
        assert_eq!((first.camera_m.y, last.camera_m.y), (lo.y, hi.y));
        assert!(first.camera_m.z < last.camera_m.z, "even points low, odd points high");
        assert_eq!(first.camera_m.x, 0.5 * (lo.x + hi.x));
        assert_eq!(first.target_m, constraints.roi.centre_m);
        assert_eq!(sweep_view(&constraints, 0, 1).camera_m.y, 0.5 * (lo.y + hi.y), "one point: the middle");
        assert!(result.views.iter().all(|v| v.utility_calls == 0));
    }
}
