//! The viewpoint utility of paper §IV-C: differentiable ray sampling of the expected semantic
//! information gain I_s(ξ) and its exact gradient ∂I_s/∂ξ.
//!
//! For every ray r(t) = p_c + t·d through the camera's field of view, N_r points are sampled
//! uniformly in t ∈ [t_n, t_f] (t is the Euclidean distance along the unit direction d, metres).
//! At each point the occupancy p_o and semantic probability p_s are trilinearly interpolated
//! between voxel centres, and
//!
//! ```text
//! I_s(r) = Σ_i T(i) · H(p_s(i)),   T(i) = Π_{j<i} (1 − α(p_o(j))),   I_s(ξ) = Σ_r I_s(r)
//! ```
//!
//! with H the binary Shannon entropy in bits and α the opacity (see [`Opacity`]). Outside the grid
//! p_o = 0 (known empty: the grid covers the whole plant region) and p_s = 1 (certain background).
//!
//! # The gradient
//! The gradient is exact forward-mode differentiation, written out by hand. Every sample point
//! depends on ξ through ∂x/∂ξ = E + t·D, with E = [I₃ 0] and D = ∂d/∂ξ (one 3 × 6 matrix per
//! ray, from [`crate::camera::Viewpoint::rotation_with_jacobian`]). Any derivative carried along a ray is
//! therefore a·E + b·D for two 3-vectors (a, b): the six tangent components cost the same as
//! two spatial gradients, and D is applied once per ray at the end.
//!
//! # Pruning (exact)
//! With `prune` on, work that provably adds nothing is skipped:
//! - a sample whose trilinear stencil lies entirely outside the grid has α = 0 and H = 0;
//! - a sample whose stencil touches no ROI voxel has H = 0 (only ROI voxels carry entropy, see
//!   [`crate::grid`]), so a ray stops at its exit from the ROI's stencil box, and a ray that
//!   never enters it contributes exactly 0 (with a prior margin,
//!   [`UtilityRequest::with_prior_margin`], the box grown by the margin takes the ROI's place);
//! - a ray stops once T drops below `transmittance_cutoff`; what it skips is at most
//!   `cutoff × remaining samples` bits per ray (0 disables this, making pruning bit-exact up to
//!   summation order).
//!
//! The dense reference (`prune = false`) evaluates every sample of every ray.
//!
//! # The voxel gain
//! Beside I_s, [`GainMeasure::VoxelGain`] evaluates G(ξ) = Σ_{v ∈ ROI} H(v)·(1 − exp(−S(v))),
//! the expected entropy of the ROI voxels the view observes, each voxel counted once however
//! many rays cross it (S(v) sums the rays' transmittance-weighted visits of v). Its equations,
//! gradient and pruning are in the `voxel_gain` module; the request picks it with
//! [`UtilityRequest::with_measure`].
//!
//! The modules, by concept: `config` (what is asked), `field` (the sampled fields: trilinear
//! p_o and p_s, opacity, entropy), `ray` (one ray's march and its exact pruning), `simd` (the
//! same march on several rays at once) and `evaluate` (the request, the camera's rays in
//! parallel, the value and gradient); this module holds the results.

use serde::{Deserialize, Serialize};

mod config;
mod evaluate;
mod field;
mod ray;
#[cfg(target_arch = "x86_64")]
mod simd;
mod voxel_gain;

pub use config::{Backend, GainMeasure, Objective, Opacity, UtilityConfig};
pub use evaluate::{evaluate_utility, RequestKey, UtilityEvaluation, UtilityRequest};
// What the SIMD marcher shares with the scalar one.
#[cfg(target_arch = "x86_64")]
use field::{Memo, OpacityFn, Sampler, ENTROPY_EPS};
#[cfg(target_arch = "x86_64")]
use ray::{sample_range, RayResult, RaySetup, SampleSpan, TransmittanceRuns};

