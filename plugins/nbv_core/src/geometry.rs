//! Geometry shared by fusion, the utility and the scene: axis-aligned boxes (corners, slab
//! clipping of a ray) and the roundings the hot loops use without libm.
//!
//! On the baseline x86-64 target (no SSE4.1) `f64::floor` and `f64::ceil` are libm calls; the
//! roundings here are a truncating cast plus a correction, which the per-voxel and per-sample
//! loops of fusion and the utility cannot afford to call millions of times per frame.

use nalgebra::Vector3;

/// The eight corners of the box `[lo, hi]`: corner `n` takes `hi` on axis `a` when bit `a` of
/// `n` is set (so corner 0 is `lo`, corner 7 is `hi`).
#[inline]
pub fn box_corners(lo: &Vector3<f64>, hi: &Vector3<f64>) -> [Vector3<f64>; 8] {
    std::array::from_fn(|n| {
        Vector3::new(
            if n & 1 == 0 { lo.x } else { hi.x },
            if n & 2 == 0 { lo.y } else { hi.y },
            if n & 4 == 0 { lo.z } else { hi.z },
        )
    })
}

/// The parameter interval `(t_enter, t_exit)` over which the line `o + t d` lies in the box
/// `[lo, hi)`, by the slab method, from `inv_d`, d's componentwise inverse (computed once per ray
/// for its several boxes). An infinite `inv_d[k]` (d_k = 0) is a line parallel to axis k's
/// faces: inside the slab it is unconstrained there, outside it misses (`None`). The interval
/// is empty when `t_enter > t_exit`.
#[inline(always)]
pub fn line_box_interval(
    o: &Vector3<f64>,
    inv_d: &[f64; 3],
    lo: &Vector3<f64>,
    hi: &Vector3<f64>,
) -> Option<(f64, f64)> {
    // Inlined, the unused axes cost nothing.
    line_box_faces(o, inv_d, lo, hi).map(|((t0, _), (t1, _))| (t0, t1))
}

/// [`line_box_interval`] with the axis of the face the line enters and leaves by, `(t, axis)`
/// each (`usize::MAX` for an unbounded end: no slab constrains it).
#[inline(always)]
pub fn line_box_faces(
    o: &Vector3<f64>,
    inv_d: &[f64; 3],
    lo: &Vector3<f64>,
    hi: &Vector3<f64>,
) -> Option<((f64, usize), (f64, usize))> {
    let (mut t0, mut t1) = ((f64::NEG_INFINITY, usize::MAX), (f64::INFINITY, usize::MAX));
    for k in 0..3 {
        let inv = inv_d[k];
        if inv.is_infinite() {
            if o[k] < lo[k] || o[k] >= hi[k] {
                return None;
            }
        } else {
            let a = (lo[k] - o[k]) * inv;
            let b = (hi[k] - o[k]) * inv;
            // Plain comparisons: neither is NaN (inv is finite here), so they pick what
            // `f64::min`/`max` would, without those functions' NaN handling.
            let (near, far) = if a < b { (a, b) } else { (b, a) };
            t0 = if near > t0.0 { (near, k) } else { t0 };
            t1 = if far < t1.0 { (far, k) } else { t1 };
        }
    }
    Some((t0, t1))
}

/// `x.clamp(lo, hi)` for finite values with lo ≤ hi, without `f64::clamp`'s assertion and NaN
/// handling (the same result for such inputs).
#[inline(always)]
pub fn clamp_finite(x: f64, lo: f64, hi: f64) -> f64 {
    if x < lo {
        lo
    } else if x > hi {
        hi
    } else {
        x
    }
}

/// Distance (metres) from `p` to the box `[lo, hi]` (0 inside it): to its point nearest `p`.
#[inline(always)]
pub fn distance_to_box(p: &Vector3<f64>, lo: &Vector3<f64>, hi: &Vector3<f64>) -> f64 {
    let nearest =
        Vector3::new(clamp_finite(p.x, lo.x, hi.x), clamp_finite(p.y, lo.y, hi.y), clamp_finite(p.z, lo.z, hi.z));
    (nearest - p).norm()
}

