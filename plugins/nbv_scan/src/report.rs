//! A finished scan judged against the plant's ground truth.

use bevy::prelude::*;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use nbv_core::class::NodeClass;
use nbv_core::grid::{GridSpec, Roi, VoxelGrid};
use nbv_core::metrics::{false_tracks, match_nodes};
use nbv_core::scan::FrameLog;
use nbv_sim::plant::NodeTruth;
use nbv_sim::scene::Scene;

use crate::*;

/// One reachable node of the plant, judged at the scan's end.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NodeReport {
    /// Node id in the plant.
    pub node: u32,
    /// Its class.
    pub class: NodeClass,
    /// Height of its junction, metres.
    pub height_m: f64,
    /// Localised within [`DETECTION_RADIUS_M`] with its class.
    pub found: bool,
    /// Distance to the nearest track of its class, metres.
    pub error_m: Option<f64>,
    /// Coverage of its 6 cm cube in % (every frame fused into the cube's own 2 mm grid).
    pub coverage: f64,
    /// Largest visible fraction of the node over the views taken (ground truth).
    pub best_visible: f64,
    /// View at which it was first found, if it was.
    pub found_at_view: Option<usize>,
    /// Whether the arm can view it at all ([`arm_can_view`]; absent in reports written before
    /// the check).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub viewable: Option<bool>,
    /// Whether one of those views has it in the detector's sight ([`arm_can_see`]; absent in
    /// reports written before the check).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub in_sight: Option<bool>,
}

/// A whole scan, judged against the plant's ground truth.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ScanReport {
    /// The settings.
    pub settings: ScanSettings,
    /// Every reachable node.
    pub nodes: Vec<NodeReport>,
    /// Tracks at the end.
    pub tracks: usize,
    /// Tracks that are no node of the plant (no node of their class within 2 cm).
    pub false_tracks: usize,
    /// The local phase's visits, in order.
    pub visits: Vec<NodeVisit>,
    /// Per-view metrics.
    pub views: Vec<ScanViewRecord>,
    /// Bytes of depth and labels kept in the frame log.
    pub frame_log_bytes: usize,
    /// Seconds spent re-fusing the log into the nodes' fine grids (inside the scan's time).
    pub replay_s: f64,
    /// The plant's nodes outside the region (not counted), and how many of them the arm could
    /// view all the same ([`arm_can_view`]; absent in reports written before the check).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub outside_region: Option<OutsideRegion>,
}

/// The nodes a scan does not count ([`ScanReport::outside_region`]): those whose junction lies
/// below the region's band, above it, or beside the region within the band.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct OutsideRegion {
    /// Below the band.
    pub below: NodeCount,
    /// Above the band.
    pub above: NodeCount,
    /// Within the band, outside the region's x–y extent.
    pub beside: NodeCount,
}

/// Some nodes, and how many of them the arm could view ([`arm_can_view`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct NodeCount {
    /// Nodes.
    pub nodes: usize,
    /// Of those, the ones the arm could view.
    pub viewable: usize,
}

impl ScanReport {
    /// Builds the report from a scan's world once it has ended: matches the tracks to the
    /// plant's nodes and fuses every frame into each reachable node's cube for its coverage.
    pub fn from_world(world: &World) -> Option<Self> {
        let truth = world.get_resource::<Scene>()?;
        let state = world.get_resource::<ScanState>()?;
        let scan_log = world.get_resource::<ScanLog>()?;
        let layout = world.get_resource::<nbv_sim::MapLayout>()?;
        let tracks = nbv_sim::tracks_in(world);
        let all: Vec<(Vector3<f64>, NodeClass)> = truth.nodes.iter().map(|n| (n.position_m, n.class)).collect();
        let reachable: Vec<&NodeTruth> = scan_log.reachable.iter().map(|&id| &truth.nodes[id as usize]).collect();
        let matched = match_nodes(
            &reachable.iter().map(|n| (n.position_m, n.class)).collect::<Vec<_>>(),
            &tracks,
            DETECTION_RADIUS_M,
        );
        let coverage = cube_coverage(state.frames(), &reachable, layout);
        let nodes = reachable
            .iter()
            .zip(&matched)
            .zip(&coverage)
            .zip(&scan_log.best_visible)
            .enumerate()
            .map(|(i, (((n, m), c), b))| NodeReport {
                node: n.id,
                class: n.class,
                height_m: n.position_m.z,
                found: m.found,
                error_m: m.error_m,
                coverage: *c,
                best_visible: *b,
                found_at_view: scan_log.first_found[i],
                viewable: scan_log.viewable.get(i).copied(),
                in_sight: scan_log.in_sight.get(i).copied(),
            })
            .collect();
        Some(Self {
            settings: state.settings,
            nodes,
            tracks: tracks.len(),
            false_tracks: false_tracks(&all, &tracks, DETECTION_RADIUS_M),
            visits: state.visits().cloned().collect(),
            views: scan_log.views.clone(),
            frame_log_bytes: state.frames().map_or(0, |f| f.bytes()),
            replay_s: state.replay_s(),
            outside_region: Some(scan_log.outside),
        })
    }
}

/// Coverage (%) of each node's 6 cm cube: every logged frame fused, in order, into a grid that is
/// just the cube at the trial's resolution (the same voxels and observed bits as the cube of a
/// trial's grid centred on the node: the voxel boundaries coincide and a voxel's observation
/// depends only on the rays that cross it).
pub(crate) fn cube_coverage(
    frames: Option<&FrameLog>,
    nodes: &[&nbv_sim::plant::NodeTruth],
    layout: &nbv_sim::MapLayout,
) -> Vec<f64> {
    use rayon::prelude::*;
    let edge = nbv_sim::scene::F1_CUBE_EDGE_M;
    nodes
        .par_iter()
        .map(|n| {
            let Some(frames) = frames else { return 0.0 };
            let roi = Roi { centre_m: n.position_m, edge_m: edge };
            let Ok(spec) = GridSpec::centred(n.position_m, Vector3::repeat(edge), layout.grid_resolution_m) else {
                return f64::NAN;
            };
            let Ok(mut grid) = VoxelGrid::new(spec, roi, layout.fusion) else { return f64::NAN };
            match frames.replay_into(&mut grid) {
                Ok(()) => 100.0 * grid.roi_coverage(),
                Err(_) => f64::NAN,
            }
        })
        .collect()
}