/// The utility of one viewpoint and its gradient.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Utility {
    /// The objective (I_s in bits, or log mean gain).
    pub value: f64,
    /// I_s(ξ) in bits, scaled by stride² to estimate the full-resolution sum.
    pub gain_bits: f64,
    /// ∂value/∂ξ for ξ = (p_c, p_t) ([`crate::camera::Viewpoint::xi`]), per metre.
    pub gradient: nalgebra::Vector6<f64>,
    /// Rays in the evaluation.
    pub rays: usize,
    /// Rays that were actually marched (the rest provably add nothing).
    pub rays_marched: usize,
    /// Rays inside the image rectangle bounding the ROI's projection (all rays when it is
    /// unbounded or pruning is off): the "ROI rays", a natural per-ray normaliser of I_s.
    pub roi_rays: usize,
    /// Samples evaluated.
    pub samples: u64,
}

impl Utility {
    /// Euclidean norm of the gradient.
    pub fn gradient_norm(&self) -> f64 {
        self.gradient.norm()
    }
}

/// Per-ray gain (bits) at the evaluation's ray resolution, row-major (paper Fig. 4 bottom row).
#[derive(Clone, Debug, PartialEq)]
pub struct GainImage {
    /// Width in rays.
    pub width: u32,
    /// Height in rays.
    pub height: u32,
    /// Gain of each ray in bits.
    pub gain_bits: Vec<f32>,
}

#[cfg(test)]
mod tests {
    use super::evaluate::evaluate;
    use super::*;
    use crate::camera::{CameraIntrinsics, Viewpoint};
    use crate::frame::DepthImage;
    use crate::fusion::fuse_depth;
    use crate::grid::{FusionParams, GridSpec, Roi, VoxelGrid};
    use nalgebra::Vector3;
    use strum::IntoEnumIterator;

    /// A small grid with a partially observed ROI and clutter in front of it.
    fn scene() -> (VoxelGrid, CameraIntrinsics, Viewpoint) {
        let spec = GridSpec::centred(Vector3::zeros(), Vector3::new(0.12, 0.12, 0.12), 0.002).unwrap();
        let roi = Roi { centre_m: Vector3::zeros(), edge_m: 0.06 };
        let mut grid = VoxelGrid::new(spec, roi, FusionParams::default()).unwrap();
        let k = CameraIntrinsics::realsense_l515().downscaled(12);
        // Observe from the side: a wall of depth that leaves part of the ROI unknown.
        let side = Viewpoint::new(Vector3::new(0.0, -0.3, 0.02), Vector3::new(0.0, 0.0, 0.0));
        let mut depth = DepthImage::new(k.width, k.height);
        for v in 0..k.height {
            for u in 0..k.width {
                depth.depth_m[(v * k.width + u) as usize] =
                    if u < k.width / 2 { 0.29 + 0.0003 * v as f32 } else { 0.0 };
            }
        }
        fuse_depth(&mut grid, &k, &side.pose(), &depth, None).unwrap();
        (grid, k, Viewpoint::new(Vector3::new(-0.31, 0.05, 0.03), Vector3::new(0.004, -0.003, 0.002)))
    }

    /// ∂f/∂ξ by central differences. Trilinear interpolation has kinks at voxel faces; a step
    /// far below the voxel size (2 mm) keeps almost every sample on one side of them, and f64
    /// keeps rounding small.
    fn central_differences(vp: &Viewpoint, f: impl Fn(&Viewpoint) -> f64) -> Vec<f64> {
        let h = 1e-8;
        (0..6)
            .map(|c| {
                let mut a = vp.xi();
                a[c] += h;
                let up = f(&Viewpoint::from_xi(&a));
                a[c] -= 2.0 * h;
                let um = f(&Viewpoint::from_xi(&a));
                (up - um) / (2.0 * h)
            })
            .collect()
    }

    fn dense(c: &UtilityConfig) -> UtilityConfig {
        UtilityConfig { prune: false, ..*c }
    }

