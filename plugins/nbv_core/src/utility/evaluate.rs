//! Evaluating a viewpoint: the request, the rays of the camera, their parallel march and the
//! assembled value and gradient.

use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

use super::config::{Backend, GainMeasure, Objective, UtilityConfig};
use super::field::{InfoField, OpacityFn, Sampler};
use super::ray::{march, RayResult, RaySetup};
use super::{GainImage, Utility};
use crate::camera::{CameraIntrinsics, RotationJacobian, Viewpoint};
use crate::grid::{MapVersion, VoxelGrid};
use crate::{ConfigError, CoreError};

/// One utility evaluation: what to evaluate and what to compute besides the value.
///
/// `UtilityRequest::new(&grid, &camera, &view, &config)` asks for I_s and its gradient; drop the
/// gradient with [`value_only`](Self::value_only) (the same value bit for bit, at a fraction of
/// the cost), add the per-ray gain image with [`with_gain_image`](Self::with_gain_image), pick a
/// ray marcher with [`with_backend`](Self::with_backend) (default: [`Backend::detect`]).
#[derive(Clone, Copy)]
pub struct UtilityRequest<'a> {
    /// The map.
    pub grid: &'a VoxelGrid,
    /// The camera.
    pub intrinsics: &'a CameraIntrinsics,
    /// The viewpoint ξ = (p_c, p_t).
    pub viewpoint: &'a Viewpoint,
    /// Sampling, opacity and objective.
    pub config: &'a UtilityConfig,
    /// Also compute ∂I_s/∂ξ (else the gradient is zeros).
    pub gradient: bool,
    /// Also return the per-ray gain image.
    pub gain_image: bool,
    /// The ray marcher (the voxel gain has only the scalar one).
    pub backend: Backend,
    /// What is counted: the ray sum I_s or the voxel gain G.
    pub measure: GainMeasure,
    /// Width of the prior margin around the ROI, metres: unobserved voxels that close to the
    /// ROI carry the prior p_s = 0.5 too (0: the ROI alone, the paper's prior).
    pub prior_margin_m: f64,
}

impl<'a> UtilityRequest<'a> {
    /// The utility of `viewpoint` and its gradient, with this CPU's fastest ray marcher.
    pub fn new(
        grid: &'a VoxelGrid,
        intrinsics: &'a CameraIntrinsics,
        viewpoint: &'a Viewpoint,
        config: &'a UtilityConfig,
    ) -> Self {
        Self {
            grid,
            intrinsics,
            viewpoint,
            config,
            gradient: true,
            gain_image: false,
            backend: Backend::detect(),
            measure: GainMeasure::RaySum,
            prior_margin_m: 0.0,
        }
    }

    /// Without the gradient: all a planner ranking candidates, or a per-view record, needs.
    pub fn value_only(self) -> Self {
        Self { gradient: false, ..self }
    }

    /// Also the per-ray gain image.
    pub fn with_gain_image(self) -> Self {
        Self { gain_image: true, ..self }
    }

    /// With a chosen ray marcher, for comparing them (an error if this CPU cannot run it).
    pub fn with_backend(self, backend: Backend) -> Self {
        Self { backend, ..self }
    }

    /// Counting `measure` instead of the ray sum.
    pub fn with_measure(self, measure: GainMeasure) -> Self {
        Self { measure, ..self }
    }

    /// With the p_s = 0.5 prior on unobserved voxels up to `margin_m` metres around the ROI.
    pub fn with_prior_margin(self, margin_m: f64) -> Self {
        Self { prior_margin_m: margin_m, ..self }
    }

    /// Evaluates the request ([`evaluate_utility`]).
    pub fn evaluate(&self) -> Result<UtilityEvaluation, CoreError> {
        evaluate_utility(self)
    }

    /// What decides this request's result: requests with equal keys evaluate to the same bits
    /// (the evaluation is deterministic at any thread count), so a result can stand in for
    /// another's.
    pub fn key(&self) -> RequestKey {
        let bits = |v: &nalgebra::Vector3<f64>| v.map(f64::to_bits);
        RequestKey {
            map: self.grid.version(),
            intrinsics: *self.intrinsics,
            camera_bits: bits(&self.viewpoint.camera_m).into(),
            target_bits: bits(&self.viewpoint.target_m).into(),
            config: *self.config,
            gradient: self.gradient,
            gain_image: self.gain_image,
            backend: self.backend,
            measure: self.measure,
            prior_margin_bits: self.prior_margin_m.to_bits(),
        }
    }
}

