//! Criterion benches of the simulated world's per-trial and per-view work on the default trial
//! (stage4's middle node, view 0, the L515's 960 × 540 frame).

use criterion::{criterion_group, criterion_main, Criterion};
use nbv_core::camera::CameraIntrinsics;
use nbv_scene::config::TrialConfig;
use nbv_scene::detector::node_visibility;
use nbv_scene::scene::SceneTruth;
use nbv_scene::sensor::{render_frame, render_frame_by_rays, DepthNoise};

/// A trial's set-up: the plant's meshes, its ground-truth points and the BVH the rays use.
fn bench_scene(c: &mut Criterion) {
    let config = TrialConfig::default_plant();
    c.bench_function("scene build stage4", |b| b.iter(|| SceneTruth::build(&config).unwrap()));
}

/// A view's sensing: the depth buffer, its reference by one ray per pixel, and every node's
/// visibility (each node's footprint cast against the scene) on the rendered frame.
fn bench_sensor(c: &mut Criterion) {
    // A trial's process has freed large buffers by its first frame, which raises glibc's
    // dynamic mmap threshold, so a frame's buffers are then reused from the heap. A fresh bench
    // process would map and fault them in for every frame instead (17 ms against 7.5 ms a frame
    // on a 2-core EPYC): free one large buffer first, as the trial's process has.
    drop(std::hint::black_box(vec![1u8; 24 << 20]));
    let truth = SceneTruth::build(&TrialConfig::default_plant()).unwrap();
    let camera = CameraIntrinsics::realsense_l515();
    let pose = truth.start_view.pose();
    let noise = DepthNoise::default();
    c.bench_function("render_frame 960x540 stage4", |b| {
        b.iter(|| render_frame(&truth.raycaster, &camera, &pose, &noise, 1))
    });
    c.bench_function("render_frame_by_rays 960x540 stage4", |b| {
        b.iter(|| render_frame_by_rays(&truth.raycaster, &camera, &pose, &noise, 1))
    });
    let frame = render_frame(&truth.raycaster, &camera, &pose, &noise, 1);
    c.bench_function("node_visibility every node stage4", |b| {
        b.iter(|| node_visibility(&frame, &camera, &truth.raycaster))
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10).measurement_time(std::time::Duration::from_secs(4));
    targets = bench_scene, bench_sensor
}
criterion_main!(benches);