    #[test]
    fn gradient_matches_central_finite_differences() {
        let (grid, k, vp) = scene();
        for opacity in [Opacity::Raw, Opacity::Sigmoid { steepness: 20.0 }] {
            let cfg = UtilityConfig { opacity, transmittance_cutoff: 0.0, ..Default::default() };
            let u = UtilityRequest::new(&grid, &k, &vp, &cfg).evaluate().map(|e| e.utility).unwrap();
            assert!(u.value > 0.0);
            let fd = central_differences(&vp, |v| {
                UtilityRequest::new(&grid, &k, v, &cfg).evaluate().map(|e| e.utility).unwrap().value
            });
            let norm = fd.iter().map(|x| x * x).sum::<f64>().sqrt();
            let err = (0..6).map(|c| (fd[c] - u.gradient[c]).powi(2)).sum::<f64>().sqrt();
            assert!(err / norm < 1e-3, "{opacity:?}: analytic {:?} vs FD {fd:?}", u.gradient);
        }
    }

    #[test]
    fn pruned_matches_dense() {
        let (grid, k, vp) = scene();
        let cfg = UtilityConfig::default();
        let p = UtilityRequest::new(&grid, &k, &vp, &cfg).evaluate().map(|e| e.utility).unwrap();
        let d = UtilityRequest::new(&grid, &k, &vp, &dense(&cfg)).evaluate().map(|e| e.utility).unwrap();
        assert!(((p.value - d.value) / d.value).abs() < 1e-3, "{} vs {}", p.value, d.value);
        let dot: f64 = (0..6).map(|c| p.gradient[c] * d.gradient[c]).sum();
        assert!(dot / (p.gradient_norm() * d.gradient_norm()) > 0.999);
        assert!(p.samples * 4 < d.samples, "pruning should skip most samples: {} vs {}", p.samples, d.samples);
    }

    #[test]
    fn value_only_evaluation_is_bit_identical_and_carries_no_gradient() {
        let (grid, k, vp) = scene();
        for objective in [Objective::Sum, Objective::Mean, Objective::LogMean] {
            let cfg = UtilityConfig { objective, ..Default::default() };
            let full = UtilityRequest::new(&grid, &k, &vp, &cfg).evaluate().map(|e| e.utility).unwrap();
            let (value, image) = UtilityRequest::new(&grid, &k, &vp, &cfg)
                .value_only()
                .with_gain_image()
                .evaluate()
                .map(|e| (e.utility, e.gain_image.expect("requested")))
                .unwrap();
            assert!(full.gradient_norm() > 0.0);
            assert_eq!(value.value.to_bits(), full.value.to_bits(), "{objective:?}");
            assert_eq!(value.gain_bits.to_bits(), full.gain_bits.to_bits());
            assert_eq!(value.gradient, nalgebra::Vector6::zeros());
            assert_eq!((value.rays_marched, value.samples), (full.rays_marched, full.samples));
            let (_, full_image) = UtilityRequest::new(&grid, &k, &vp, &cfg)
                .with_gain_image()
                .evaluate()
                .map(|e| (e.utility, e.gain_image.expect("requested")))
                .unwrap();
            assert_eq!(image, full_image);
            assert_eq!(
                UtilityRequest::new(&grid, &k, &vp, &cfg).value_only().evaluate().map(|e| e.utility).unwrap(),
                value
            );
        }
    }

