//! # nbv_scan
//!
//! A whole-plant scan as a Bevy plugin: a global phase maps the reachable plant and detects
//! candidate nodes, then a local phase places a 6 cm ROI on each tracked node in turn and lets
//! any planner plugin take next-best views of it, on the same map, until the view budget ends.
//!
//! - **Global phase.** [`ScanSettings::sweep_views`] views of the region in front of and around
//!   the stem that the arm reaches, fused into a coarse map of that region: a fixed sweep
//!   ([`nbv_core::scan::sweep_views`], the baseline), or global next-best views
//!   ([`GlobalPhase::NextBestView`]): from the sweep's first view, each next view is the
//!   candidate ([`nbv_core::scan::global_candidates`]) of greatest voxel gain G on the coarse
//!   map, whose ROI is the whole region, so the p_s = 0.5 prior lies on every voxel of the
//!   reachable plant rather than on one node (the paper's utility with no ROI prior).
//! - **Local phase.** The next node is the unvisited track whose start camera is nearest the
//!   camera ([`nbv_core::scan::next_node`]). Its ROI is centred on the track, the paper's fine
//!   grid is built around it from every frame taken so far ([`nbv_core::scan::FrameLog`]: the
//!   same bits as a trial that had this ROI from its first view), the camera is brought to the
//!   node's start view (the trial's `start_camera_offset_m` from the track) and the planner
//!   plugin plans [`ScanSettings::local_views`] views, or fewer once the track's σ is at or below
//!   [`ScanSettings::local_sigma_m`]; a track already that sharp is not visited. Tracks that
//!   appear meanwhile join the queue. Once no track is left, the stem's gaps are visited: the
//!   points where the tracked nodes' spacing says an untracked node should be
//!   ([`nbv_core::scan::stem_gaps`]), each as an ROI with no track yet.
//! - **The rest of the budget.** Once nothing is left to visit, the remaining views go to a second
//!   sweep of the region (on the coarse map rebuilt from the log), so every arm of an
//!   experiment uses its whole budget. The scan ends at the budget (the trial's `views`).
//!
//! Which nodes count: a node is *reachable* when its junction lies in the mapped region, whose
//! height is [`ScanSettings::region_height_m`] (by default the trials' target band
//! [`nbv_sim::scene::TARGET_HEIGHT_BAND_M`]; wider, it takes in the rest of what the arm can view); it
//! is *found* when a track of its class lies within [`DETECTION_RADIUS_M`] at the scan's end.
//! Each node is also checked for whether the arm can view it at all ([`arm_can_view`]: a
//! collision-free pose of the arm holding the camera at one of a fixed set of probe views
//! looking at it, the same whichever view the scan starts from), and whether one of those probes
//! has it in the detector's sight, leaves in front included ([`arm_can_see`]: what views like the
//! probes could detect at all); the report counts the plant's nodes outside the region that the
//! arm could view all the same.
//!
//! The plugin is the supervisor of [`nbv_sim`]'s loop: it plans in [`nbv_sim::SupervisorSystems`] and
//! suspends the planner plugin ([`nbv_sim::planner::PlannerSuspended`]) on the views it takes itself, evaluates
//! each view against the plant's ground truth, and ends the run. Add it beside
//! [`nbv_sim::NbvSimPlugins`] built with [`prepare_scan`]'s scene and without the trial's
//! evaluation; the planner plugin is optional (without one the scan is the sweep alone).
//!
//! Modules: the settings, the state the supervisor keeps, which nodes count and can be seen, the
//! supervisor, each view's evaluation, and the report; the recording of a scan's own entities is
//! `nbv_rerun::scan`'s.

use bevy::prelude::*;

use nbv_core::camera::Viewpoint;
use nbv_core::grid::{GridSpec, Roi};
use nbv_core::scan::{global_candidates, sweep_views, ScanRegion};
use nbv_sim::config::{SceneSpec, TrialConfig};
use nbv_sim::scene::SceneTruth;
use nbv_sim::{NbvSet, SimError, SupervisorSystems, ViewScoring};

mod evaluate;
mod reach;
mod report;
mod settings;
mod state;
mod supervisor;

use evaluate::*;
pub use reach::*;
pub use report::*;
pub use settings::*;
pub use state::*;
pub use supervisor::*;

