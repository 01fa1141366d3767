//! Criterion benches of the core in the paper's setting (960 × 540, 2 mm grid, 128 samples).

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::Vector3;
use nbv_core::prelude::*;
use nbv_core::synthetic::SyntheticScene;
use strum::IntoEnumIterator;

fn bench_fusion(c: &mut Criterion) {
    let scene = SyntheticScene::cluttered_roi();
    let camera = CameraIntrinsics::realsense_l515();
    let view = scene.arc_views(1, 0.0)[0];
    let depth = scene.render_depth(&camera, &view);
    let mut grid = scene.paper_grid();
    c.bench_function("fuse_depth 960x540 into 150x150x350", |b| {
        b.iter(|| fuse_depth(&mut grid, &camera, &view.pose(), &depth, None).unwrap())
    });
    // From 12 cm, as a trial's views near the leaves: the clutter's silhouettes cover the image.
    let near = Viewpoint::new(scene.roi.centre_m - Vector3::new(0.12, 0.0, 0.0), scene.roi.centre_m);
    let near_depth = scene.render_depth(&camera, &near);
    c.bench_function("fuse_depth 960x540 into 150x150x350 from 12 cm", |b| {
        b.iter(|| fuse_depth(&mut grid, &camera, &near.pose(), &near_depth, None).unwrap())
    });
    // From 10 mm outside the grid's face, as the node experiment's camera region allows (16 cm
    // from the ROI centre): nearer than the rays' walked first 12 mm, farther than the 5 mm
    // that need the walk.
    let face = Viewpoint::new(scene.roi.centre_m - Vector3::new(0.16, 0.0, 0.0), scene.roi.centre_m);
    let face_depth = scene.render_depth(&camera, &face);
    c.bench_function("fuse_depth 960x540 into 150x150x350 from 10 mm outside", |b| {
        b.iter(|| fuse_depth(&mut grid, &camera, &face.pose(), &face_depth, None).unwrap())
    });
}

/// The bench scene's grid after three views on an arc around the ROI (the utility's and the
/// metrics' map).
fn grid_after_three_views(scene: &SyntheticScene, camera: &CameraIntrinsics) -> VoxelGrid {
    let mut grid = scene.paper_grid();
    for v in scene.arc_views(3, 1.2) {
        let depth = scene.render_depth(camera, &v);
        fuse_depth(&mut grid, camera, &v.pose(), &depth, None).unwrap();
    }
    grid
}

