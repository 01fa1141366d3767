//! # planner_oracle
//!
//! The greedy oracle: a ceiling for the planners, not a planner a robot could run. It reads
//! the scene's ground truth through [`GroundTruthSeat`], which the registry gives to it alone
//! ([`Planner::READS_GROUND_TRUTH`]).
//!
//! At each view it scores the camera positions of a lattice over the camera region V^C (7 per
//! axis: 343, corners and faces included), each looking at the ROI centre, and scores each by its true gain ([`gain::true_roi_gain`]):
//! the ROI voxels not yet observed that its rays, cast against the real scene, would observe.
//! It proposes the candidate of greatest gain that the camera's carrier can reach (up to
//! `tries` of them, best first). It is one-step greedy, so a planner can beat it at a later
//! view: a view of less gain now may open more later.

pub mod gain;

use bevy::prelude::*;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use nbv_core::camera::Viewpoint;
use nbv_sim::planner::{camera_region_lattice, planning_needed, GroundTruthSeat, PlannerInputs, PlannerOutput};
use nbv_sim::registry::{Planner, Reference};
use nbv_sim::{ConfigError, NbvSet, PlannerSystems};

/// The greedy oracle as the app registers it (`"planner": "oracle"`).
pub struct GreedyOracle;

/// [`GreedyOracle`]'s parameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OracleParams {
    /// Lattice points per axis of V^C: the candidates scored per view are its cube.
    pub lattice_points_per_axis: usize,
    /// The spacing of the rays that count a candidate's true gain, metres at the ROI centre's
    /// distance: every k-th pixel along each image axis, k the most pixels that span no more
    /// than this there (at least 1). The default, 2 mm, is finer than the paper's 3 mm voxels:
    /// every 3rd pixel of the paper's camera from 0.35 m, every pixel at the learning preset.
    pub ray_spacing_m: f64,
    /// Candidates tried, best first, before the camera stays where it is.
    pub tries: usize,
}

impl Default for OracleParams {
    fn default() -> Self {
        Self { lattice_points_per_axis: 7, ray_spacing_m: 0.002, tries: 20 }
    }
}

impl Planner for GreedyOracle {
    const NAME: &'static str = "oracle";
    const DISPLAY_NAME: &'static str = "Oracle (ground truth)";
    const SUMMARY: &'static str =
        "Ceiling, reads the ground truth: of 343 views over the camera region, the one that would see the most unseen ROI voxels";
    const SEED_TAG: Option<u64> = None;
    const REFERENCE_FOR: &'static [Reference] = &[Reference::Ceiling];
    const READS_GROUND_TRUTH: bool = true;
    type Params = OracleParams;
    type Plugin = OraclePlugin;

    fn plugin(params: OracleParams) -> OraclePlugin {
        OraclePlugin { params }
    }

    fn validate(params: &OracleParams) -> Result<(), ConfigError> {
        if params.lattice_points_per_axis < 2 {
            return Err(ConfigError::new(
                "lattice_points_per_axis",
                format!("must be at least 2 (V^C's corners), got {}", params.lattice_points_per_axis),
            ));
        }
        ConfigError::require_positive("ray_spacing_m", params.ray_spacing_m)?;
        let candidates = params.lattice_points_per_axis.pow(3);
        if params.tries == 0 || params.tries > candidates {
            return Err(ConfigError::new(
                "tries",
                format!("must lie in 1..={candidates} (the candidates), got {}", params.tries),
            ));
        }
        Ok(())
    }
}

/// Adds the oracle to [`NbvSet::Plan`] with its parameters.
pub struct OraclePlugin {
    /// The oracle's parameters.
    pub params: OracleParams,
}

impl Plugin for OraclePlugin {
    fn build(&self, app: &mut App) {
        app.insert_resource(OracleSettings(self.params))
            .add_systems(Update, plan_oracle.in_set(NbvSet::Plan).in_set(PlannerSystems).run_if(planning_needed));
    }
}

/// The oracle's parameters (its plugin's).
#[derive(Resource, Clone, Copy, Debug)]
struct OracleSettings(OracleParams);

fn plan_oracle(
    inputs: PlannerInputs,
    truth: Res<GroundTruthSeat>,
    settings: Res<OracleSettings>,
    mut out: ResMut<PlannerOutput>,
) {
    let PlannerInputs { perception, sensor, constraints, reach, .. } = inputs;
    let params = settings.0;
    let candidates: Vec<Viewpoint> = camera_region_lattice(&constraints, params.lattice_points_per_axis)
        .into_iter()
        .map(|c| Viewpoint::new(c, constraints.roi.centre_m))
        .collect();
    let started = std::time::Instant::now();
    let scene = &truth.truth().raycaster;
    let gains: Vec<usize> = candidates
        .par_iter()
        .map(|v| {
            let stride = gain::pixel_stride(&sensor.intrinsics, (v.target_m - v.camera_m).norm(), params.ray_spacing_m);
            gain::true_roi_gain(scene, &perception.grid, &sensor.intrinsics, v, stride)
        })
        .collect();
    debug!("oracle: {} candidates scored in {:.0} ms", candidates.len(), started.elapsed().as_secs_f64() * 1e3);
    let mut order: Vec<usize> = (0..candidates.len()).collect();
    order.sort_by(|&a, &b| gains[b].cmp(&gains[a]).then(a.cmp(&b)));
    out.candidates = candidates.iter().zip(&gains).map(|(v, g)| (*v, *g as f64)).collect();
    for &i in order.iter().take(params.tries) {
        if out.reachable(&reach, &candidates[i]) {
            out.proposal = Some(candidates[i]);
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_oracles_parameters_are_checked() {
        assert!(GreedyOracle::validate(&OracleParams::default()).is_ok());
        for bad in [
            OracleParams { lattice_points_per_axis: 1, ..Default::default() },
            OracleParams { ray_spacing_m: 0.0, ..Default::default() },
            OracleParams { tries: 400, ..Default::default() },
        ] {
            assert!(GreedyOracle::validate(&bad).is_err(), "{bad:?}");
        }
        assert!(serde_json::from_str::<OracleParams>(r#"{"candidates": 3}"#).is_err());
    }
}