/// Everything a [`UtilityRequest`]'s result depends on ([`UtilityRequest::key`]): the map's
/// version and the request's fields, the viewpoint and the margin bit for bit (so that, say,
/// −0.0 and +0.0 are different keys).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RequestKey {
    map: MapVersion,
    intrinsics: CameraIntrinsics,
    camera_bits: [u64; 3],
    target_bits: [u64; 3],
    config: UtilityConfig,
    gradient: bool,
    gain_image: bool,
    backend: Backend,
    measure: GainMeasure,
    prior_margin_bits: u64,
}

/// The result of a [`UtilityRequest`].
#[derive(Clone, Debug, PartialEq)]
pub struct UtilityEvaluation {
    /// Value, gain and (when asked for) gradient.
    pub utility: Utility,
    /// The per-ray gain image, when asked for.
    pub gain_image: Option<GainImage>,
}

/// The marcher an evaluation runs: `backend` when this CPU has it, and one ray at a time for the
/// dense reference (several rays per instruction assume pruning's cut-off).
pub(super) fn marcher(backend: Backend, config: &UtilityConfig) -> Result<Backend, CoreError> {
    if !backend.is_available() {
        return Err(CoreError::InvalidInput(format!("this CPU cannot run the {} ray marcher", backend.name())));
    }
    Ok(if config.prune { backend } else { Backend::Scalar })
}

/// Evaluates the utility of a viewpoint as `request` asks: the one entry point.
pub fn evaluate_utility(request: &UtilityRequest) -> Result<UtilityEvaluation, CoreError> {
    let r = request;
    if !(r.prior_margin_m.is_finite() && r.prior_margin_m >= 0.0) {
        return Err(CoreError::InvalidConfig(ConfigError::new(
            "prior_margin_m",
            format!("must be ≥ 0 m, got {}", r.prior_margin_m),
        )));
    }
    let margin = (r.prior_margin_m / r.grid.spec().resolution_m).round() as usize;
    let info = InfoField::new(r.grid, margin);
    match r.measure {
        GainMeasure::RaySum => {
            evaluate(r.grid, &info, r.intrinsics, r.viewpoint, r.config, r.gain_image, r.gradient, r.backend)
        }
        GainMeasure::VoxelGain | GainMeasure::VoxelGainChord => super::voxel_gain::evaluate_voxel_gain(
            r.grid,
            &info,
            r.intrinsics,
            r.viewpoint,
            r.config,
            r.gain_image,
            r.gradient,
            r.backend,
            r.measure == GainMeasure::VoxelGainChord,
        ),
    }
    .map(|(utility, gain_image)| UtilityEvaluation { utility, gain_image })
}

/// What every ray of one view shares: the march set-up, the camera's rotation and its Jacobian,
/// the ray grid (one ray per `stride × stride` pixels) and, with pruning, the rows and columns
/// that can reach the ROI's stencil box.
pub(super) struct ViewRays<'a> {
    pub(super) setup: RaySetup,
    pub(super) rot: Matrix3<f64>,
    pub(super) jac: RotationJacobian,
    pub(super) origin: Vector3<f64>,
    pub(super) intrinsics: &'a CameraIntrinsics,
    /// Pixels per ray along each image axis.
    pub(super) stride: u32,
    pub(super) cols: u32,
    pub(super) rows: u32,
    /// Pixel offset of a ray inside its `stride × stride` block.
    pub(super) offset: f64,
    pub(super) row_range: std::ops::Range<u32>,
    pub(super) col_range: std::ops::Range<u32>,
}

