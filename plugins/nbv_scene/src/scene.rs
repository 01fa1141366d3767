//! Building a trial's scene (plant or occlusion props) and its ground truth.

use nalgebra::Vector3;

use nbv_core::camera::Viewpoint;
use nbv_core::class::NodeClass;
use nbv_core::grid::{GridSpec, Roi};

use crate::config::{OccluderSide, SceneSpec, TrialConfig};
use crate::plant::{sample_surface_points, MeshData, NodeTruth, PartKind, PlantModel, PlantPart};
use crate::raycast::SceneRaycaster;
use crate::{ConfigError, SimError};
use parry3d::shape::SharedShape;

/// Nodes are chosen as targets only between these heights (m), so the arm can reach them.
pub const TARGET_HEIGHT_BAND_M: (f64, f64) = (0.55, 1.45);
/// Ground-truth surface sampling density for the F1 metric (points per m²: one per mm²).
pub const GT_DENSITY_PER_M2: f64 = 1.0e6;
/// Edge of the evaluation cube around the true node (paper: 6 cm).
pub const F1_CUBE_EDGE_M: f64 = 0.06;

/// Ground truth and geometry of the scene.
pub struct SceneTruth {
    /// All parts with world meshes.
    pub parts: Vec<PlantPart>,
    /// All nodes.
    pub nodes: Vec<NodeTruth>,
    /// The target node.
    pub target: NodeTruth,
    /// Ground-truth surface points in the F1 cube around the target.
    pub target_gt_points: Vec<Vector3<f64>>,
    /// The parts' geometry: each part's shape, a tree of their boxes for ray casts, and the
    /// triangles for the depth buffer.
    pub raycaster: SceneRaycaster,
    /// The ROI given to the planner.
    pub roi: Roi,
    /// The voxel grid's geometry.
    pub grid: GridSpec,
    /// The predefined view 0.
    pub start_view: Viewpoint,
}

impl SceneTruth {
    /// Each part's triangle mesh as a parry shape, index for index with `parts` (`None` for a
    /// part without triangles): the ray caster's. A `SharedShape` is an `Arc`: the colliders and
    /// the arm's obstacles hold these, not copies.
    pub fn shapes(&self) -> &[Option<SharedShape>] {
        self.raycaster.shapes()
    }

    /// The shapes of the parts of the kinds `include` accepts, for collision checks: the
    /// scene's own ([`SceneTruth::shapes`]), shared.
    pub fn shapes_of(&self, include: impl Fn(PartKind) -> bool) -> Vec<SharedShape> {
        self.parts.iter().zip(self.shapes()).filter(|(p, _)| include(p.kind)).filter_map(|(_, s)| s.clone()).collect()
    }

    /// Builds the scene of a (validated) trial configuration.
    pub fn build(config: &TrialConfig) -> Result<Self, SimError> {
        let (parts, nodes, target) = match &config.scene {
            SceneSpec::Plant { preset, plant_seed, base_m, yaw_rad, target_node } => {
                let p = preset.preset();
                let model = PlantModel::generate(&p, *plant_seed, base_m, *yaw_rad);
                let target = model.select_node(*target_node, TARGET_HEIGHT_BAND_M.0, TARGET_HEIGHT_BAND_M.1)?.clone();
                (model.parts, model.nodes, target)
            }
            SceneSpec::PlantMesh { path, frame, base_m, yaw_rad, target_node } => {
                let mut model = crate::plant_file::load_plant(std::path::Path::new(path), *frame)?;
                model.place(base_m, *yaw_rad);
                let target = model.select_node(*target_node, TARGET_HEIGHT_BAND_M.0, TARGET_HEIGHT_BAND_M.1)?.clone();
                (model.parts, model.nodes, target)
            }
            SceneSpec::Occlusion { target_m, target_radius_m, occluder } => {
                occlusion_scene(target_m, *target_radius_m, *occluder)
            }
        };
        let roi = Roi { centre_m: target.position_m + config.roi_offset_m, edge_m: config.roi_edge_m };
        if !roi.contains(&target.position_m) {
            return Err(ConfigError::new("roi_offset_m", "puts the true target outside the ROI").into());
        }
        let grid = GridSpec::centred(roi.centre_m, Vector3::from(config.grid_size_m), config.grid_resolution_m)
            .map_err(|e| ConfigError::new("grid_size_m", e.to_string()))?;
        let start_view = Viewpoint::new(
            roi.centre_m + config.start_camera_offset_m,
            roi.clamp(&(roi.centre_m + config.start_target_offset_m)),
        );
        if grid.voxel_of(&start_view.camera_m).is_some() {
            return Err(ConfigError::new(
                "start_camera_offset_m",
                "puts the start camera inside the voxel grid (V^C and V^T must not overlap)",
            )
            .into());
        }
        let h = Vector3::repeat(F1_CUBE_EDGE_M / 2.0);
        let target_gt_points = sample_surface_points(
            parts.iter().map(|p| &p.mesh),
            &(target.position_m - h),
            &(target.position_m + h),
            GT_DENSITY_PER_M2,
            nbv_core::seed::ground_truth_points(config.seed),
        );
        let raycaster = SceneRaycaster::new(parts.iter().map(|p| (p.kind, p.node, &p.mesh)))?;
        Ok(Self { parts, nodes, target, target_gt_points, raycaster, roi, grid, start_view })
    }
}

