//! Fusing a depth + semantic frame into the [`VoxelGrid`] (paper §IV-B, OctoMap-style).
//!
//! Every pixel casts a ray from the camera to its measured point. The ray is clipped to the grid
//! and walked with the exact 3D-DDA of Amanatides & Woo (1987): each voxel it crosses gets a miss,
//! the voxel holding the measured point a hit. A pixel with no return (0, or a depth outside the
//! camera's range) marks free space up to the maximum range; an unmeasurable pixel (NaN) is
//! skipped.
//!
//! As in OctoMap's `insertPointCloud`, a voxel is updated at most once per frame, and a voxel that
//! is both hit and crossed in the same frame counts as hit. This makes the frame's effect the union
//! of per-ray sets, so the result is independent of the order in which rays run: rays are walked
//! on all cores into two shared bitsets, then the bitsets are applied voxel by voxel. The same
//! frames give the same grid bit for bit whatever the number of threads.
//!
//! The modules, by concept: `rays` (a frame's pixel segments), `marks` (the per-frame bitsets),
//! `dda` (the ray walk, the reference [`FusionMethod::RayWalk`]) and `voxel_centric` (the default
//! [`FusionMethod::VoxelCentric`], which finds the same voxels from the voxels' side); this
//! module checks the inputs, runs one of the two and applies the marks and labels to the grid.

mod dda;
mod marks;
mod rays;
mod voxel_centric;

pub use dda::traverse_segment;

/// Whether this CPU runs the fusion loops compiled for AVX2 (the same bits either way).
#[cfg(target_arch = "x86_64")]
fn use_avx2() -> bool {
    #[cfg(test)]
    if tests::SCALAR_ONLY.load(std::sync::atomic::Ordering::Relaxed) {
        return false;
    }
    std::is_x86_feature_detected!("avx2")
}
pub(crate) use marks::FrameMarks;

use nalgebra::Isometry3;

use crate::camera::CameraIntrinsics;
use crate::class::NodeClass;
use crate::frame::{DepthImage, PixelLabel};
use crate::grid::VoxelGrid;
use crate::CoreError;
use rayon::prelude::*;
use rays::FrameRays;

/// What one fused frame did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FusionStats {
    /// Pixels with a valid depth return.
    pub valid_pixels: usize,
    /// Pixels that marked free space to the maximum range.
    pub free_rays: usize,
    /// Voxels updated as occupied.
    pub voxels_hit: usize,
    /// Voxels updated as free.
    pub voxels_missed: usize,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum FusionMethod {
    /// Voxel-centric: each candidate voxel looks for one pixel ray that crosses it, with the
    /// exact segment–cube test the DDA implies (the default; ~5× faster on a full frame).
    #[default]
    VoxelCentric,
    /// Ray-centric: walk every ray with [`traverse_segment`] (the reference).
    RayWalk,
}

/// Fuses one depth frame (and optionally its per-pixel semantic labels) taken from `pose`.
///
/// `pose` maps camera-frame points (see [`crate::camera`]) to world coordinates. `labels`, when
/// given, has one entry per pixel; pixels without one are treated as background.
pub fn fuse_depth(
    grid: &mut VoxelGrid,
    intrinsics: &CameraIntrinsics,
    pose: &Isometry3<f64>,
    depth: &DepthImage,
    labels: Option<&[PixelLabel]>,
) -> Result<FusionStats, CoreError> {
    fuse_depth_with(grid, intrinsics, pose, depth, labels, FusionMethod::default())
}

