//! Depth buffering of the scene's triangles: for every pixel, the nearest triangle its ray
//! crosses, found triangle by triangle instead of ray by ray.
//!
//! The answer is the ray caster's, computed differently. A pixel's ray d = K⁻¹ (u, v, 1) crosses
//! triangle (p₀, p₁, p₂) (camera frame) exactly when the three triple products d·(p₁×p₂),
//! d·(p₂×p₀), d·(p₀×p₁) share a sign (they are the hit's unnormalised barycentric coordinates),
//! and the hit's depth is z = n·p₀ / n·d with n the triangle's normal. All four are affine in the
//! pixel's (x, y) = ((u − c_x)/f_x, (v − c_y)/f_y), so a triangle costs a few multiply-adds per
//! pixel of its bounding box. Neighbouring triangles evaluate their shared edge with exactly
//! negated coefficients, so no pixel falls through a crack; ties go to the lower triangle index,
//! so the image does not depend on the order of work or the number of threads.

use nalgebra::{Isometry3, Matrix3, Vector3};
use rayon::prelude::*;

use nbv_core::camera::CameraIntrinsics;

/// Marks a pixel whose ray hits no triangle in [`DepthBuffer::triangle`].
pub const NO_TRIANGLE: u32 = u32::MAX;

/// Rows per band: the unit of parallel work and of triangle binning.
const BAND_ROWS: usize = 16;

/// Triangles are clipped to z ≥ this (metres) before their screen bounds are taken; a surface
/// nearer than 10 µm to the camera's centre is below any sensor's minimum range anyway.
const NEAR_CLIP_M: f64 = 1e-5;

/// Per-pixel nearest hit: depth along the optical axis and the triangle hit.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthBuffer {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// z of the hit in metres (camera frame), `f64::INFINITY` where nothing is hit.
    pub depth_z_m: Vec<f64>,
    /// Index of the triangle hit, or [`NO_TRIANGLE`].
    pub triangle: Vec<u32>,
}

/// A triangle set up for one camera pose.
struct ScreenTriangle {
    index: u32,
    /// Inclusive pixel bounds.
    u0: u32,
    u1: u32,
    v0: u32,
    v1: u32,
    /// Edge functions: s_i(x, y) = e_i · (x, y, 1).
    edges: [Vector3<f64>; 3],
    /// Normal n = (p₁ − p₀) × (p₂ − p₀) and n·p₀ (camera frame).
    normal: Vector3<f64>,
    n_dot_p0: f64,
}