/// The occlusion experiment's props: a target sphere of `radius_m` and a 0.30 × 0.03 × 0.30 m
/// plate 0.10 m in front of it (towards −x, the robot), whose inner edge passes through the
/// target's centre on the chosen side, so it hides that half of the target from the start view.
fn occlusion_scene(
    target_m: &Vector3<f64>,
    radius_m: f64,
    side: Option<OccluderSide>,
) -> (Vec<PlantPart>, Vec<NodeTruth>, NodeTruth) {
    let mut parts = vec![PlantPart {
        id: 0,
        kind: PartKind::TargetObject,
        node: Some(0),
        mesh: MeshData::sphere(target_m, radius_m, 10, 16),
    }];
    if let Some(side) = side {
        let (dy, dz, size) = match side {
            OccluderSide::Left => (0.15, 0.0, Vector3::new(0.03, 0.30, 0.30)),
            OccluderSide::Right => (-0.15, 0.0, Vector3::new(0.03, 0.30, 0.30)),
            OccluderSide::Top => (0.0, 0.15, Vector3::new(0.03, 0.30, 0.30)),
            OccluderSide::Bottom => (0.0, -0.15, Vector3::new(0.03, 0.30, 0.30)),
        };
        let centre = target_m + Vector3::new(-0.10, dy, dz);
        parts.push(PlantPart { id: 1, kind: PartKind::Occluder, node: None, mesh: MeshData::cuboid(&centre, &size) });
    }
    let node = NodeTruth {
        id: 0,
        class: NodeClass::Fruit,
        position_m: *target_m,
        branch_start_m: *target_m,
        part_ids: vec![0],
    };
    (parts, vec![node.clone()], node)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn occlusion_scene_hides_half_the_target() {
        let cfg = TrialConfig::occlusion(Some(OccluderSide::Left));
        let truth = SceneTruth::build(&cfg).unwrap();
        assert_eq!(truth.parts.len(), 2);
        assert!(truth.roi.contains(&truth.target.position_m));
        // A ray from the start camera through the target's +y side hits the plate first.
        let cam = truth.start_view.camera_m;
        let left = truth.target.position_m + Vector3::new(0.0, 0.01, 0.0);
        let hit = truth.raycaster.cast(&cam, &(left - cam).normalize(), 1.0).unwrap();
        assert_eq!(truth.parts[hit.part as usize].kind, PartKind::Occluder);
        let right = truth.target.position_m + Vector3::new(0.0, -0.01, 0.0);
        let hit = truth.raycaster.cast(&cam, &(right - cam).normalize(), 1.0).unwrap();
        assert_eq!(truth.parts[hit.part as usize].kind, PartKind::TargetObject);
    }

    #[test]
    fn plant_scene_has_target_and_ground_truth_points() {
        let truth = SceneTruth::build(&TrialConfig::default_plant()).unwrap();
        let z = truth.target.position_m.z;
        assert!(z >= TARGET_HEIGHT_BAND_M.0 && z <= TARGET_HEIGHT_BAND_M.1);
        assert!(truth.target_gt_points.len() > 500, "{} points", truth.target_gt_points.len());
        assert!(truth.grid.voxel_of(&truth.target.position_m).is_some());
    }
}