    #[test]
    fn simd_marchers_match_the_scalar_one_and_each_other() {
        let (grid, k, vp) = scene();
        let info = super::field::InfoField::new(&grid, 0);
        let views = [vp, Viewpoint::new(Vector3::new(0.05, -0.3, 0.1), Vector3::new(0.01, 0.0, -0.01))];
        for view in views {
            for opacity in [Opacity::Raw, Opacity::Sigmoid { steepness: 20.0 }] {
                let cfg = UtilityConfig { opacity, ..Default::default() };
                let (scalar, scalar_img) =
                    evaluate(&grid, &info, &k, &view, &cfg, true, true, Backend::Scalar).unwrap();
                assert!(scalar.value > 0.0);
                let mut simd_runs = Vec::new();
                for backend in [Backend::Avx2, Backend::Avx512] {
                    if !backend.is_available() {
                        eprintln!("no {} on this CPU: not compared", backend.name());
                        continue;
                    }
                    let (simd, simd_img) = evaluate(&grid, &info, &k, &view, &cfg, true, true, backend).unwrap();
                    assert!(
                        ((simd.value - scalar.value) / scalar.value).abs() < 1e-9,
                        "{}: {} vs {}",
                        backend.name(),
                        simd.value,
                        scalar.value
                    );
                    let norm = scalar.gradient_norm();
                    for c in 0..6 {
                        assert!(
                            (simd.gradient[c] - scalar.gradient[c]).abs() < 1e-9 * norm,
                            "{}: {:?} vs {:?}",
                            backend.name(),
                            simd.gradient,
                            scalar.gradient
                        );
                    }
                    assert_eq!(
                        (simd.samples, simd.rays_marched, simd.roi_rays),
                        (scalar.samples, scalar.rays_marched, scalar.roi_rays)
                    );
                    let (a, b) = (simd_img.unwrap(), scalar_img.as_ref().unwrap());
                    assert_eq!((a.width, a.height), (b.width, b.height));
                    for (x, y) in a.gain_bits.iter().zip(&b.gain_bits) {
                        assert!((x - y).abs() <= 1e-6 * y.abs().max(1e-3), "{x} vs {y}");
                    }
                    simd_runs.push((simd, a));
                }
                // Same operations per lane: four and eight lanes give the same bits.
                if let [(u4, i4), (u8, i8)] = &simd_runs[..] {
                    assert_eq!(u4.value.to_bits(), u8.value.to_bits());
                    assert_eq!(u4.gradient.map(f64::to_bits), u8.gradient.map(f64::to_bits));
                    assert_eq!(i4.gain_bits, i8.gain_bits);
                }
            }
        }
    }

    #[test]
    fn log_mean_objective_is_log_of_mean_gain() {
        let (grid, k, vp) = scene();
        let sum = UtilityRequest::new(&grid, &k, &vp, &UtilityConfig::default()).evaluate().map(|e| e.utility).unwrap();
        let cfg = UtilityConfig { objective: Objective::LogMean, ..Default::default() };
        let lm = UtilityRequest::new(&grid, &k, &vp, &cfg).evaluate().map(|e| e.utility).unwrap();
        assert!((lm.value - (sum.gain_bits / sum.rays as f64).ln()).abs() < 1e-9);
        for c in 0..6 {
            assert!((lm.gradient[c] - sum.gradient[c] / sum.gain_bits).abs() < 1e-9);
        }
    }

    #[test]
    fn gain_image_sums_to_the_utility() {
        let (grid, k, vp) = scene();
        let (u, img) = UtilityRequest::new(&grid, &k, &vp, &UtilityConfig::default())
            .with_gain_image()
            .evaluate()
            .map(|e| (e.utility, e.gain_image.expect("requested")))
            .unwrap();
        assert_eq!(img.gain_bits.len(), (img.width * img.height) as usize);
        let s: f64 = img.gain_bits.iter().map(|g| *g as f64).sum();
        assert!((s - u.gain_bits).abs() / u.gain_bits < 1e-5);
    }

    #[test]
    fn looking_away_from_the_roi_gains_nothing() {
        let (grid, k, _) = scene();
        let away = Viewpoint::new(Vector3::new(-0.31, 0.0, 0.0), Vector3::new(-0.5, 0.0, 0.0));
        let u = UtilityRequest::new(&grid, &k, &away, &UtilityConfig::default()).evaluate().map(|e| e.utility).unwrap();
        assert_eq!(u.gain_bits, 0.0);
        assert_eq!(u.rays_marched, 0);
    }