/// Screen bounds (inclusive pixel indices) of a camera-frame triangle clipped to z ≥ `NEAR_CLIP_M`,
/// or `None` when nothing of it lies in front of the camera or inside the image.
fn pixel_bounds(p: &[Vector3<f64>; 3], k: &CameraIntrinsics) -> Option<(u32, u32, u32, u32)> {
    let mut pts = [Vector3::zeros(); 4];
    let mut n = 0;
    for i in 0..3 {
        let (a, b) = (&p[i], &p[(i + 1) % 3]);
        if a.z >= NEAR_CLIP_M {
            pts[n] = *a;
            n += 1;
        }
        if (a.z >= NEAR_CLIP_M) != (b.z >= NEAR_CLIP_M) {
            let t = (NEAR_CLIP_M - a.z) / (b.z - a.z);
            pts[n] = a + (b - a) * t;
            n += 1;
        }
    }
    if n == 0 {
        return None;
    }
    let (mut u0, mut u1, mut v0, mut v1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for q in &pts[..n] {
        let z = q.z.max(NEAR_CLIP_M);
        let (u, v) = (k.fx * q.x / z + k.cx, k.fy * q.y / z + k.cy);
        u0 = u0.min(u);
        u1 = u1.max(u);
        v0 = v0.min(v);
        v1 = v1.max(v);
    }
    // One pixel of margin: the exact coverage test decides, the bounds only have to contain it.
    let (w, h) = (k.width as f64, k.height as f64);
    let (u0, u1, v0, v1) = ((u0 - 1.0).floor(), (u1 + 1.0).ceil(), (v0 - 1.0).floor(), (v1 + 1.0).ceil());
    if u1 < 0.0 || v1 < 0.0 || u0 > w - 1.0 || v0 > h - 1.0 || u0.is_nan() || v0.is_nan() {
        return None;
    }
    Some((u0.max(0.0) as u32, u1.min(w - 1.0) as u32, v0.max(0.0) as u32, v1.min(h - 1.0) as u32))
}

/// Sets up triangle `index` (world vertices `tri`) for a camera with world-to-camera rotation
/// `w2c` at `origin`; `None` when it cannot be hit within `max_distance_m`.
fn setup(
    index: u32,
    tri: &[Vector3<f64>; 3],
    w2c: &Matrix3<f64>,
    origin: &Vector3<f64>,
    k: &CameraIntrinsics,
    max_distance_m: f64,
) -> Option<ScreenTriangle> {
    let p = tri.map(|v| w2c * (v - origin));
    // A hit's distance is at least its z, so a triangle wholly beyond the range is invisible.
    if p.iter().all(|q| q.z < NEAR_CLIP_M) || p.iter().all(|q| q.z > max_distance_m) {
        return None;
    }
    let normal = (p[1] - p[0]).cross(&(p[2] - p[0]));
    let n_dot_p0 = normal.dot(&p[0]);
    // Degenerate, or its plane passes through the camera (seen edge-on): no ray hits its face.
    if n_dot_p0 == 0.0 || normal == Vector3::zeros() {
        return None;
    }
    let (u0, u1, v0, v1) = pixel_bounds(&p, k)?;
    let edges = [p[1].cross(&p[2]), p[2].cross(&p[0]), p[0].cross(&p[1])];
    Some(ScreenTriangle { index, u0, u1, v0, v1, edges, normal, n_dot_p0 })
}

/// Rows narrower than this (pixels) are scanned whole: bounding their span costs more than it
/// saves.
const MIN_SPAN_ROW_PX: u32 = 8;

/// The pixels of one row of `t`'s bounding box that can pass the coverage test, whose edge
/// functions along the row are s_i(x) = a_i·x + c_i (`edges`, as the test computes them):
/// inclusive `(first, last)`, or `None` when none can. A superset of the pixels the test
/// accepts: on a wrong side of an edge's root by more than its rounding (a relative 10⁻¹², far
/// above the two roundings of a·x + c), a pixel's s_i has the wrong sign, and one pixel more is
/// kept at each end. So scanning only these gives the same buffer as scanning the whole row.
#[inline]
fn row_pixels(t: &ScreenTriangle, edges: [(f64, f64); 3], xs: &[f64], k: &CameraIntrinsics) -> Option<(usize, usize)> {
    let (u0, u1) = (t.u0 as usize, t.u1 as usize);
    #[cfg(test)]
    if tests::WHOLE_ROWS.load(std::sync::atomic::Ordering::Relaxed) {
        return Some((u0, u1));
    }
    if t.u1 - t.u0 < MIN_SPAN_ROW_PX {
        return Some((u0, u1));
    }
    let x_abs = xs[u0].abs().max(xs[u1].abs());
    // x-intervals where every s_i ≥ 0 and where every s_i ≤ 0 (the test takes either sign).
    let (mut pos, mut neg) = ((f64::NEG_INFINITY, f64::INFINITY), (f64::NEG_INFINITY, f64::INFINITY));
    for (a, c) in edges {
        if !(a.is_finite() && c.is_finite()) {
            return Some((u0, u1));
        }
        if a == 0.0 {
            // s_i = c exactly along the row.
            if c < 0.0 {
                pos = (1.0, 0.0);
            }
            if c > 0.0 {
                neg = (1.0, 0.0);
            }
            continue;
        }
        let root = -c / a;
        let slack = 1e-12 * (a.abs() * x_abs + c.abs()) / a.abs() + 1e-12 * root.abs();
        if a > 0.0 {
            pos.0 = pos.0.max(root - slack);
            neg.1 = neg.1.min(root + slack);
        } else {
            pos.1 = pos.1.min(root + slack);
            neg.0 = neg.0.max(root - slack);
        }
    }
    let spans = [pos, neg].into_iter().filter(|(lo, hi)| lo <= hi);
    let (lo, hi) = spans.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), (lo, hi)| (a.min(lo), b.max(hi)));
    if lo > hi {
        return None;
    }
    // Pixel u's x is (u − c_x)/f_x, non-decreasing in u; one pixel of margin each way.
    let first = if lo == f64::NEG_INFINITY { u0 as f64 } else { (lo * k.fx + k.cx).floor() - 1.0 };
    let last = if hi == f64::INFINITY { u1 as f64 } else { (hi * k.fx + k.cx).ceil() + 1.0 };
    let (first, last) = (first.max(u0 as f64), last.min(u1 as f64));
    (first <= last).then_some((first as usize, last as usize))
}