fn bench_utility(c: &mut Criterion) {
    let scene = SyntheticScene::cluttered_roi();
    let camera = CameraIntrinsics::realsense_l515();
    let grid = grid_after_three_views(&scene, &camera);
    let view = Viewpoint::new(Vector3::new(-0.33, 0.1, 1.05), scene.roi.centre_m);
    let cfg = UtilityConfig::default();
    c.bench_function("utility+gradient 960x540x128", |b| {
        b.iter(|| UtilityRequest::new(&grid, &camera, &view, &cfg).evaluate().map(|e| e.utility).unwrap())
    });
    // Each ray marcher this CPU runs, so their speed-up can be read off one report.
    for backend in Backend::iter().filter(|b| b.is_available()) {
        c.bench_function(&format!("utility+gradient 960x540x128 {}", backend.name()), |b| {
            b.iter(|| {
                UtilityRequest::new(&grid, &camera, &view, &cfg)
                    .with_backend(backend)
                    .evaluate()
                    .map(|e| e.utility)
                    .unwrap()
            })
        });
    }
    // The voxel gain G on the same view, with its gradient and value only.
    c.bench_function("voxel_gain+gradient 960x540x128", |b| {
        b.iter(|| {
            UtilityRequest::new(&grid, &camera, &view, &cfg)
                .with_measure(GainMeasure::VoxelGain)
                .evaluate()
                .map(|e| e.utility)
                .unwrap()
        })
    });
    c.bench_function("voxel_gain value 960x540x128", |b| {
        b.iter(|| {
            UtilityRequest::new(&grid, &camera, &view, &cfg)
                .with_measure(GainMeasure::VoxelGain)
                .value_only()
                .evaluate()
                .map(|e| e.utility)
                .unwrap()
        })
    });
    // G with the chord visits (each ray's length inside the voxels it crosses).
    for gradient in [true, false] {
        let what = if gradient { "voxel_gain_chord+gradient" } else { "voxel_gain_chord value" };
        c.bench_function(&format!("{what} 960x540x128"), |b| {
            b.iter(|| {
                let request =
                    UtilityRequest::new(&grid, &camera, &view, &cfg).with_measure(GainMeasure::VoxelGainChord);
                let request = if gradient { request } else { request.value_only() };
                request.evaluate().map(|e| e.utility).unwrap()
            })
        });
    }
    // G with each marcher of the rays' transmittance this CPU runs (its visits are summed one
    // ray at a time by every one of them).
    for backend in Backend::iter().filter(|b| b.is_available()) {
        for gradient in [true, false] {
            let what = if gradient { "voxel_gain+gradient" } else { "voxel_gain value" };
            c.bench_function(&format!("{what} 960x540x128 {}", backend.name()), |b| {
                b.iter(|| {
                    let request = UtilityRequest::new(&grid, &camera, &view, &cfg)
                        .with_measure(GainMeasure::VoxelGain)
                        .with_backend(backend);
                    let request = if gradient { request } else { request.value_only() };
                    request.evaluate().map(|e| e.utility).unwrap()
                })
            });
        }
    }
    let strided = UtilityConfig { stride: 8, ..cfg };
    c.bench_function("utility+gradient stride 8", |b| {
        b.iter(|| UtilityRequest::new(&grid, &camera, &view, &strided).evaluate().map(|e| e.utility).unwrap())
    });
}

/// A trial's F1 after three views: the occupied voxel centres in the 6 cm cube around the node
/// against its surface at the scenes' ground-truth density (one point per mm², here evenly
/// spread over the target sphere: about 1 800 points), 2 mm match distance.
fn bench_metrics(c: &mut Criterion) {
    let scene = SyntheticScene::cluttered_roi();
    let camera = CameraIntrinsics::realsense_l515();
    let grid = grid_after_three_views(&scene, &camera);
    let target = scene.spheres[0];
    let n = (4.0 * std::f64::consts::PI * target.radius_m.powi(2) * 1e6).round() as usize;
    // A Fibonacci lattice: n nearly evenly spaced points on the sphere.
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let truth: Vec<Vector3<f64>> = (0..n)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let (r, a) = ((1.0 - z * z).sqrt(), golden * i as f64);
            target.centre_m + target.radius_m * Vector3::new(r * a.cos(), r * a.sin(), z)
        })
        .collect();
    c.bench_function("reconstruction_f1 6 cm cube 2 mm", |b| {
        b.iter(|| reconstruction_f1(&grid, &target.centre_m, &truth, 0.06, 0.002))
    });
}

fn bench_tracking(c: &mut Criterion) {
    let dets: Vec<Detection3d> = (0..20)
        .map(|i| Detection3d {
            position_m: Vector3::new(0.0, 0.03 * i as f64, 1.0),
            variance_along_view_m2: 1e-4,
            view_dir: Vector3::x(),
            class: nbv_core::class::NodeClass::ALL[i % 2],
            score: 0.9,
        })
        .collect();
    c.bench_function("tracker update 20 detections x 20 tracks", |b| {
        b.iter_batched(
            || {
                let mut t = NodeTracker::new(TrackerParams::default());
                t.update(&dets).unwrap();
                t
            },
            |mut t| t.update(&dets).unwrap(),
            criterion::BatchSize::SmallInput,
        )
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10).measurement_time(std::time::Duration::from_secs(4));
    targets = bench_fusion, bench_utility, bench_metrics, bench_tracking
}
criterion_main!(benches);