    /// Both visit models of the voxel gain.
    const VOXEL_GAINS: [GainMeasure; 2] = [GainMeasure::VoxelGain, GainMeasure::VoxelGainChord];

    fn voxel_gain_by(
        measure: GainMeasure,
        grid: &VoxelGrid,
        k: &CameraIntrinsics,
        vp: &Viewpoint,
        cfg: &UtilityConfig,
    ) -> Utility {
        UtilityRequest::new(grid, k, vp, cfg).with_measure(measure).evaluate().unwrap().utility
    }

    /// The chord model's G is continuous but its gradient jumps where a ray crosses a voxel's
    /// edge (its entry face changes); at the 1e-8 m step almost no ray pair does, so both models
    /// meet the same tolerance.
    #[test]
    fn voxel_gain_gradient_matches_central_finite_differences() {
        let (grid, k, vp) = scene();
        for measure in VOXEL_GAINS {
            for opacity in [Opacity::Raw, Opacity::Sigmoid { steepness: 20.0 }] {
                let cfg = UtilityConfig { opacity, transmittance_cutoff: 0.0, ..Default::default() };
                let u = voxel_gain_by(measure, &grid, &k, &vp, &cfg);
                assert!(u.value > 0.0 && u.gradient_norm() > 0.0);
                let fd = central_differences(&vp, |v| voxel_gain_by(measure, &grid, &k, v, &cfg).value);
                let norm = fd.iter().map(|x| x * x).sum::<f64>().sqrt();
                let err = (0..6).map(|c| (fd[c] - u.gradient[c]).powi(2)).sum::<f64>().sqrt();
                assert!(err / norm < 1e-3, "{measure:?} {opacity:?}: analytic {:?} vs FD {fd:?}", u.gradient);
            }
        }
    }

    #[test]
    fn voxel_gain_pruned_matches_dense_and_value_only_is_bit_identical() {
        let (grid, k, vp) = scene();
        let cfg = UtilityConfig::default();
        for measure in VOXEL_GAINS {
            let p = voxel_gain_by(measure, &grid, &k, &vp, &cfg);
            let d = voxel_gain_by(measure, &grid, &k, &vp, &dense(&cfg));
            assert!(((p.value - d.value) / d.value).abs() < 1e-6, "{measure:?}: {} vs {}", p.value, d.value);
            let dot: f64 = (0..6).map(|c| p.gradient[c] * d.gradient[c]).sum();
            assert!(dot / (p.gradient_norm() * d.gradient_norm()) > 0.999_999, "{measure:?}");
            assert!(p.samples * 4 < d.samples, "pruning should skip most samples: {} vs {}", p.samples, d.samples);
            let request = UtilityRequest::new(&grid, &k, &vp, &cfg).with_measure(measure);
            let (value, image) = request
                .value_only()
                .with_gain_image()
                .evaluate()
                .map(|e| (e.utility, e.gain_image.expect("requested")))
                .unwrap();
            assert_eq!(value.value.to_bits(), p.value.to_bits(), "{measure:?}");
            assert_eq!(value.gradient, nalgebra::Vector6::zeros());
            // Each ray's share of G: the shares add up to G.
            let s: f64 = image.gain_bits.iter().map(|g| *g as f64).sum();
            assert!((s - p.value).abs() / p.value < 1e-5, "{measure:?}: {s} vs {}", p.value);
        }
    }