/// [`fuse_depth`] with an explicit [`FusionMethod`].
pub fn fuse_depth_with(
    grid: &mut VoxelGrid,
    intrinsics: &CameraIntrinsics,
    pose: &Isometry3<f64>,
    depth: &DepthImage,
    labels: Option<&[PixelLabel]>,
    method: FusionMethod,
) -> Result<FusionStats, CoreError> {
    if depth.width != intrinsics.width || depth.height != intrinsics.height {
        return Err(CoreError::InvalidInput(format!(
            "depth image is {}×{} but the camera is {}×{}",
            depth.width, depth.height, intrinsics.width, intrinsics.height
        )));
    }
    if labels.is_some_and(|l| l.len() != depth.depth_m.len()) {
        return Err(CoreError::InvalidInput("label image size differs from the depth image".into()));
    }
    if !pose.translation.vector.iter().all(|v| v.is_finite()) || !pose.rotation.coords.iter().all(|v| v.is_finite()) {
        return Err(CoreError::InvalidInput(format!("camera pose is not finite: {pose:?}")));
    }
    grid.scratch.clear();
    let spec = *grid.spec();
    let roi_box = *grid.roi_box();
    let params = *grid.params();
    let rot = pose.rotation.to_rotation_matrix().into_inner();
    let origin = pose.translation.vector;
    let w = depth.width as usize;

    let rays = FrameRays { intrinsics, depth, rot, origin, free_space_on_no_return: params.free_space_on_no_return };
    // Per pixel, what the voxel tests need: the segment's inverse direction and its length as
    // `f32`; and, for the voxel-centric method, its hit voxel. One pass, row by row, each row
    // in a branch-free loop (`FrameRays::fill_row`) and then its hits.
    let mut inv_d = std::mem::take(&mut grid.scratch.inv_d);
    inv_d.resize(depth.depth_m.len(), [0.0; 3]);
    let mut lengths = std::mem::take(&mut grid.scratch.lengths);
    lengths.resize(depth.depth_m.len(), 0.0);
    let marks = &grid.scratch;
    let mark_hits = method == FusionMethod::VoxelCentric;
    // Each pixel column's unit-depth ray x, as `pixel_ray` computes it (one division per column).
    let ray_x: Vec<f64> = (0..w).map(|u| intrinsics.pixel_ray(u as f64, 0.0).x).collect();
    let dims = spec.dims.map(|d| d as f64);
    let (valid_pixels, free_rays) = inv_d
        .par_chunks_mut(w)
        .zip(lengths.par_chunks_mut(w))
        .enumerate()
        .map_init(
            || (vec![[0.0; 3]; w], vec![rays::SegmentKind::None; w]),
            |(end_grid, kind), (v, (inv_row, len_row))| {
                let row = rays::RowSegments { inv_d: inv_row, lengths: len_row, end_grid, kind };
                rays.fill_row(v, &ray_x, &spec, row);
                let mut counts = (0, 0);
                for (g, &kind) in end_grid.iter().zip(kind.iter()) {
                    match kind {
                        rays::SegmentKind::Hit => {
                            counts.0 += 1;
                            // The voxel holding the measured point (`GridSpec::voxel_of`'s test).
                            if mark_hits && (0..3).all(|a| g[a] >= 0.0 && g[a] < dims[a]) {
                                let idx = spec.linear(g[0] as usize, g[1] as usize, g[2] as usize);
                                FrameMarks::set(&marks.hit, idx);
                            }
                        }
                        rays::SegmentKind::Free => counts.1 += 1,
                        rays::SegmentKind::None => {}
                    }
                }
                counts
            },
        )
        .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    let mut stats = FusionStats { valid_pixels, free_rays, ..Default::default() };

    match method {
        FusionMethod::RayWalk => dda::walk_rays(&spec, &rays, marks),
        FusionMethod::VoxelCentric => voxel_centric::mark_crossed_voxels(&spec, &rays, &inv_d, &lengths, marks),
    }

    // Node-labelled hits in the ROI (the only voxels whose semantics can change, see grid docs).
    let mut best: Vec<Option<(f32, NodeClass)>> = vec![None; roi_box.len()];
    if let Some(labels) = labels {
        // Labels first: most pixels are background, and their segments need not be recomputed.
        for (p, l) in labels.iter().enumerate() {
            let Some(class) = l.class else { continue };
            let Some(seg) = rays.segment(p % w, p / w, p) else { continue };
            if !seg.is_hit {
                continue;
            }
            let Some(vox) = spec.voxel_of(&seg.end) else { continue };
            if !roi_box.contains(vox) {
                continue;
            }
            // Highest score wins, ties to the fruit node (order-free).
            let li = roi_box.local_index(vox);
            let better = match best[li] {
                None => true,
                Some((s, c)) => l.score > s || (l.score == s && class < c),
            };
            if better {
                best[li] = Some((l.score, class));
            }
        }
    }
    let words = spec.voxel_count().div_ceil(64);
    for wi in 0..words {
        let h = marks.hit_word(wi);
        stats.voxels_hit += h.count_ones() as usize;
        stats.voxels_missed += (marks.miss_word(wi) & !h).count_ones() as usize;
    }

    grid.scratch.inv_d = inv_d;
    grid.scratch.lengths = lengths;
    grid.apply_occupancy_marks();
    let background = params.background_prob;
    let marks = &grid.scratch;
    let flags: Vec<(bool, bool)> = roi_box
        .iter()
        .map(|v| {
            let idx = spec.linear(v[0], v[1], v[2]);
            (marks.is_hit(idx), marks.is_miss(idx))
        })
        .collect();
    grid.apply_semantic(|v| {
        let l = roi_box.local_index(v);
        match best[l] {
            Some((score, class)) => Some((Some(class), score as f64)),
            None if flags[l].0 || flags[l].1 => Some((None, background)),
            None => None,
        }
    });
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Set by [`scalar_and_avx2_fusion_agree_exactly`]: the fusion loops take their baseline
    /// x86-64 copies.
    pub(super) static SCALAR_ONLY: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);
    use crate::grid::{FusionParams, GridSpec, Roi};
    use nalgebra::Vector3;
    use rand::{Rng, SeedableRng};

    fn spec() -> GridSpec {
        GridSpec::centred(Vector3::zeros(), Vector3::new(0.05, 0.04, 0.06), 0.002).unwrap()
    }

    #[test]
    fn fusing_a_wall_marks_free_space_then_the_hit() {
        let spec = spec();
        let roi = Roi { centre_m: Vector3::zeros(), edge_m: 0.02 };
        let mut grid = VoxelGrid::new(spec, roi, FusionParams::default()).unwrap();
        let k = CameraIntrinsics::realsense_l515().downscaled(40);
        // Camera 0.2 m in front (−x) looking along +x at a wall at x = 0.01.
        let vp = crate::camera::Viewpoint::new(Vector3::new(-0.2, 0.0, 0.0), Vector3::zeros());
        let pose = vp.pose();
        let mut depth = DepthImage::new(k.width, k.height);
        for d in depth.depth_m.iter_mut() {
            *d = 0.211;
        }
        let stats = fuse_depth(&mut grid, &k, &pose, &depth, None).unwrap();
        assert_eq!(stats.valid_pixels, k.pixel_count());
        // Points along the ray of the pixel nearest the image centre.
        let ray = k.pixel_ray((k.width / 2) as f64, (k.height / 2) as f64);
        let at = |z: f64| spec.voxel_of(&(pose * nalgebra::Point3::from(ray * z)).coords).unwrap();
        let (hit, free, behind) = (at(0.211), at(0.19), at(0.222));
        assert!((grid.occupancy_prob(hit) - 0.7).abs() < 1e-3);
        assert!((grid.occupancy_prob(free) - 0.4).abs() < 1e-3);
        assert_eq!(grid.occupancy_prob(behind), 0.5);
        assert!(grid.is_observed(free) && !grid.is_observed(behind));
        // Repeated frames converge to the clamps and never leave (0, 1).
        for _ in 0..30 {
            fuse_depth(&mut grid, &k, &pose, &depth, None).unwrap();
        }
        assert!((grid.occupancy_prob(hit) - 0.971).abs() < 1e-3);
        assert!((grid.occupancy_prob(free) - 0.1192).abs() < 1e-3);
        assert!(grid.roi_coverage() > 0.0 && grid.roi_coverage() < 1.0);
    }

    #[test]
    fn a_fused_frame_and_a_clone_are_other_map_versions() {
        let spec = spec();
        let roi = Roi { centre_m: Vector3::zeros(), edge_m: 0.02 };
        let mut grid = VoxelGrid::new(spec, roi, FusionParams::default()).unwrap();
        let other = VoxelGrid::new(spec, roi, FusionParams::default()).unwrap();
        // Two empty grids hold the same contents, but each changes on its own from here on.
        assert_ne!(grid.version(), other.version());
        let before = grid.version();
        assert_eq!(grid.version(), before, "reading a grid does not change its version");
        let k = CameraIntrinsics::realsense_l515().downscaled(40);
        let pose = crate::camera::Viewpoint::new(Vector3::new(-0.2, 0.0, 0.0), Vector3::zeros()).pose();
        let mut depth = DepthImage::new(k.width, k.height);
        depth.depth_m.fill(0.211);
        let copy = grid.clone();
        assert_ne!(copy.version(), before, "a clone is changed apart from its original");
        fuse_depth(&mut grid, &k, &pose, &depth, None).unwrap();
        let after = grid.version();
        assert_eq!(after.map, before.map);
        assert!(after.revision > before.revision, "{before:?} -> {after:?}");
        // A frame that fails validation changes nothing, version included.
        let short = DepthImage::new(k.width, k.height - 1);
        assert!(fuse_depth(&mut grid, &k, &pose, &short, None).is_err());
        assert_eq!(grid.version(), after);
    }

    #[test]
    fn fusion_is_identical_on_one_or_many_threads() {
        let spec = spec();
        let roi = Roi { centre_m: Vector3::zeros(), edge_m: 0.02 };
        let k = CameraIntrinsics::realsense_l515().downscaled(8);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut depth = DepthImage::new(k.width, k.height);
        for d in depth.depth_m.iter_mut() {
            *d = if rng.random_bool(0.1) { 0.0 } else { rng.random_range(0.15..0.3) };
        }
        let labels: Vec<PixelLabel> = (0..k.pixel_count())
            .map(|_| PixelLabel {
                class: [None, Some(NodeClass::Fruit), Some(NodeClass::Leaf)][rng.random_range(0..3)],
                score: rng.random_range(0.5..0.99),
            })
            .collect();
        let vp = crate::camera::Viewpoint::new(Vector3::new(-0.2, 0.01, 0.02), Vector3::zeros());
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let mut g = VoxelGrid::new(spec, roi, FusionParams::default()).unwrap();
                fuse_depth(&mut g, &k, &vp.pose(), &depth, Some(&labels)).unwrap();
                let occ: Vec<i16> = g.occupancy_raw().to_vec();
                let sem: Vec<(Option<NodeClass>, u64)> = g
                    .roi_box()
                    .iter()
                    .map(|v| {
                        let (c, p) = g.semantic(v);
                        (c, p.to_bits())
                    })
                    .collect();
                (occ, sem)
            })
        };
        assert_eq!(run(1), run(4));
    }

    #[test]
    fn voxel_centric_and_ray_walk_fusion_agree_exactly() {
        let spec = GridSpec::centred(Vector3::zeros(), Vector3::new(0.1, 0.08, 0.12), 0.002).unwrap();
        let roi = Roi { centre_m: Vector3::zeros(), edge_m: 0.03 };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        // Small images exercise the per-voxel search, the full-resolution one the whole-block
        // acceptance (its pixels are dense enough).
        for case in 0..11 {
            // Cases 7 and 8: the camera 3 mm in front of the grid's face (the edge of a camera
            // region), in 5 mm voxels (where 2ρ·|ray|max, 11 mm, sets the near walk) and in 2 mm.
            // Cases 9 and 10: 8 and 10 mm in front (the node experiment's gap), beyond the 5 mm
            // of the near walk but within its 12 mm walked length: no walk, the same grid.
            let spec = if case == 7 {
                GridSpec::centred(Vector3::zeros(), Vector3::new(0.1, 0.08, 0.12), 0.005).unwrap()
            } else {
                spec
            };
            let k = if (4..6).contains(&case) {
                CameraIntrinsics::realsense_l515()
            } else {
                CameraIntrinsics::realsense_l515().downscaled(3)
            };
            let cam =
                Vector3::new(-0.25 + 0.02 * case as f64, rng.random_range(-0.05..0.05), rng.random_range(-0.05..0.05));
            let vp = if case == 5 {
                // Looking past the grid's side: the camera plane cuts through the grid.
                crate::camera::Viewpoint::new(Vector3::new(-0.062, -0.2, 0.0), Vector3::new(-0.01, 0.1, 0.01))
            } else if case == 6 {
                // Inside the grid: voxels all around and behind the camera.
                crate::camera::Viewpoint::new(Vector3::new(-0.02, 0.01, -0.03), Vector3::new(0.05, 0.0, 0.02))
            } else if case >= 9 {
                let gap_m = if case == 9 { 0.008 } else { 0.010 };
                crate::camera::Viewpoint::new(Vector3::new(-0.05 - gap_m, 0.01, 0.0), Vector3::new(0.05, -0.01, 0.01))
            } else if case >= 7 {
                crate::camera::Viewpoint::new(Vector3::new(-0.053, 0.01, 0.0), Vector3::new(0.05, -0.01, 0.01))
            } else {
                crate::camera::Viewpoint::new(cam, Vector3::new(0.0, rng.random_range(-0.01..0.01), 0.0))
            };
            let mut depth = DepthImage::new(k.width, k.height);
            for (p, d) in depth.depth_m.iter_mut().enumerate() {
                *d = if case >= 4 {
                    // A smooth surface behind the grid's front half, with holes.
                    let u = (p % k.width as usize) as f32;
                    if rng.random_bool(0.02) {
                        0.0
                    } else {
                        0.27 + 0.01 * (u / 40.0).sin() + rng.random_range(-0.001..0.001)
                    }
                } else if rng.random_bool(0.15) {
                    0.0
                } else {
                    rng.random_range(0.15..0.32)
                };
            }
            let fuse = |method| {
                let mut g = VoxelGrid::new(spec, roi, FusionParams::default()).unwrap();
                let stats = fuse_depth_with(&mut g, &k, &vp.pose(), &depth, None, method).unwrap();
                (stats, g.occupancy_raw().to_vec())
            };
            let (sa, a) = fuse(FusionMethod::VoxelCentric);
            let (sb, b) = fuse(FusionMethod::RayWalk);
            assert_eq!(sa, sb, "case {case}");
            assert!(sa.voxels_missed > 1000, "case {case}: {sa:?}");
            let differ = a.iter().zip(&b).filter(|(x, y)| x != y).count();
            assert_eq!(differ, 0, "case {case}: {differ} voxels differ");
        }
    }

    #[test]
    fn voxel_centric_fusion_is_exact_on_the_bench_scene() {
        // Full resolution, the paper's 2 mm grid and clutter, from random views 0.12–0.6 m
        // away: every shortcut of the voxel-centric method (box and octant decisions, the
        // nearest-pixel test, the f32 length bounds, the bounding-box pixel rectangle) is hit.
        let scene = crate::synthetic::SyntheticScene::cluttered_roi();
        let k = CameraIntrinsics::realsense_l515();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for case in 0..4 {
            let dist = if case == 0 { 0.12 } else { rng.random_range(0.15..0.6) };
            let (az, el): (f64, f64) = (rng.random_range(-2.0..2.0), rng.random_range(-0.8..0.8));
            let cam = scene.roi.centre_m + Vector3::new(-az.cos() * el.cos(), az.sin() * el.cos(), el.sin()) * dist;
            let target = scene.roi.centre_m + Vector3::from_fn(|_, _| rng.random_range(-0.05..0.05));
            let view = crate::camera::Viewpoint::new(cam, target);
            let depth = scene.render_depth(&k, &view);
            let (mut a, mut b) = (scene.paper_grid(), scene.paper_grid());
            let sa = fuse_depth_with(&mut a, &k, &view.pose(), &depth, None, FusionMethod::VoxelCentric).unwrap();
            let sb = fuse_depth_with(&mut b, &k, &view.pose(), &depth, None, FusionMethod::RayWalk).unwrap();
            assert!(sa.voxels_missed > 100_000, "case {case}: the view sees the grid ({sa:?})");
            assert_eq!(sa, sb, "case {case}");
            assert!(a.occupied_voxels(0.0).eq(b.occupied_voxels(0.0)), "case {case}: the grids differ");
        }
    }

    #[test]
    fn scalar_and_avx2_fusion_agree_exactly() {
        // The loops compiled for AVX2 and their baseline copies run the same IEEE operations.
        let scene = crate::synthetic::SyntheticScene::cluttered_roi();
        let k = CameraIntrinsics::realsense_l515();
        let fuse_all = |scalar: bool| {
            SCALAR_ONLY.store(scalar, std::sync::atomic::Ordering::Relaxed);
            let mut g = scene.paper_grid();
            let stats: Vec<FusionStats> = scene
                .arc_views(3, 1.2)
                .iter()
                .map(|v| fuse_depth(&mut g, &k, &v.pose(), &scene.render_depth(&k, v), None).unwrap())
                .collect();
            (stats, g.occupancy_raw().to_vec())
        };
        let (scalar, simd) = (fuse_all(true), fuse_all(false));
        SCALAR_ONLY.store(false, std::sync::atomic::Ordering::Relaxed);
        assert!(scalar.0[0].voxels_missed > 100_000, "{:?}", scalar.0);
        assert_eq!(scalar.0, simd.0);
        assert!(scalar.1 == simd.1, "the grids differ");
    }
}