impl<'a> ViewRays<'a> {
    /// Checks the request and lays out the rays of `viewpoint`.
    pub(super) fn new(
        grid: &VoxelGrid,
        info: &InfoField,
        intrinsics: &'a CameraIntrinsics,
        viewpoint: &Viewpoint,
        config: &UtilityConfig,
    ) -> Result<Self, CoreError> {
        config.validate()?;
        viewpoint.validate()?;
        let spec = grid.spec();
        let res = spec.resolution_m;
        let corner = |i: i64, k: usize| spec.min_m[k] + i as f64 * res;
        let setup = RaySetup {
            near: config.near_m,
            dt: config.sample_spacing_m(),
            n: config.samples_per_ray,
            opacity: OpacityFn::new(config.opacity),
            prune: config.prune,
            cutoff: config.transmittance_cutoff,
            grid_lo: spec.min_m - Vector3::repeat(0.5 * res + 1e-9),
            grid_hi: spec.max_m() + Vector3::repeat(0.5 * res + 1e-9),
            info_lo: Vector3::from_fn(|k, _| corner(info.lo[k], k) - 0.5 * res - 1e-9),
            info_hi: Vector3::from_fn(|k, _| corner(info.hi[k], k) + 0.5 * res + 1e-9),
        };
        let (rot, jac) = viewpoint.rotation_with_jacobian();
        let origin = viewpoint.camera_m;
        let s = config.stride;
        let cols = intrinsics.width.div_ceil(s);
        let rows = intrinsics.height.div_ceil(s);
        let offset = (s - 1) as f64 / 2.0;
        // Rays outside the image rectangle that bounds the projection of the ROI's stencil box
        // cannot enter it (the box is convex), so with pruning only that rectangle is marched.
        let (row_range, col_range) = if config.prune {
            match intrinsics.project_box(&rot.transpose(), &origin, &setup.info_lo, &setup.info_hi, 1e-6) {
                Some((u0, u1, v0, v1)) => {
                    let (u0, u1, v0, v1) = (u0 - 1.0, u1 + 1.0, v0 - 1.0, v1 + 1.0);
                    let to_idx = |x: f64, n: u32| ((x - offset) / s as f64).clamp(0.0, n as f64);
                    (
                        to_idx(v0, rows).floor() as u32..to_idx(v1, rows).ceil().min(rows as f64) as u32 + 1,
                        to_idx(u0, cols).floor() as u32..to_idx(u1, cols).ceil().min(cols as f64) as u32 + 1,
                    )
                }
                None => (0..rows, 0..cols),
            }
        } else {
            (0..rows, 0..cols)
        };
        let row_range = row_range.start..row_range.end.min(rows);
        let col_range = col_range.start..col_range.end.min(cols);
        Ok(Self { setup, rot, jac, origin, intrinsics, stride: s, cols, rows, offset, row_range, col_range })
    }

    /// The unit direction, in the camera frame, of the ray at grid row `r`, column `c`.
    #[inline]
    pub(super) fn camera_ray(&self, r: u32, c: u32) -> Vector3<f64> {
        let (s, k) = (self.stride, self.intrinsics);
        let v = (r * s) as f64 + self.offset;
        let u = (c * s) as f64 + self.offset;
        k.pixel_ray(u.min(k.width as f64 - 1.0), v.min(k.height as f64 - 1.0)).normalize()
    }

    /// The ray at grid row `r`, column `c`: its unit direction in the camera frame and in the
    /// world.
    #[inline]
    pub(super) fn ray_directions(&self, r: u32, c: u32) -> (Vector3<f64>, Vector3<f64>) {
        let dc = self.camera_ray(r, c);
        (dc, self.rot * dc)
    }

    /// Rays in the whole image at this stride.
    pub(super) fn ray_count(&self) -> usize {
        (self.rows * self.cols) as usize
    }

    /// Rays inside the rectangle bounding the ROI's projection (see [`Utility::roi_rays`]).
    pub(super) fn roi_rays(&self) -> usize {
        let (r, c) = (&self.row_range, &self.col_range);
        (r.end.saturating_sub(r.start) * c.end.saturating_sub(c.start)) as usize
    }
}