/// Builds the scan's scene and its plugin from a trial configuration of a plant (procedural or
/// from a file): the scene's grid becomes the coarse map of the whole region (its ROI the region,
/// so that its coverage is the region's), and its start view the sweep's first.
pub fn prepare_scan(config: &TrialConfig, settings: ScanSettings) -> Result<(SceneTruth, ScanPlugin), SimError> {
    settings.validate()?;
    config.validate()?;
    let base_m = match &config.scene {
        SceneSpec::Plant { base_m, .. } | SceneSpec::PlantMesh { base_m, .. } => *base_m,
        SceneSpec::Occlusion { .. } => {
            return Err(nbv_sim::ConfigError::new("scene", "a scan needs a plant, not the occlusion scene").into())
        }
    };
    let region = scan_region(&base_m, settings.region_half_width_m, settings.region_height_m);
    let mut sweep = sweep_views(&region, base_m.x, settings.sweep_standoff_m, settings.sweep_views, &config.camera);
    let candidates = match settings.global {
        GlobalPhase::Sweep => Vec::new(),
        GlobalPhase::NextBestView { targets, yaw_deg, .. } => {
            // The global views after the first are chosen while the scan runs.
            sweep.truncate(1);
            global_candidates(&region, base_m.x, settings.sweep_standoff_m, targets, yaw_deg, &config.camera)
        }
    };
    let mut scene = SceneTruth::build(config)?;
    let size = region.size_m();
    scene.grid = GridSpec::centred(region.centre_m(), size, settings.global_resolution_m)
        .map_err(|e| nbv_sim::ConfigError::new("scan.global_resolution_m", e.to_string()))?;
    scene.roi = Roi { centre_m: region.centre_m(), edge_m: size.max() };
    scene.start_view = sweep[0];
    if sweep.iter().chain(&candidates).any(|v| scene.grid.voxel_of(&v.camera_m).is_some()) {
        return Err(nbv_sim::ConfigError::new(
            "scan.sweep_standoff_m",
            "puts the global phase's cameras inside the region",
        )
        .into());
    }
    Ok((scene, ScanPlugin { settings, region, sweep, candidates, plane_x_m: base_m.x }))
}

/// The scan's supervisor, evaluation and recording (see the crate docs). Build it with
/// [`prepare_scan`].
pub struct ScanPlugin {
    settings: ScanSettings,
    region: ScanRegion,
    sweep: Vec<Viewpoint>,
    candidates: Vec<Viewpoint>,
    plane_x_m: f64,
}

impl ScanPlugin {
    /// The settings the scan runs with.
    pub fn settings(&self) -> &ScanSettings {
        &self.settings
    }

    /// The mapped region.
    pub fn region(&self) -> &ScanRegion {
        &self.region
    }
}