/// The nearest triangle along every pixel's ray from a camera at `pose` (camera-to-world,
/// optical frame: x right, y down, z forward), up to `max_distance_m` along the ray; on all cores.
pub fn rasterize(
    triangles: &[[Vector3<f64>; 3]],
    k: &CameraIntrinsics,
    pose: &Isometry3<f64>,
    max_distance_m: f64,
) -> DepthBuffer {
    let (w, h) = (k.width as usize, k.height as usize);
    let w2c = pose.rotation.to_rotation_matrix().into_inner().transpose();
    let origin = pose.translation.vector;
    let screen: Vec<ScreenTriangle> = triangles
        .par_iter()
        .enumerate()
        .filter_map(|(i, t)| setup(i as u32, t, &w2c, &origin, k, max_distance_m))
        .collect();
    let bands = h.div_ceil(BAND_ROWS);
    let mut binned: Vec<Vec<u32>> = vec![Vec::new(); bands];
    for (s, t) in screen.iter().enumerate() {
        for band in binned.iter_mut().take(t.v1 as usize / BAND_ROWS + 1).skip(t.v0 as usize / BAND_ROWS) {
            band.push(s as u32);
        }
    }
    let xs: Vec<f64> = (0..w).map(|u| (u as f64 - k.cx) / k.fx).collect();
    let mut depth_z_m = vec![f64::INFINITY; w * h];
    let mut triangle = vec![NO_TRIANGLE; w * h];
    depth_z_m
        .par_chunks_mut(BAND_ROWS * w)
        .zip(triangle.par_chunks_mut(BAND_ROWS * w))
        .zip(binned.par_iter())
        .enumerate()
        .for_each(|(b, ((depth, tri), list))| {
            let first_row = b * BAND_ROWS;
            let last_row = first_row + depth.len() / w - 1;
            // Screen triangles are in index order, so a strict `<` keeps the lowest index on ties.
            for &s in list {
                let t = &screen[s as usize];
                for v in (t.v0 as usize).max(first_row)..=(t.v1 as usize).min(last_row) {
                    let y = (v as f64 - k.cy) / k.fy;
                    let [e0, e1, e2] = t.edges;
                    let (c0, c1, c2) = (e0.y * y + e0.z, e1.y * y + e1.z, e2.y * y + e2.z);
                    let cn = t.normal.y * y + t.normal.z;
                    let row = (v - first_row) * w;
                    let Some((ua, ub)) = row_pixels(t, [(e0.x, c0), (e1.x, c1), (e2.x, c2)], &xs, k) else {
                        continue;
                    };
                    for u in ua..=ub {
                        let x = xs[u];
                        let (s0, s1, s2) = (e0.x * x + c0, e1.x * x + c1, e2.x * x + c2);
                        let inside = (s0 >= 0.0 && s1 >= 0.0 && s2 >= 0.0) || (s0 <= 0.0 && s1 <= 0.0 && s2 <= 0.0);
                        if !inside {
                            continue;
                        }
                        let n_dot_d = t.normal.x * x + cn;
                        if n_dot_d == 0.0 {
                            continue;
                        }
                        let z = t.n_dot_p0 / n_dot_d;
                        if z > 0.0 && z < depth[row + u] && z * (x * x + y * y + 1.0).sqrt() <= max_distance_m {
                            depth[row + u] = z;
                            tri[row + u] = t.index;
                        }
                    }
                }
            }
        });
    DepthBuffer { width: k.width, height: k.height, depth_z_m, triangle }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nbv_core::camera::Viewpoint;
    use rand::{Rng, SeedableRng};

    /// Set by [`scanning_only_the_row_spans_gives_the_whole_rows_buffer`]: rows are scanned
    /// whole, as the reference.
    pub(super) static WHOLE_ROWS: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

    #[test]
    fn scanning_only_the_row_spans_gives_the_whole_rows_buffer() {
        // Triangles of every size and slant: slivers, large ones across the view, some through
        // the camera plane or edge-on, from random poses.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let k = CameraIntrinsics::realsense_l515().downscaled(2);
        for case in 0..6 {
            let tris: Vec<[Vector3<f64>; 3]> = (0..400)
                .map(|i| {
                    let centre = Vector3::new(
                        rng.random_range(-0.3..0.3),
                        rng.random_range(-0.3..0.3),
                        rng.random_range(-0.1..1.0),
                    );
                    let size = if i % 10 == 0 { 0.5 } else { rng.random_range(0.001..0.08) };
                    let mut corner = || centre + Vector3::from_fn(|_, _| rng.random_range(-size..size));
                    let (a, b) = (corner(), corner());
                    // Every fifth a sliver: its third corner nearly on the line through the others.
                    let c = if i % 5 == 1 { a + (b - a) * 0.37 + Vector3::repeat(1e-7) } else { corner() };
                    [a, b, c]
                })
                .collect();
            let pose = Viewpoint::new(
                Vector3::new(rng.random_range(-0.05..0.05), rng.random_range(-0.05..0.05), -0.4 + 0.05 * case as f64),
                Vector3::new(rng.random_range(-0.1..0.1), rng.random_range(-0.1..0.1), 0.5),
            )
            .pose();
            WHOLE_ROWS.store(true, std::sync::atomic::Ordering::Relaxed);
            let whole = rasterize(&tris, &k, &pose, 1.5);
            WHOLE_ROWS.store(false, std::sync::atomic::Ordering::Relaxed);
            let spans = rasterize(&tris, &k, &pose, 1.5);
            let hit = whole.triangle.iter().filter(|&&t| t != NO_TRIANGLE).count();
            assert!(hit > whole.triangle.len() / 4, "case {case}: the triangles cover the view ({hit} pixels)");
            assert_eq!(spans.triangle, whole.triangle, "case {case}");
            assert!(
                spans.depth_z_m.iter().zip(&whole.depth_z_m).all(|(a, b)| a.to_bits() == b.to_bits()),
                "case {case}"
            );
        }
    }

    fn square(z: f64, half: f64) -> [[Vector3<f64>; 3]; 2] {
        let (a, b, c, d) = (
            Vector3::new(-half, -half, z),
            Vector3::new(half, -half, z),
            Vector3::new(half, half, z),
            Vector3::new(-half, half, z),
        );
        [[a, b, c], [a, c, d]]
    }

    /// Camera at the origin looking along +z with its optical frame equal to the world's.
    fn identity_pose() -> Isometry3<f64> {
        Isometry3::identity()
    }

    #[test]
    fn a_square_split_in_two_triangles_has_no_crack() {
        let k = CameraIntrinsics::realsense_l515().downscaled(4);
        let buf = rasterize(&square(0.5, 1.0), &k, &identity_pose(), 2.0);
        // The square fills the whole view: every pixel hits, at exactly z = 0.5.
        assert!(buf.triangle.iter().all(|&t| t != NO_TRIANGLE));
        assert!(buf.depth_z_m.iter().all(|&z| (z - 0.5).abs() < 1e-12));
    }

    #[test]
    fn nearer_triangle_wins_and_ties_go_to_the_lower_index() {
        let k = CameraIntrinsics::realsense_l515().downscaled(8);
        let far = square(0.6, 1.0);
        let near = square(0.4, 1.0);
        let tris = [far[0], far[1], near[0], near[1], near[0], near[1]];
        let buf = rasterize(&tris, &k, &identity_pose(), 2.0);
        assert!(buf.triangle.iter().all(|&t| t == 2 || t == 3), "the nearer copy with the lower index wins");
    }

    #[test]
    fn range_limit_and_surfaces_behind_the_camera() {
        let k = CameraIntrinsics::realsense_l515().downscaled(8);
        let behind = square(-0.5, 1.0);
        assert!(rasterize(&behind, &k, &identity_pose(), 2.0).triangle.iter().all(|&t| t == NO_TRIANGLE));
        // At z = 1 the centre pixel's distance is 1 m: out of a 0.9 m range, in a 1.1 m range.
        let far = square(1.0, 5.0);
        let centre = ((k.cy.round() as u32) * k.width + k.cx.round() as u32) as usize;
        assert_eq!(rasterize(&far, &k, &identity_pose(), 0.9).triangle[centre], NO_TRIANGLE);
        assert_ne!(rasterize(&far, &k, &identity_pose(), 1.1).triangle[centre], NO_TRIANGLE);
    }

    #[test]
    fn a_triangle_through_the_camera_plane_is_clipped_not_lost() {
        // A floor below the camera from 1 m behind to 3 m ahead: only the part in front is seen.
        let k = CameraIntrinsics::realsense_l515().downscaled(4);
        let y = 0.3; // camera y points down
        let tris = [
            [Vector3::new(-2.0, y, -1.0), Vector3::new(2.0, y, -1.0), Vector3::new(2.0, y, 3.0)],
            [Vector3::new(-2.0, y, -1.0), Vector3::new(2.0, y, 3.0), Vector3::new(-2.0, y, 3.0)],
        ];
        let buf = rasterize(&tris, &k, &identity_pose(), 10.0);
        let width = k.width as usize;
        for (i, (&t, &z)) in buf.triangle.iter().zip(&buf.depth_z_m).enumerate() {
            let v = (i / width) as f64;
            let ray_y = (v - k.cy) / k.fy;
            let ray_x = ((i % width) as f64 - k.cx) / k.fx;
            // Analytic: the ray (x, y, 1)·z meets the plane at z = 0.3 / y when y > 0.
            let expect = if ray_y > 0.0 { Some(y / ray_y) } else { None };
            match expect {
                Some(ez) if ez <= 3.0 - 1e-9 && (ray_x * ez).abs() < 2.0 - 1e-9 => {
                    assert_ne!(t, NO_TRIANGLE, "pixel {i}");
                    assert!((z - ez).abs() < 1e-9 * ez, "pixel {i}: {z} vs {ez}");
                }
                Some(ez) if ez > 3.0 + 1e-6 => assert_eq!(t, NO_TRIANGLE),
                None => assert_eq!(t, NO_TRIANGLE),
                _ => {}
            }
        }
    }

    #[test]
    fn thread_count_does_not_change_the_buffer() {
        let k = CameraIntrinsics::realsense_l515().downscaled(2);
        let mut tris = Vec::new();
        for i in 0..200 {
            let f = i as f64;
            let c = Vector3::new((f * 0.37).sin() * 0.2, (f * 0.91).cos() * 0.15, 0.3 + 0.002 * f);
            tris.push([c, c + Vector3::new(0.05, 0.01, 0.0), c + Vector3::new(0.0, 0.05, 0.01)]);
        }
        let pose = Viewpoint::new(Vector3::new(0.0, 0.0, -0.1), Vector3::new(0.0, 0.0, 1.0)).pose();
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let a = one.install(|| rasterize(&tris, &k, &pose, 2.0));
        let b = rasterize(&tris, &k, &pose, 2.0);
        assert_eq!(a, b);
        assert!(a.triangle.iter().filter(|&&t| t != NO_TRIANGLE).count() > 1000);
    }
}
