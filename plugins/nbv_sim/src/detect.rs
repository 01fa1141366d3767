//! The detect stage: every node's true visibility in the frame, the detector's instance masks
//! and their 3D localisation.

use bevy::prelude::*;

use nbv_core::detection::{localize_mask, InstanceMask};
use nbv_core::tracker::Detection3d;

use crate::detector::{node_visibility, DetectorInput, NodeVisibility, SimulatedDetector};
use crate::scene::Scene;
use crate::{ActiveDetector, CurrentView, NbvSet, SensorCamera, SensorFrame, TrialWarning};

/// The detect stage: measures the nodes' visibility ([`NodeVisibilityThisView`]), runs the
/// detector ([`ActiveDetector`], the simulated Mask R-CNN) and localises its masks
/// ([`DetectionsThisView`]) in [`NbvSet::Detect`].
#[derive(Clone)]
pub struct DetectPlugin {
    /// The detector the trial starts with (validated and seeded when it was made).
    pub detector: SimulatedDetector,
}

impl Plugin for DetectPlugin {
    fn build(&self, app: &mut App) {
        app.insert_resource(ActiveDetector(Box::new(self.detector.clone())))
            .init_resource::<DetectionsThisView>()
            .init_resource::<NodeVisibilityThisView>()
            .add_systems(Update, (measure_visibility, detect).chain().in_set(NbvSet::Detect));
    }
}

/// Minimum masked pixels with depth to localise a detection.
const MIN_LOCALIZE_POINTS: usize = 20;

/// This tick's detections: masks, their 3D estimates and the tracks they joined.
#[derive(Resource, Default, Debug, Clone)]
pub struct DetectionsThisView {
    /// Instance masks from the detector.
    pub masks: Vec<InstanceMask>,
    /// 3D estimates, one per localisable mask.
    pub localized: Vec<Detection3d>,
    /// Track id of each 3D estimate.
    pub track_ids: Vec<u32>,
}

/// Every node's true visibility in this view's frame (pixels seen and unoccluded), measured once
/// and shared by the simulated detector and the evaluation.
#[derive(Resource, Default, Debug, Clone)]
pub struct NodeVisibilityThisView(pub Vec<NodeVisibility>);

/// Measures every node's visibility in the frame just sensed.
pub(crate) fn measure_visibility(
    sensor: Single<&SensorCamera>,
    truth: Res<Scene>,
    frame: Res<SensorFrame>,
    mut visibility: ResMut<NodeVisibilityThisView>,
) {
    visibility.0 = frame.0.as_ref().map_or_else(Vec::new, |f| node_visibility(f, &sensor.intrinsics, &truth.raycaster));
}

/// What a detector looks at in a view: the scene, the camera and its view, its frame and the
/// nodes' visibility in it.
#[derive(bevy::ecs::system::SystemParam)]
pub(crate) struct SensedView<'w, 's> {
    truth: Res<'w, Scene>,
    camera: Single<'w, 's, (&'static SensorCamera, &'static CurrentView)>,
    frame: Res<'w, SensorFrame>,
    visibility: Res<'w, NodeVisibilityThisView>,
}

pub(crate) fn detect(
    sensed: SensedView,
    mut detector: ResMut<ActiveDetector>,
    mut out: ResMut<DetectionsThisView>,
    mut warnings: MessageWriter<TrialWarning>,
) {
    let SensedView { truth, camera, frame, visibility } = sensed;
    let Some(frame) = frame.0.as_ref() else { return };
    let (sensor, view) = *camera;
    let input = DetectorInput {
        frame,
        intrinsics: &sensor.intrinsics,
        scene: &truth.raycaster,
        visibility: &visibility.0,
        frame_index: view.index as u64,
    };
    let masks = match detector.0.detect(&input) {
        Ok(m) => m,
        Err(e) => {
            warnings.write(TrialWarning::Detector {
                view: view.index,
                detector: detector.0.name().to_owned(),
                error: e,
            });
            Vec::new()
        }
    };
    let localized = masks
        .iter()
        .filter_map(|m| localize_mask(m, &frame.depth, &sensor.intrinsics, &frame.pose, MIN_LOCALIZE_POINTS))
        .collect();
    *out = DetectionsThisView { masks, localized, track_ids: Vec::new() };
}
