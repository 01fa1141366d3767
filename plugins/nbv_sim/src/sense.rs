//! The sense stage: the RGB-D camera entity, its view, and the frame it renders at each view.

use bevy::prelude::*;

use nbv_core::camera::{CameraIntrinsics, Viewpoint};

use crate::scene::Scene;
use crate::sensor::{render_frame, DepthNoise, RgbdFrame};
use crate::{NbvSet, TrialSeed};

/// The sense stage: spawns the camera entity ([`SensorCamera`], [`CurrentView`]) at the start
/// view and renders its frame ([`SensorFrame`]) in [`NbvSet::Sense`].
#[derive(Clone, Copy, Debug)]
pub struct SensePlugin {
    /// The camera's pinhole intrinsics and depth range.
    pub intrinsics: CameraIntrinsics,
    /// The depth image's noise model.
    pub depth_noise: DepthNoise,
    /// View 0, the predefined start view.
    pub start_view: Viewpoint,
}

impl Plugin for SensePlugin {
    fn build(&self, app: &mut App) {
        app.world_mut().spawn(camera_at_start(self.intrinsics, self.depth_noise, self.start_view));
        app.init_resource::<SensorFrame>().add_systems(Update, sense.in_set(NbvSet::Sense));
    }
}

/// The camera's view, ξ_k and k: a component of the one [`SensorCamera`] entity, whose
/// `Transform` follows it. Systems read it with `Single<&CurrentView>`.
#[derive(Component, Clone, Copy, Debug)]
pub struct CurrentView {
    /// The viewpoint ξ_k.
    pub view: Viewpoint,
    /// The view index k (0 is the predefined start view).
    pub index: usize,
}

/// The frame rendered this tick.
#[derive(Resource, Default)]
pub struct SensorFrame(pub Option<RgbdFrame>);

pub(crate) fn sense(
    seed: Res<TrialSeed>,
    truth: Res<Scene>,
    camera: Single<(&SensorCamera, &CurrentView)>,
    mut frame: ResMut<SensorFrame>,
) {
    let (sensor, view) = *camera;
    frame.0 = Some(render_frame(
        &truth.raycaster,
        &sensor.intrinsics,
        &view.view.pose(),
        &sensor.depth_noise,
        nbv_core::seed::depth_noise_frame(seed.0, view.index as u64),
    ));
}

/// The RGB-D camera: an entity whose `Transform` is the optical frame's pose (x right, y down,
/// z forward) at the current view. Its intrinsics and depth noise (the trial's, at spawn) are
/// the ones every stage renders, detects, scores, fuses and plans with: systems read them here.
#[derive(Component, Debug, Clone, Copy)]
pub struct SensorCamera {
    /// Pinhole intrinsics and depth range.
    pub intrinsics: nbv_core::camera::CameraIntrinsics,
    /// The depth image's noise model.
    pub depth_noise: crate::sensor::DepthNoise,
}

/// The camera entity at the start view: the sensor, its view and its pose.
pub(crate) fn camera_at_start(
    intrinsics: nbv_core::camera::CameraIntrinsics,
    depth_noise: crate::sensor::DepthNoise,
    start: Viewpoint,
) -> impl Bundle {
    (
        Name::new("camera"),
        SensorCamera { intrinsics, depth_noise },
        CurrentView { view: start, index: 0 },
        crate::convert::to_transform(&start.pose()),
    )
}