/// `⌊x⌋` as an integer, for `x` within `i64`'s range (a truncating cast, corrected below zero).
#[inline(always)]
pub fn floor_i64(x: f64) -> i64 {
    let t = x as i64;
    if (t as f64) > x {
        t - 1
    } else {
        t
    }
}

/// `max(⌈x⌉, 0)`. (Casts go through `i64`: a saturating `f64 → u64` cast is about twice the
/// instructions, and every value cast is a non-negative integer below 2⁵².)
#[inline(always)]
pub fn ceil_non_negative(x: f64) -> f64 {
    const EXACT: f64 = (1u64 << 52) as f64; // at and above this every f64 is an integer
    if x > 0.0 {
        if x >= EXACT {
            x
        } else {
            let t = (x as i64) as f64;
            if t < x {
                t + 1.0
            } else {
                t
            }
        }
    } else {
        0.0 // also for NaN
    }
}

/// `min(⌊x⌋, max)` for an integer `max` in `[0, 2⁵²)`, except that any negative result is −1
/// (callers only compare it with a non-negative lower bound).
#[inline(always)]
pub fn floor_at_most(x: f64, max: f64) -> f64 {
    if x < max {
        if x >= 0.0 {
            (x as i64) as f64
        } else {
            -1.0
        }
    } else {
        max // also for NaN
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corners_follow_the_bits_of_their_index() {
        let c = box_corners(&Vector3::new(0.0, 1.0, 2.0), &Vector3::new(10.0, 11.0, 12.0));
        assert_eq!(c[0], Vector3::new(0.0, 1.0, 2.0));
        assert_eq!(c[5], Vector3::new(10.0, 1.0, 12.0));
        assert_eq!(c[7], Vector3::new(10.0, 11.0, 12.0));
    }

    #[test]
    fn roundings_match_libm_where_defined() {
        for x in [-3.5, -3.0, -0.25, -0.0, 0.0, 0.25, 2.0, 2.5, 1e15 + 0.5, 4.6e18] {
            assert_eq!(floor_i64(x), x.floor() as i64, "{x}");
            assert_eq!(ceil_non_negative(x), x.ceil().max(0.0), "{x}");
            assert_eq!(floor_at_most(x, 7.0), if x < 0.0 { -1.0 } else { x.floor().min(7.0) }, "{x}");
        }
        assert_eq!(ceil_non_negative(f64::NAN), 0.0);
        assert_eq!(floor_at_most(f64::NAN, 7.0), 7.0);
        assert_eq!(clamp_finite(5.0, 0.0, 1.0), 1.0);
        assert_eq!(clamp_finite(-5.0, 0.0, 1.0), 0.0);
    }

    #[test]
    fn a_line_enters_and_leaves_a_box_at_its_faces() {
        let (lo, hi) = (Vector3::new(1.0, -1.0, -1.0), Vector3::new(3.0, 1.0, 1.0));
        let d: Vector3<f64> = Vector3::new(2.0, 0.0, 0.0);
        let inv = [1.0 / d.x, 1.0 / d.y, 1.0 / d.z];
        assert_eq!(line_box_interval(&Vector3::zeros(), &inv, &lo, &hi), Some((0.5, 1.5)));
        // Parallel to the y faces but outside their slab: a miss.
        assert_eq!(line_box_interval(&Vector3::new(0.0, 1.0, 0.0), &inv, &lo, &hi), None);
        // A diagonal line that passes beside the box: an empty interval.
        let d: Vector3<f64> = Vector3::new(1.0, 1.0, 0.0);
        let inv = [1.0 / d.x, 1.0 / d.y, 1.0 / d.z];
        let (t0, t1) = line_box_interval(&Vector3::new(0.0, 2.0, 0.0), &inv, &lo, &hi).unwrap();
        assert!(t0 > t1);
    }
}
