//! Fusing a depth + semantic frame into the [`VoxelGrid`] (paper §IV-B, OctoMap-style).
//!
//! Every pixel casts a ray from the camera to its measured point. The ray is clipped to the grid
//! and walked with the exact 3D-DDA of Amanatides & Woo (1987): each voxel it crosses gets a miss,
//! the voxel holding the measured point a hit. A pixel with no return (or a depth outside the
//! camera's range) marks free space up to the maximum range.
//!
//! As in OctoMap's `insertPointCloud`, a voxel is updated at most once per frame, and a voxel that
//! is both hit and crossed in the same frame counts as hit. This makes the frame's effect the union
//! of per-ray sets, so the result is independent of the order in which rays run: rays are walked
//! on all cores into two shared bitsets, then the bitsets are applied voxel by voxel. The same
//! frames give the same grid bit for bit whatever the number of threads.

use std::sync::atomic::{AtomicU64, Ordering};

use nalgebra::{Isometry3, Vector3};
use rayon::prelude::*;

use crate::camera::CameraIntrinsics;
use crate::frame::{DepthImage, PixelLabel};
use crate::grid::{GridSpec, VoxelGrid, CLASS_BACKGROUND};
use crate::CoreError;

/// Per-frame hit and miss marks, one bit per voxel each.
pub(crate) struct FrameMarks {
    hit: Vec<AtomicU64>,
    miss: Vec<AtomicU64>,
}

impl FrameMarks {
    pub(crate) fn new(voxels: usize) -> Self {
        let words = voxels.div_ceil(64);
        Self {
            hit: (0..words).map(|_| AtomicU64::new(0)).collect(),
            miss: (0..words).map(|_| AtomicU64::new(0)).collect(),
        }
    }

    pub(crate) fn bytes(&self) -> usize {
        (self.hit.len() + self.miss.len()) * 8
    }

    fn clear(&mut self) {
        self.hit.par_iter_mut().for_each(|w| *w.get_mut() = 0);
        self.miss.par_iter_mut().for_each(|w| *w.get_mut() = 0);
    }

    #[inline]
    fn set(words: &[AtomicU64], idx: usize) {
        let w = &words[idx >> 6];
        let bit = 1u64 << (idx & 63);
        // Neighbouring rays cross the same voxels near the camera: a plain load first avoids
        // most of the (much slower) atomic read-modify-writes.
        if w.load(Ordering::Relaxed) & bit == 0 {
            w.fetch_or(bit, Ordering::Relaxed);
        }
    }

    pub(crate) fn hit_word(&self, w: usize) -> u64 {
        self.hit[w].load(Ordering::Relaxed)
    }

    pub(crate) fn miss_word(&self, w: usize) -> u64 {
        self.miss[w].load(Ordering::Relaxed)
    }

    fn is_hit(&self, idx: usize) -> bool {
        self.hit[idx >> 6].load(Ordering::Relaxed) >> (idx & 63) & 1 == 1
    }

    fn is_miss(&self, idx: usize) -> bool {
        self.miss[idx >> 6].load(Ordering::Relaxed) >> (idx & 63) & 1 == 1
    }
}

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