impl Plugin for ScanPlugin {
    fn build(&self, app: &mut App) {
        app.insert_resource(ScanState {
            settings: self.settings,
            region: self.region,
            sweep: self.sweep.clone(),
            next_sweep: 1,
            candidates: self.candidates.clone(),
            global_left: if self.candidates.is_empty() { 0 } else { self.settings.sweep_views - 1 },
            frames: None,
            visited_m: Vec::new(),
            current: None,
            visits: Vec::new(),
            global_map: None,
            stage: ScanStage::Global,
            replay_s: 0.0,
            plane_x_m: self.plane_x_m,
            phase_of_view: ScanPhase::Sweep,
        })
        .init_resource::<ScanLog>()
        // The sweep's views are scored by no planner, and on the region-wide map a score would
        // cost more than the view.
        .insert_resource(ViewScoring(false))
        .add_systems(Startup, (reachable_nodes, sweep_constraints))
        .add_systems(Update, log_frame.in_set(NbvSet::Track))
        .add_systems(Update, supervise.in_set(SupervisorSystems))
        .add_systems(Update, evaluate_scan.in_set(NbvSet::Evaluate));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;
    use nbv_core::camera::CameraIntrinsics;
    use nbv_core::class::NodeClass;
    use nbv_core::utility::GainMeasure;
    use nbv_sim::detector::SimulatedDetectorParams;
    use nbv_sim::planner::Reachability;
    use nbv_sim::raycast::SceneRaycaster;
    use nbv_sim::scene::TARGET_HEIGHT_BAND_M;

    /// A carrier that can put the camera anywhere below `max_z_m`.
    struct BelowCeiling {
        max_z_m: f64,
    }

    impl nbv_sim::planner::MotionCheck for BelowCeiling {
        fn check(&self, view: &Viewpoint) -> Result<(), nbv_sim::planner::MotionFailure> {
            if view.camera_m.z < self.max_z_m {
                Ok(())
            } else {
                Err(nbv_sim::planner::MotionFailure::Unreachable(nbv_core::motion::Unreachable::JointLimits {
                    solutions: 0,
                }))
            }
        }
    }

    #[test]
    fn a_node_is_viewable_when_some_probe_is_reachable_tilted_ones_included() {
        let reach = Reachability(std::sync::Arc::new(BelowCeiling { max_z_m: 1.5 }));
        let at = |z: f64| Vector3::new(0.65, 0.0, z);
        assert!(arm_can_view(&reach, &at(1.2)), "level probes reach it");
        // Level probes are at 1.6 m, above the ceiling; the one tilted up from 0.45 m below,
        // at 1.6 − 0.45 · sin 20° = 1.446 m, is under it.
        assert!(arm_can_view(&reach, &at(1.6)));
        // Every probe of a node at 1.7 m is at least 1.7 − 0.154 = 1.546 m high.
        assert!(!arm_can_view(&reach, &at(1.7)));
    }

    /// A 4 cm leaf node at 1.2 m behind a plate 0.1 m in front of it (at x = 0.55 m), the plate
    /// spanning y from `plate_y_m.0` to `.1` and 0.6 m of height, if any.
    fn in_sight_behind(plate_y_m: Option<(f64, f64)>, ceiling_m: f64) -> bool {
        use nbv_sim::plant::{MeshData, PartKind};
        let at = Vector3::new(0.65, 0.0, 1.2);
        let cube = MeshData::cuboid(&at, &Vector3::repeat(0.04));
        let plate = plate_y_m.map(|(lo, hi)| {
            MeshData::cuboid(&Vector3::new(0.55, (lo + hi) / 2.0, 1.2), &Vector3::new(0.002, hi - lo, 0.6))
        });
        let parts = std::iter::once((PartKind::LeafNode, Some(0), &cube))
            .chain(plate.as_ref().map(|p| (PartKind::Occluder, None, p)));
        let scene = SceneRaycaster::new(parts).unwrap();
        let reach = Reachability(std::sync::Arc::new(BelowCeiling { max_z_m: ceiling_m }));
        let camera = CameraIntrinsics::realsense_l515();
        arm_can_see(&reach, &node(0, at), &scene, &camera, &SimulatedDetectorParams::default())
    }

    #[test]
    fn a_node_is_in_sight_when_a_probe_the_arm_can_hold_sees_enough_of_it() {
        assert!(in_sight_behind(None, 2.0), "nothing in front");
        assert!(!in_sight_behind(Some((-0.3, 0.3)), 2.0), "a plate hides it from every probe");
        // A plate that hides it from straight in front but not from 40° to the side (those
        // probes' rays pass the plate's plane near y = −0.08 m).
        assert!(in_sight_behind(Some((-0.05, 0.3)), 2.0), "seen past the plate's edge");
        // Nothing in front, but the arm holds no probe: every one is above 1.0 m.
        assert!(!in_sight_behind(None, 1.0), "no probe the arm can hold");
    }

    fn node(id: u32, at: Vector3<f64>) -> nbv_sim::plant::NodeTruth {
        nbv_sim::plant::NodeTruth { id, class: NodeClass::Leaf, position_m: at, branch_start_m: at, part_ids: vec![] }
    }

    #[test]
    fn reachable_nodes_are_those_in_the_arms_band_around_the_stem() {
        let base = Vector3::new(0.65, 0.0, 0.0);
        let (lo, hi) = TARGET_HEIGHT_BAND_M;
        let region = scan_region(&base, 0.3, [lo, hi]);
        let nodes = [
            node(0, Vector3::new(0.65, 0.0, lo - 0.01)), // below the band
            node(1, Vector3::new(0.65, 0.0, lo)),        // on its lower edge
            node(2, Vector3::new(0.66, 0.02, 1.0)),
            node(3, Vector3::new(0.65, 0.0, hi)),        // on its upper edge
            node(4, Vector3::new(0.65, 0.0, hi + 0.01)), // above it
            node(5, Vector3::new(0.65, 0.31, 1.0)),      // beside the region
            node(6, Vector3::new(0.34, 0.0, 1.0)),       // in front of it
        ];
        assert_eq!(reachable_node_ids(&nodes, &region), vec![1, 2, 3]);
        // A taller region takes in the nodes above and below the band, not those beside it.
        let taller = scan_region(&base, 0.3, [lo - 0.05, hi + 0.05]);
        assert_eq!(reachable_node_ids(&nodes, &taller), vec![0, 1, 2, 3, 4]);
        // Reports written before the setting existed read back with the trials' band.
        let mut old = serde_json::to_value(ScanSettings::default()).unwrap();
        old.as_object_mut().unwrap().remove("region_height_m");
        assert_eq!(serde_json::from_value::<ScanSettings>(old).unwrap(), ScanSettings::default());
    }

    #[test]
    fn a_sweep_views_alternatives_look_at_its_point_from_the_two_distances() {
        let target = Vector3::new(0.65, 0.1, 1.7);
        let v = Viewpoint::new(target - Vector3::new(0.45, 0.0, 0.0), target);
        let alternatives = sweep_alternatives(&v, 0.45);
        // 2 distances × 5 turns × 3 tilts, less the view itself.
        assert_eq!(alternatives.len(), 29);
        assert!(alternatives.iter().all(|a| a.camera_m != v.camera_m && a.target_m == target));
        for a in &alternatives {
            let d = (a.target_m - a.camera_m).norm();
            assert!((d - 0.45).abs() < 1e-12 || (d - 0.35).abs() < 1e-12, "{d}");
        }
        // Tilts come first: the first alternative is the camera 20° below the point, looking up.
        let up = alternatives[0].target_m - alternatives[0].camera_m;
        assert!((up.z / up.norm() - 20f64.to_radians().sin()).abs() < 1e-12 && up.y == 0.0, "{up}");
    }

    #[test]
    fn settings_are_checked_field_by_field() {
        assert!(ScanSettings::default().validate().is_ok());
        type Mutation = fn(&mut ScanSettings);
        let nbv = |targets, yaw_deg, stride| GlobalPhase::NextBestView {
            targets,
            yaw_deg,
            stride,
            measure: GainMeasure::VoxelGain,
        };
        assert!(ScanSettings {
            global: GlobalPhase::next_best_view(GainMeasure::VoxelGain),
            ..ScanSettings::default()
        }
        .validate()
        .is_ok());
        let global: [(&str, GlobalPhase); 4] = [
            ("scan.global.targets", nbv(0, 30.0, 16)),
            ("scan.global.yaw_deg", nbv(12, 90.0, 16)),
            ("scan.global.yaw_deg", nbv(12, f64::NAN, 16)),
            ("scan.global.stride", nbv(12, 30.0, 0)),
        ];
        for (field, g) in global {
            let err = ScanSettings { global: g, ..ScanSettings::default() }.validate().unwrap_err().to_string();
            assert!(err.contains(field), "{field}: {err}");
        }
        let cases: [(&str, Mutation); 8] = [
            ("scan.sweep_views", |s| s.sweep_views = 0),
            ("scan.sweep_standoff_m", |s| s.sweep_standoff_m = f64::NAN),
            ("scan.region_half_width_m", |s| s.region_half_width_m = 0.0),
            ("scan.region_height_m", |s| s.region_height_m = [1.0, 1.0]),
            ("scan.region_height_m", |s| s.region_height_m = [-0.1, 1.0]),
            ("scan.region_height_m", |s| s.region_height_m = [0.2, f64::INFINITY]),
            ("scan.local_sigma_m", |s| s.local_sigma_m = -0.001),
            ("scan.local_camera_half_m", |s| s.local_camera_half_m[2] = f64::INFINITY),
        ];
        for (field, mutate) in cases {
            let mut s = ScanSettings::default();
            mutate(&mut s);
            let err = s.validate().unwrap_err().to_string();
            assert!(err.contains(field), "{field}: {err}");
        }
    }

    #[test]
    fn a_scan_needs_a_plant() {
        let config = TrialConfig::occlusion(None);
        let err = prepare_scan(&config, ScanSettings::default()).err().expect("refused").to_string();
        assert!(err.contains("scene") && err.contains("plant"), "{err}");
    }
}
