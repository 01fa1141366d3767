//! The camera region V^C and the map's extent: where viewpoints may go, and how much of the
//! voxel grid a trial's scores can depend on.
//!
//! V^C is a box around the start camera, cut back where it would reach into the grid's box
//! ([`camera_region`]); the planners' `nbv_sim::planner::ViewConstraints` are built with it. [`covering_grid_size_m`] gives the smallest grid, on the same voxel
//! lattice, that holds every segment from V^C to the ROI and the F1 cube: what the learning
//! preset maps, since nothing a trial scores or plans on lies outside it.

use nalgebra::Vector3;

/// Half-extents of the camera region V^C around the start camera (authors' code: ±0.20 m in x,
/// ±0.10 m in y, ±0.15 m in z).
pub const CAMERA_REGION_HALF_M: [f64; 3] = [0.20, 0.10, 0.15];
/// Gap kept between V^C and the grid region V^T, metres.
pub const REGION_GAP_M: f64 = 0.01;

/// V^C as the box `half_m` around `start_m`, shrunk along the axis where the start camera is
/// farthest outside the grid box `[grid_min_m, grid_max_m]` when it would reach into it, so that
/// V^C ∩ V^T = ∅ with a [`REGION_GAP_M`] gap. Returns V^C's lower and upper corners.
pub fn camera_region(
    start_m: &Vector3<f64>,
    grid_min_m: &Vector3<f64>,
    grid_max_m: &Vector3<f64>,
    half_m: &Vector3<f64>,
) -> (Vector3<f64>, Vector3<f64>) {
    let mut lo = start_m - half_m;
    let mut hi = start_m + half_m;
    let (gmin, gmax) = (grid_min_m, grid_max_m);
    // Touching counts as overlapping: the regions must stay REGION_GAP_M apart.
    let overlaps = |lo: &Vector3<f64>, hi: &Vector3<f64>| {
        (0..3).all(|k| lo[k] < gmax[k] + REGION_GAP_M && hi[k] > gmin[k] - REGION_GAP_M)
    };
    if overlaps(&lo, &hi) {
        let k = cut_axis(start_m, gmin, gmax);
        if start_m[k] < gmin[k] {
            hi[k] = hi[k].min(gmin[k] - REGION_GAP_M);
        } else {
            lo[k] = lo[k].max(gmax[k] + REGION_GAP_M);
        }
    }
    (lo, hi)
}

/// The axis along which the start camera lies farthest outside the grid box (where V^C is cut).
fn cut_axis(start_m: &Vector3<f64>, gmin: &Vector3<f64>, gmax: &Vector3<f64>) -> usize {
    let outside = |k: usize| (gmin[k] - start_m[k]).max(start_m[k] - gmax[k]);
    (0..3).max_by(|a, b| outside(*a).total_cmp(&outside(*b))).expect("three axes")
}