/// The voxels a segment crosses, in order, as `(voxel, is_endpoint_voxel)`.
///
/// The segment runs from `from` to `to` (metres) and is clipped to the grid. `is_endpoint_voxel`
/// is true only for the voxel containing `to`, when `to` lies inside the grid.
pub fn traverse_segment(spec: &GridSpec, from: &Vector3<f64>, to: &Vector3<f64>, mut visit: impl FnMut(usize, bool)) {
    let d = to - from;
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    let gmax = spec.max_m();
    for k in 0..3 {
        if d[k].abs() < 1e-15 {
            if from[k] < spec.min_m[k] || from[k] >= gmax[k] {
                return;
            }
        } else {
            let a = (spec.min_m[k] - from[k]) / d[k];
            let b = (gmax[k] - from[k]) / d[k];
            t0 = t0.max(a.min(b));
            t1 = t1.min(a.max(b));
        }
    }
    if t0 > t1 {
        return;
    }
    let end_inside = t1 >= 1.0 && spec.voxel_of(to).is_some();
    let res = spec.resolution_m;
    let dims = [spec.dims[0] as i64, spec.dims[1] as i64, spec.dims[2] as i64];
    let cell = |t: f64, k: usize| -> i64 {
        let g = ((from[k] + t * d[k] - spec.min_m[k]) / res).floor() as i64;
        g.clamp(0, dims[k] - 1)
    };
    let mut v = [cell(t0, 0), cell(t0, 1), cell(t0, 2)];
    let v_end = [cell(t1, 0), cell(t1, 1), cell(t1, 2)];
    let mut remaining = [0i64; 3];
    let mut step = [0i64; 3];
    let mut t_max = [f64::INFINITY; 3];
    let mut t_delta = [f64::INFINITY; 3];
    let stride = [1i64, dims[0], dims[0] * dims[1]];
    for k in 0..3 {
        remaining[k] = (v_end[k] - v[k]).abs();
        if d[k] > 0.0 {
            step[k] = 1;
            t_max[k] = ((spec.min_m[k] + (v[k] + 1) as f64 * res) - from[k]) / d[k];
            t_delta[k] = res / d[k];
        } else if d[k] < 0.0 {
            step[k] = -1;
            t_max[k] = ((spec.min_m[k] + v[k] as f64 * res) - from[k]) / d[k];
            t_delta[k] = -res / d[k];
        }
        if remaining[k] == 0 {
            t_max[k] = f64::INFINITY;
        }
    }
    let mut idx = v[0] + v[1] * stride[1] + v[2] * stride[2];
    let mut left = remaining[0] + remaining[1] + remaining[2];
    while left > 0 {
        visit(idx as usize, false);
        // Step along the axis whose boundary comes first, among axes that still have to move,
        // so the walk ends exactly in the end voxel despite rounding.
        let k = if t_max[0] <= t_max[1] {
            if t_max[0] <= t_max[2] { 0 } else { 2 }
        } else if t_max[1] <= t_max[2] {
            1
        } else {
            2
        };
        v[k] += step[k];
        idx += step[k] * stride[k];
        remaining[k] -= 1;
        t_max[k] = if remaining[k] == 0 { f64::INFINITY } else { t_max[k] + t_delta[k] };
        left -= 1;
    }
    visit(idx as usize, end_inside);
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
    let marks = &grid.scratch;

    // Walk all rays; collect node-labelled hits that land in the ROI (the only voxels whose
    // semantics can change, see grid docs).
    let per_row: Vec<(usize, usize, Vec<(usize, i8, f32)>)> = (0..depth.height as usize)
        .into_par_iter()
        .map(|v| {
            let mut valid = 0;
            let mut free = 0;
            let mut node_hits = Vec::new();
            for u in 0..w {
                let p = v * w + u;
                let z = depth.depth_m[p] as f64;
                let ray = intrinsics.pixel_ray(u as f64, v as f64);
                let has_return = z.is_finite() && z >= intrinsics.min_depth_m && z <= intrinsics.max_depth_m;
                let (end, is_hit) = if has_return {
                    valid += 1;
                    (origin + rot * (ray * z), true)
                } else if params.free_space_on_no_return {
                    free += 1;
                    (origin + rot * (ray * intrinsics.max_depth_m), false)
                } else {
                    continue;
                };
                let label = labels.map(|l| l[p]).filter(|l| l.class != CLASS_BACKGROUND);
                traverse_segment(&spec, &origin, &end, |idx, endpoint| {
                    if endpoint && is_hit {
                        FrameMarks::set(&marks.hit, idx);
                        if let Some(l) = label {
                            let vox = spec.unlinear(idx);
                            if roi_box.contains(vox) {
                                node_hits.push((roi_box.local_index(vox), l.class, l.score));
                            }
                        }
                    } else {
                        FrameMarks::set(&marks.miss, idx);
                    }
                });
            }
            (valid, free, node_hits)
        })
        .collect();

    let mut stats = FusionStats::default();
    // Best node label per ROI voxel: highest score, ties to the lower class id (order-free).
    let mut best: Vec<Option<(f32, i8)>> = vec![None; roi_box.len()];
    for (valid, free, hits) in &per_row {
        stats.valid_pixels += valid;
        stats.free_rays += free;
        for &(l, class, score) in hits {
            let better = match best[l] {
                None => true,
                Some((s, c)) => score > s || (score == s && class < c),
            };
            if better {
                best[l] = Some((score, class));
            }
        }
    }
    let words = spec.voxel_count().div_ceil(64);
    for wi in 0..words {
        let h = marks.hit_word(wi);
        stats.voxels_hit += h.count_ones() as usize;
        stats.voxels_missed += (marks.miss_word(wi) & !h).count_ones() as usize;
    }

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
            Some((score, class)) => Some((class, score as f64)),
            None if flags[l].0 || flags[l].1 => Some((CLASS_BACKGROUND, background)),
            None => None,
        }
    });
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::{FusionParams, Roi};
    use rand::{Rng, SeedableRng};

    fn spec() -> GridSpec {
        GridSpec::centred(Vector3::zeros(), Vector3::new(0.05, 0.04, 0.06), 0.002).unwrap()
    }

    /// Voxels whose box the segment crosses with positive length (brute force).
    fn brute_force(spec: &GridSpec, a: &Vector3<f64>, b: &Vector3<f64>) -> Vec<usize> {
        let mut out = Vec::new();
        for idx in 0..spec.voxel_count() {
            let v = spec.unlinear(idx);
            let lo = spec.centre_of(v) - Vector3::repeat(spec.resolution_m / 2.0);
            let hi = lo + Vector3::repeat(spec.resolution_m);
            let (mut t0, mut t1) = (0.0f64, 1.0f64);
            let d = b - a;
            let mut ok = true;
            for k in 0..3 {
                if d[k].abs() < 1e-15 {
                    ok &= a[k] >= lo[k] && a[k] < hi[k];
                } else {
                    let p = (lo[k] - a[k]) / d[k];
                    let q = (hi[k] - a[k]) / d[k];
                    t0 = t0.max(p.min(q));
                    t1 = t1.min(p.max(q));
                }
            }
            if ok && t1 - t0 > 1e-9 {
                out.push(idx);
            }
        }
        out.sort();
        out
    }

    #[test]
    fn a_ray_visits_exactly_the_voxels_it_crosses() {
        let spec = spec();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for case in 0..200 {
            let a = Vector3::from_fn(|_, _| rng.random_range(-0.05..0.05));
            let b = Vector3::from_fn(|_, _| rng.random_range(-0.05..0.05));
            let mut seen = Vec::new();
            let mut endpoints = 0;
            traverse_segment(&spec, &a, &b, |idx, end| {
                seen.push(idx);
                endpoints += end as usize;
            });
            let mut sorted = seen.clone();
            sorted.sort();
            sorted.dedup();
            assert_eq!(sorted.len(), seen.len(), "case {case}: a voxel visited twice");
            assert_eq!(sorted, brute_force(&spec, &a, &b), "case {case}: {a:?} -> {b:?}");
            let end_in = spec.voxel_of(&b).is_some();
            assert_eq!(endpoints, end_in as usize, "case {case}");
            if end_in {
                let v = spec.voxel_of(&b).unwrap();
                assert_eq!(*seen.last().unwrap(), spec.linear(v[0], v[1], v[2]));
            }
        }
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
            .map(|_| PixelLabel { class: rng.random_range(-1..2), score: rng.random_range(0.5..0.99) })
            .collect();
        let vp = crate::camera::Viewpoint::new(Vector3::new(-0.2, 0.01, 0.02), Vector3::zeros());
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let mut g = VoxelGrid::new(spec, roi, FusionParams::default()).unwrap();
                fuse_depth(&mut g, &k, &vp.pose(), &depth, Some(&labels)).unwrap();
                let occ: Vec<i16> = g.occupancy_raw().to_vec();
                let sem: Vec<(i8, u64)> = g.roi_box().iter().map(|v| {
                    let (c, p) = g.semantic(v);
                    (c, p.to_bits())
                }).collect();
                (occ, sem)
            })
        };
        assert_eq!(run(1), run(4));
    }
}
