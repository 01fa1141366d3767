//! The ray-centric reference: the exact 3D-DDA of Amanatides & Woo (1987).

use nalgebra::Vector3;

use super::marks::FrameMarks;
use super::rays::FrameRays;
use crate::geometry::floor_i64;
use crate::grid::GridSpec;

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
        // ⌊·⌋ without the libm call `f64::floor` is on baseline x86-64 (the same integer).
        let g = floor_i64((from[k] + t * d[k] - spec.min_m[k]) / res);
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
            if t_max[0] <= t_max[2] {
                0
            } else {
                2
            }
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

/// Ray-centric marking: walk every segment.
pub(super) fn walk_rays(spec: &GridSpec, rays: &FrameRays, marks: &FrameMarks) {
    rays.for_each(|seg| {
        traverse_segment(spec, &rays.origin, &seg.end, |idx, endpoint| {
            if endpoint && seg.is_hit {
                FrameMarks::set(&marks.hit, idx);
            } else {
                FrameMarks::set(&marks.miss, idx);
            }
        });
    });
}

#[cfg(test)]
mod tests {
    use super::*;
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
}