/// The smallest grid extent (metres per axis, at most `full_m`) on the lattice of a grid of
/// `full_m` with voxels of `resolution_m`, both centred on the ROI, that holds every segment from
/// V^C to the ROI inside the full grid, the ROI and the F1 cube around the target
/// (`keep_half_m` from the ROI's centre, where the target lies within the ROI), with one voxel
/// to spare for the marchers' trilinear reads. `start_offset_m` is the start camera from the
/// ROI's centre. V^C is the same with either grid (checked: an axis whose cut would move keeps
/// its full extent).
///
/// Why it holds everything a trial depends on: fusion marks each voxel from the segments that
/// cross it, so a voxel's value does not depend on the grid around it; the utility only marches
/// rays from the camera to the ROI, which lie in the convex hull of V^C and the ROI; and the
/// coverage, the F1 and the planners' map read the ROI and the F1 cube. The hull's part inside
/// the grid's slab along V^C's cut axis is a polytope whose vertices are corners of V^C or the
/// ROI, or the points where a segment between two corners leaves the slab: its extent is the
/// largest of theirs.
pub fn covering_grid_size_m(
    full_m: [f64; 3],
    resolution_m: f64,
    roi_edge_m: f64,
    keep_half_m: f64,
    start_offset_m: &Vector3<f64>,
) -> [f64; 3] {
    let full_half = Vector3::from(full_m) / 2.0;
    let (vc_lo, vc_hi) = camera_region(start_offset_m, &-full_half, &full_half, &Vector3::from(CAMERA_REGION_HALF_M));
    let k = cut_axis(start_offset_m, &-full_half, &full_half);
    let roi_half = roi_edge_m / 2.0;
    let corners = |lo: Vector3<f64>, hi: Vector3<f64>| {
        (0..8).map(move |i| Vector3::from_fn(|a, _| if i >> a & 1 == 1 { hi[a] } else { lo[a] }))
    };
    let points: Vec<Vector3<f64>> =
        corners(vc_lo, vc_hi).chain(corners(Vector3::repeat(-roi_half), Vector3::repeat(roi_half))).collect();
    let (slab_lo, slab_hi) = (-full_half[k], full_half[k]);
    let mut need = Vector3::repeat(keep_half_m.max(roi_half));
    let mut take = |p: &Vector3<f64>| {
        for a in 0..3 {
            need[a] = need[a].max(p[a].abs());
        }
    };
    // Every corner is an end of a segment to each other corner, so a corner inside the slab is
    // taken as its clipped segments' end at t = 0 or 1.
    for (i, p) in points.iter().enumerate() {
        for q in &points[i + 1..] {
            // The segment p → q clipped to the slab along k.
            let d = q - p;
            let (t0, t1) = if d[k] == 0.0 {
                if (slab_lo..=slab_hi).contains(&p[k]) {
                    (0.0, 1.0)
                } else {
                    continue;
                }
            } else {
                let (a, b) = ((slab_lo - p[k]) / d[k], (slab_hi - p[k]) / d[k]);
                (a.min(b).max(0.0), a.max(b).min(1.0))
            };
            if t0 <= t1 {
                take(&(p + d * t0));
                take(&(p + d * t1));
            }
        }
    }
    let mut size = full_m;
    for a in 0..3 {
        if a == k {
            continue;
        }
        let n_full = (full_m[a] / resolution_m).round() as i64;
        let mut n = ((2.0 * (need[a] + resolution_m)) / resolution_m).ceil() as i64;
        // Same parity as the full grid's count, so that both grids centred on the ROI share
        // their voxels' boundaries.
        if (n_full - n) % 2 != 0 {
            n += 1;
        }
        if n < n_full {
            size[a] = n as f64 * resolution_m;
        }
    }
    // V^C must not change with the grid: keep the full extent if it would.
    let half = Vector3::from(size) / 2.0;
    let (lo, hi) = camera_region(start_offset_m, &-half, &half, &Vector3::from(CAMERA_REGION_HALF_M));
    if (lo, hi) != (vc_lo, vc_hi) {
        return full_m;
    }
    size
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn the_covering_grid_holds_every_segment_from_the_camera_region_to_the_roi() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let full = [0.3, 0.3, 0.7];
        let (res, edge) = (0.004, 0.06);
        let mut shrunk = 0;
        for _ in 0..200 {
            let start = Vector3::new(
                -0.35 + rng.random_range(-0.05..0.05),
                rng.random_range(-0.08..0.08),
                rng.random_range(-0.10..0.10),
            );
            let size = covering_grid_size_m(full, res, edge, 0.06, &start);
            let half = Vector3::from(size) / 2.0;
            let full_half = Vector3::from(full) / 2.0;
            // The same lattice: each axis keeps its voxel count's parity.
            for a in 0..3 {
                let (n, n_full) = ((size[a] / res).round() as i64, (full[a] / res).round() as i64);
                assert_eq!((n_full - n) % 2, 0, "axis {a}: {size:?}");
                assert!((size[a] / res - n as f64).abs() < 1e-9);
            }
            shrunk += (size != full) as usize;
            let (lo, hi) = camera_region(&start, &-full_half, &full_half, &Vector3::from(CAMERA_REGION_HALF_M));
            assert_eq!(camera_region(&start, &-half, &half, &Vector3::from(CAMERA_REGION_HALF_M)), (lo, hi));
            // Random segments from V^C to the ROI: every point inside the full grid lies inside
            // the covering one, with a voxel to spare on each axis it cuts.
            for _ in 0..200 {
                let c = Vector3::from_fn(|a, _| rng.random_range(lo[a]..=hi[a]));
                let r = Vector3::from_fn(|_, _| rng.random_range(-edge / 2.0..=edge / 2.0));
                for s in 0..=50 {
                    let p = c + (r - c) * (s as f64 / 50.0);
                    if (0..3).all(|a| p[a].abs() <= full_half[a]) {
                        // (An axis kept whole holds it as the full grid does.)
                        let inside = |a: usize| size[a] == full[a] || p[a].abs() <= half[a] - res + 1e-12;
                        assert!((0..3).all(inside), "{p:?} outside {size:?}");
                    }
                }
            }
        }
        assert!(shrunk > 150, "the node experiment's starts leave most grids smaller ({shrunk} of 200)");
    }

    #[test]
    fn a_start_beside_the_grid_keeps_the_full_extent_where_the_cut_would_move() {
        // V^C reaches over the grid in y: a narrower grid would change where it is cut.
        let start = Vector3::new(0.0, -0.3, 0.0);
        let size = covering_grid_size_m([0.3, 0.3, 0.7], 0.004, 0.06, 0.06, &start);
        assert_eq!(size[1], 0.3, "{size:?}");
    }
}
