//! Which of the plant's nodes the scan counts, and whether the arm can view or see them.

use bevy::prelude::*;
use nalgebra::Vector3;

use nbv_core::camera::{CameraIntrinsics, Viewpoint};
use nbv_core::scan::{viewing_probes, ScanRegion};
use nbv_sim::detector::{node_visibility_by_rays, SimulatedDetectorParams};
use nbv_sim::planner::Reachability;
use nbv_sim::plant::NodeTruth;
use nbv_sim::raycast::SceneRaycaster;
use nbv_sim::scene::Scene;
use nbv_sim::{DetectorSettings, SensorCamera};

use crate::*;

/// The nodes a scan is judged on: those whose junction lies in the mapped region (each is also
/// checked with [`arm_can_view`]).
pub fn reachable_node_ids(nodes: &[NodeTruth], region: &ScanRegion) -> Vec<u32> {
    nodes.iter().filter(|n| region.contains(&n.position_m)).map(|n| n.id).collect()
}

/// Decides which nodes count ([`reachable_node_ids`]) and which of them the carrier can view
/// ([`arm_can_view`]).
pub(crate) fn reachable_nodes(
    detector: Res<DetectorSettings>,
    sensor: Single<&SensorCamera>,
    truth: Res<Scene>,
    state: Res<ScanState>,
    reach: Res<Reachability>,
    mut log: ResMut<ScanLog>,
) {
    log.reachable = reachable_node_ids(&truth.nodes, &state.region);
    log.best_visible = vec![0.0; log.reachable.len()];
    log.first_found = vec![None; log.reachable.len()];
    log.in_sight = log
        .reachable
        .iter()
        .map(|&id| arm_can_see(&reach, &truth.nodes[id as usize], &truth.raycaster, &sensor.intrinsics, &detector.0))
        .collect();
    // A node in sight from a probe the arm holds is viewable: only the others need the arm's
    // checks again.
    log.viewable = log
        .reachable
        .iter()
        .zip(&log.in_sight)
        .map(|(&id, &seen)| seen || arm_can_view(&reach, &truth.nodes[id as usize].position_m))
        .collect();
    let mut outside = OutsideRegion::default();
    for n in truth.nodes.iter().filter(|n| !state.region.contains(&n.position_m)) {
        let count = match n.position_m.z {
            z if z < state.region.min_m.z => &mut outside.below,
            z if z > state.region.max_m.z => &mut outside.above,
            _ => &mut outside.beside,
        };
        count.nodes += 1;
        count.viewable += usize::from(arm_can_view(&reach, &n.position_m));
    }
    log.outside = outside;
}

/// True when the carrier can hold the camera at one of the [`VIEW_PROBE_STANDOFFS_M`] probes
/// looking at `point` ([`nbv_sim::planner::MotionCheck::can_hold`]: for the arm, a pose within
/// its joint limits free of collisions with the plant), whatever the leaves in between hide.
/// It does not depend on where the carrier stands, so every arm of an experiment, whatever view
/// its scan starts from, counts the same nodes. A node no probe reaches is one no view of the
/// scan could take, so the scan's share of found nodes is also given over the viewable ones.
pub fn arm_can_view(reach: &Reachability, point: &Vector3<f64>) -> bool {
    holdable_probes(reach, point).next().is_some()
}

/// True when one of the probes of [`arm_can_view`] that the carrier can hold has the node in the
/// detector's sight ([`SimulatedDetectorParams::in_sight`]: enough of it visible, leaves and
/// all, counted by [`node_visibility_by_rays`]). A detector sees nothing it is not shown, so this
/// says how many nodes views like the probes could detect at all: a reference for a scan's share
/// found, not a bound on it (a scan's own views are not the probes).
pub fn arm_can_see(
    reach: &Reachability,
    node: &NodeTruth,
    scene: &SceneRaycaster,
    camera: &CameraIntrinsics,
    detector: &SimulatedDetectorParams,
) -> bool {
    holdable_probes(reach, &node.position_m)
        .any(|v| detector.in_sight(&node_visibility_by_rays(node.id, camera, &v.pose(), scene)))
}

/// The probes looking at `point` ([`VIEW_PROBE_STANDOFFS_M`], [`VIEW_PROBE_YAWS_DEG`],
/// [`VIEW_PROBE_PITCHES_DEG`]) that the carrier can hold, in that order.
pub(crate) fn holdable_probes<'a>(
    reach: &'a Reachability,
    point: &Vector3<f64>,
) -> impl Iterator<Item = Viewpoint> + 'a {
    viewing_probes(point, &VIEW_PROBE_STANDOFFS_M, &VIEW_PROBE_YAWS_DEG, &VIEW_PROBE_PITCHES_DEG)
        .into_iter()
        .filter(|v| reach.0.can_hold(v))
}