    /// On the same view the two visit models count nearly the same voxels: both give a clear
    /// ray through a voxel's centre a visit of one voxel edge, and differ only in how a ray's
    /// visit is spread between neighbouring voxels, which matters at the edge of what the view
    /// sees (here G differs by 4.7 % and the gradients' cosine is 0.992; on `nbv bench`'s view
    /// by 1.3 %).
    #[test]
    fn the_visit_models_agree_on_a_partly_observed_roi() {
        let (grid, k, vp) = scene();
        let cfg = UtilityConfig::default();
        let (tri, chord) = VOXEL_GAINS.map(|m| voxel_gain_by(m, &grid, &k, &vp, &cfg)).into();
        let rel = (chord.value - tri.value).abs() / tri.value;
        assert!(rel < 0.1, "trilinear {} vs chord {}", tri.value, chord.value);
        let dot: f64 = (0..6).map(|c| tri.gradient[c] * chord.gradient[c]).sum();
        assert!(
            dot / (tri.gradient_norm() * chord.gradient_norm()) > 0.95,
            "{:?} vs {:?}",
            tri.gradient,
            chord.gradient
        );
    }

    /// Every marcher of the rays' transmittance (one ray at a time, four or eight lanes) and
    /// both copies of the visit loop (baseline and AVX2) give the voxel gain the same bits.
    #[test]
    #[cfg(target_arch = "x86_64")]
    fn voxel_gain_backends_and_loops_agree_exactly() {
        use std::sync::atomic::Ordering;
        let (grid, k, vp) = scene();
        let cfg = UtilityConfig::default();
        let run = |backend: Backend, gradient: bool| {
            [
                (cfg, GainMeasure::VoxelGain),
                (UtilityConfig { stride: 3, ..cfg }, GainMeasure::VoxelGain),
                (cfg, GainMeasure::VoxelGainChord),
            ]
            .map(|(c, measure)| {
                let request = UtilityRequest::new(&grid, &k, &vp, &c).with_measure(measure);
                let request = if gradient { request } else { request.value_only() };
                request.with_backend(backend).evaluate().unwrap().utility
            })
        };
        for gradient in [true, false] {
            let reference = run(Backend::Scalar, gradient);
            let mut compared = 0;
            for backend in Backend::iter() {
                if !backend.is_available() {
                    eprintln!("no {} on this CPU: not compared", backend.name());
                    continue;
                }
                for baseline_loop in [false, true] {
                    voxel_gain::SCALAR_ONLY.store(baseline_loop, Ordering::Relaxed);
                    let got = run(backend, gradient);
                    voxel_gain::SCALAR_ONLY.store(false, Ordering::Relaxed);
                    for (a, b) in got.iter().zip(&reference) {
                        assert!(a.value > 0.0);
                        let what = format!("{} (baseline loop: {baseline_loop}, gradient: {gradient})", backend.name());
                        assert_eq!(a.value.to_bits(), b.value.to_bits(), "{what}");
                        assert_eq!(a.gradient.map(f64::to_bits), b.gradient.map(f64::to_bits), "{what}");
                        assert_eq!((a.samples, a.rays_marched), (b.samples, b.rays_marched), "{what}");
                    }
                    compared += 1;
                }
            }
            assert!(compared >= 2);
        }
    }

    /// The ROI in known free space, seen whole from 0.2 m: every ROI voxel is crossed by many
    /// clear rays. The voxels are the paper's 2 mm, less than half the sample spacing (5.1 mm):
    /// without the visit points between samples whole voxel layers would go unvisited.
    fn clear_roi() -> (VoxelGrid, CameraIntrinsics, Viewpoint) {
        let spec = GridSpec::centred(Vector3::zeros(), Vector3::new(0.12, 0.12, 0.12), 0.002).unwrap();
        let roi = Roi { centre_m: Vector3::zeros(), edge_m: 0.06 };
        let mut grid = VoxelGrid::new(spec, roi, FusionParams::default()).unwrap();
        grid.fill_occupancy(0.12);
        let k = CameraIntrinsics::realsense_l515().downscaled(2);
        (grid, k, Viewpoint::new(Vector3::new(-0.2, 0.0, 0.0), Vector3::zeros()))
    }