#[allow(clippy::too_many_arguments)]
pub(super) fn evaluate(
    grid: &VoxelGrid,
    info: &InfoField,
    intrinsics: &CameraIntrinsics,
    viewpoint: &Viewpoint,
    config: &UtilityConfig,
    want_image: bool,
    want_gradient: bool,
    backend: Backend,
) -> Result<(Utility, Option<GainImage>), CoreError> {
    let view = ViewRays::new(grid, info, intrinsics, viewpoint, config)?;
    let sampler = Sampler::new(grid, info);
    let backend = marcher(backend, config)?;
    #[cfg(not(target_arch = "x86_64"))]
    let _ = backend; // only the scalar marcher exists there
    let ViewRays { ref setup, rot, ref jac, origin, stride: s, cols, rows, ref row_range, ref col_range, .. } = view;

    struct Row {
        gain: f64,
        /// Σ over rays of b·dcᵀ: each ray's tangent b reaches ξ through ∂d/∂ξ_k = ∂R/∂ξ_k·dc,
        /// and bᵀ·∂R/∂ξ_k·dc = ⟨∂R/∂ξ_k, b·dcᵀ⟩, so one outer product per ray replaces six
        /// matrix–vector products.
        b_dc: Matrix3<f64>,
        /// Σ over rays of a (the direct ∂/∂p_c part).
        a: Vector3<f64>,
        marched: usize,
        samples: u64,
        image: Vec<f32>,
    }
    let per_row: Vec<Row> = (0..rows)
        .into_par_iter()
        .map(|r| {
            let mut row = Row {
                gain: 0.0,
                b_dc: Matrix3::zeros(),
                a: Vector3::zeros(),
                marched: 0,
                samples: 0,
                image: Vec::new(),
            };
            if want_image {
                row.image.resize(cols as usize, 0.0);
            }
            if !row_range.contains(&r) {
                return row;
            }
            let camera_ray = |c: u32| view.camera_ray(r, c);
            // Rays are added in column order on either path, so the sum does not depend on it.
            let add = |row: &mut Row, c: u32, dc: &Vector3<f64>, ray: &RayResult| {
                if ray.samples > 0 {
                    row.marched += 1;
                    row.samples += ray.samples as u64;
                }
                if ray.gain != 0.0 || ray.a != Vector3::zeros() || ray.b != Vector3::zeros() {
                    row.gain += ray.gain;
                    row.b_dc += ray.b * dc.transpose();
                    row.a += ray.a;
                }
                if want_image {
                    row.image[c as usize] = ray.gain as f32;
                }
            };
            #[cfg(target_arch = "x86_64")]
            if backend != Backend::Scalar {
                let args = super::simd::MarchArgs { sampler: &sampler, setup, origin };
                let n = backend.lanes() as u32;
                let (mut dc, mut d) = ([Vector3::zeros(); 8], [Vector3::zeros(); 8]);
                let mut rays: [RayResult; 8] = std::array::from_fn(|_| RayResult::default());
                let mut c = col_range.start;
                while c < col_range.end {
                    let lanes = (col_range.end - c).min(n) as usize;
                    for l in 0..lanes {
                        dc[l] = camera_ray(c + l as u32);
                        d[l] = rot * dc[l];
                    }
                    // SAFETY: the backend was checked to be available on this CPU above.
                    unsafe {
                        match (backend, want_gradient) {
                            (Backend::Avx512, true) => {
                                super::simd::avx512::march::<true>(&args, &d[..lanes], &mut rays)
                            }
                            (Backend::Avx512, false) => {
                                super::simd::avx512::march::<false>(&args, &d[..lanes], &mut rays)
                            }
                            (_, true) => super::simd::avx2::march::<true>(&args, &d[..lanes], &mut rays),
                            (_, false) => super::simd::avx2::march::<false>(&args, &d[..lanes], &mut rays),
                        }
                    }
                    for l in 0..lanes {
                        add(&mut row, c + l as u32, &dc[l], &rays[l]);
                    }
                    c += n;
                }
                return row;
            }
            for c in col_range.clone() {
                let dc = camera_ray(c);
                let d = rot * dc;
                let ray = if want_gradient {
                    march::<true>(&sampler, setup, &origin, &d)
                } else {
                    march::<false>(&sampler, setup, &origin, &d)
                };
                add(&mut row, c, &dc, &ray);
            }
            row
        })
        .collect();

    let scale = (s as f64) * (s as f64);
    let mut gain = 0.0;
    let mut grad = [0.0; 6];
    let mut marched = 0;
    let mut samples = 0;
    for row in &per_row {
        gain += row.gain;
        for (k, g) in grad.iter_mut().enumerate() {
            *g += jac.d_rotation[k].component_mul(&row.b_dc).sum() + if k < 3 { row.a[k] } else { 0.0 };
        }
        marched += row.marched;
        samples += row.samples;
    }
    let rays = view.ray_count();
    let gain_bits = gain * scale;
    let grad_sum = grad.map(|g| g * scale);
    let (value, gradient) = match config.objective {
        Objective::Sum => (gain_bits, grad_sum),
        Objective::Mean => (gain / rays as f64, grad.map(|x| x / rays as f64)),
        Objective::LogMean => {
            let g = gain.max(1e-300);
            ((g / rays as f64).ln(), grad.map(|x| x / g))
        }
    };
    let image = want_image.then(|| GainImage {
        width: cols,
        height: rows,
        gain_bits: per_row.into_iter().flat_map(|r| r.image).collect(),
    });
    let roi_rays = view.roi_rays();
    let gradient = gradient.into();
    Ok((Utility { value, gain_bits, gradient, rays, rays_marched: marched, roi_rays, samples }, image))
}
