//! The fuse stage: the map (the 4D voxel grid) and the fusion of each view's depth and labels
//! into it.

use bevy::prelude::*;

use nbv_core::detection::label_image;
use nbv_core::fusion::fuse_depth;
use nbv_core::grid::{FusionParams, GridSpec, Roi, VoxelGrid};
use nbv_core::CoreError;

use crate::{CurrentView, DetectionsThisView, NbvSet, SensorCamera, SensorFrame, TrialWarning};

/// The fuse stage: owns the map ([`Perception`]) and fuses each view's frame into it in
/// [`NbvSet::Fuse`].
#[derive(Clone, Copy, Debug)]
pub struct FusePlugin {
    spec: GridSpec,
    roi: Roi,
    params: FusionParams,
}

impl FusePlugin {
    /// A map of `spec` around `roi`, fused with `params`; fails here, not when the app is
    /// built, on a grid the map cannot be made of.
    pub fn new(spec: GridSpec, roi: Roi, params: FusionParams) -> Result<Self, CoreError> {
        VoxelGrid::check(&roi, &params)?;
        Ok(Self { spec, roi, params })
    }
}

impl Plugin for FusePlugin {
    fn build(&self, app: &mut App) {
        let grid = VoxelGrid::new(self.spec, self.roi, self.params).expect("checked by FusePlugin::new");
        app.insert_resource(Perception { grid }).add_systems(Update, fuse.in_set(NbvSet::Fuse));
    }
}

/// The map: the 4D voxel grid. (The node tracker's tracks are entities, [`TrackedNode`].)
#[derive(Resource)]
pub struct Perception {
    /// The 4D voxel grid.
    pub grid: VoxelGrid,
}

pub(crate) fn fuse(
    camera: Single<(&SensorCamera, &CurrentView)>,
    frame: Res<SensorFrame>,
    detections: Res<DetectionsThisView>,
    mut perception: ResMut<Perception>,
    mut warnings: MessageWriter<TrialWarning>,
) {
    let Some(frame) = frame.0.as_ref() else { return };
    let (sensor, view) = *camera;
    let labels = label_image(sensor.intrinsics.pixel_count(), &detections.masks);
    let started = std::time::Instant::now();
    match fuse_depth(&mut perception.grid, &sensor.intrinsics, &frame.pose, &frame.depth, Some(&labels)) {
        Ok(stats) => debug!("view {}: fused in {:.1} ms: {stats:?}", view.index, started.elapsed().as_secs_f64() * 1e3),
        Err(e) => {
            warnings.write(TrialWarning::Fusion { view: view.index, error: e });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn a_map_that_cannot_be_made_fails_in_new_and_a_good_one_builds() {
        let spec = GridSpec::centred(Vector3::new(0.6, 0.0, 1.0), Vector3::new(0.1, 0.1, 0.1), 0.01).unwrap();
        let roi = Roi { centre_m: Vector3::new(0.6, 0.0, 1.0), edge_m: 0.06 };
        let bad_roi = Roi { edge_m: f64::NAN, ..roi };
        assert!(FusePlugin::new(spec, bad_roi, FusionParams::default()).is_err());
        let bad_params = FusionParams { prob_hit: 1.5, ..FusionParams::default() };
        assert!(FusePlugin::new(spec, roi, bad_params).is_err());
        let mut app = App::new();
        app.add_plugins(FusePlugin::new(spec, roi, FusionParams::default()).unwrap());
        assert_eq!(app.world().resource::<Perception>().grid.spec().dims, spec.dims);
    }
}