    #[test]
    fn twice_the_rays_through_the_same_voxels_double_the_ray_sum_but_not_the_voxel_gain() {
        let (grid, k, vp) = clear_roi();
        // The same field of view with twice the columns: every voxel is crossed by twice the rays.
        let wide = CameraIntrinsics { width: 2 * k.width, fx: 2.0 * k.fx, cx: 2.0 * k.cx + 0.5, ..k };
        let cfg = UtilityConfig::default();
        let (is1, is2) = (
            UtilityRequest::new(&grid, &k, &vp, &cfg).evaluate().unwrap().utility,
            UtilityRequest::new(&grid, &wide, &vp, &cfg).evaluate().unwrap().utility,
        );
        let ratio = is2.gain_bits / is1.gain_bits;
        assert!((ratio - 2.0).abs() < 0.02, "I_s ratio {ratio}");
        for measure in VOXEL_GAINS {
            let (g1, g2) =
                (voxel_gain_by(measure, &grid, &k, &vp, &cfg), voxel_gain_by(measure, &grid, &wide, &vp, &cfg));
            assert!(((g2.value - g1.value) / g1.value).abs() < 1e-3, "{measure:?}: G {} vs {}", g1.value, g2.value);
            // Saturated: every ROI voxel's full bit is counted, once.
            let voxels = grid.roi_box().len() as f64;
            assert!((g1.value - voxels).abs() / voxels < 1e-3, "{measure:?}: G {} of {voxels} bits", g1.value);
        }
    }

    #[test]
    fn equal_requests_have_equal_keys_and_any_difference_another() {
        let (grid, k, vp) = clear_roi();
        let cfg = UtilityConfig::default();
        let base = UtilityRequest::new(&grid, &k, &vp, &cfg).value_only();
        assert_eq!(base.key(), UtilityRequest::new(&grid, &k, &vp, &cfg).value_only().key());
        let nudged = Viewpoint::new(vp.camera_m + Vector3::new(1e-12, 0.0, 0.0), vp.target_m);
        let signed = Viewpoint::new(vp.camera_m, Vector3::new(-0.0, 0.0, 0.0));
        let other_cfg = UtilityConfig { samples_per_ray: cfg.samples_per_ray + 1, ..cfg };
        let (copy, coarser) = (grid.clone(), k.downscaled(2));
        let differing = [
            UtilityRequest::new(&grid, &k, &vp, &cfg),
            base.with_gain_image(),
            base.with_measure(GainMeasure::VoxelGain),
            base.with_prior_margin(0.01),
            UtilityRequest::new(&grid, &k, &nudged, &cfg).value_only(),
            UtilityRequest::new(&grid, &k, &signed, &cfg).value_only(),
            UtilityRequest::new(&grid, &coarser, &vp, &cfg).value_only(),
            UtilityRequest::new(&grid, &k, &vp, &other_cfg).value_only(),
            UtilityRequest::new(&copy, &k, &vp, &cfg).value_only(),
        ];
        for (i, r) in differing.into_iter().enumerate() {
            assert_ne!(r.key(), base.key(), "request {i}");
        }
    }

    #[test]
    fn voxel_gain_is_bounded_by_the_roi_entropy_and_vanishes_looking_away() {
        let (grid, k, vp) = scene();
        let total: f64 = grid.roi_box().iter().map(|v| super::field::entropy_bits(grid.semantic(v).1).0).sum();
        for measure in VOXEL_GAINS {
            let u = voxel_gain_by(measure, &grid, &k, &vp, &UtilityConfig::default());
            assert!(u.value > 0.0 && u.value < total, "{measure:?}: {} of {total}", u.value);
            let away = Viewpoint::new(Vector3::new(-0.31, 0.0, 0.0), Vector3::new(-0.5, 0.0, 0.0));
            let u = voxel_gain_by(measure, &grid, &k, &away, &UtilityConfig::default());
            assert_eq!((u.value, u.gradient, u.rays_marched), (0.0, nalgebra::Vector6::zeros(), 0), "{measure:?}");
        }
    }
}
