//! Marching one ray: which of its samples can matter (exact pruning) and the sum
//! Σ_i T(i) H(p_s(i)) with its tangents (the scalar marcher).

use nalgebra::Vector3;

use super::field::{entropy_bits, Memo, OpacityFn, Sampler};
use crate::geometry::line_box_interval;

/// Entry and exit distances of a ray into an axis-aligned box, or `None` if it misses.
#[inline]
pub(super) fn ray_box(o: &Vector3<f64>, inv_d: &[f64; 3], lo: &Vector3<f64>, hi: &Vector3<f64>) -> Option<(f64, f64)> {
    line_box_interval(o, inv_d, lo, hi).filter(|(t0, t1)| t0 <= t1)
}

/// Result of marching one ray: gain, tangent (a, b) and samples evaluated.
#[derive(Default)]
pub(super) struct RayResult {
    pub(super) gain: f64,
    pub(super) a: Vector3<f64>,
    pub(super) b: Vector3<f64>,
    pub(super) samples: u32,
}

pub(super) struct RaySetup {
    pub(super) near: f64,
    pub(super) dt: f64,
    pub(super) n: usize,
    pub(super) opacity: OpacityFn,
    pub(super) prune: bool,
    pub(super) cutoff: f64,
    /// Stencil box of the grid (world), for skipping samples before the grid.
    pub(super) grid_lo: Vector3<f64>,
    pub(super) grid_hi: Vector3<f64>,
    /// Stencil box of the ROI (world), where entropy can be non-zero.
    pub(super) info_lo: Vector3<f64>,
    pub(super) info_hi: Vector3<f64>,
}

/// The samples of a ray that can matter: all of them, or with pruning those from the grid's
/// entry to the ROI's exit (`None` when the ray misses the ROI's stencil box).
#[inline]
pub(super) fn sample_range(setup: &RaySetup, o: &Vector3<f64>, d: &Vector3<f64>) -> Option<(usize, usize)> {
    sample_span(setup, o, d).map(|span| (span.start, span.end))
}

/// The samples of a ray that can matter, and where it crosses the ROI's stencil box.
pub(super) struct SampleSpan {
    /// First sample marched.
    pub(super) start: usize,
    /// Last sample marched (inclusive).
    pub(super) end: usize,
    /// The ray's distances (m) of entry and exit of the stencil box, (−∞, ∞) without pruning:
    /// a point of the ray outside them has no stencil corner in the box.
    pub(super) info_t: (f64, f64),
}

/// [`sample_range`] with the ray's interval in the stencil box.
#[inline]
pub(super) fn sample_span(setup: &RaySetup, o: &Vector3<f64>, d: &Vector3<f64>) -> Option<SampleSpan> {
    if !setup.prune {
        return Some(SampleSpan { start: 0, end: setup.n - 1, info_t: (f64::NEG_INFINITY, f64::INFINITY) });
    }
    let far = setup.near + setup.dt * (setup.n - 1) as f64;
    let inv_d = [1.0 / d.x, 1.0 / d.y, 1.0 / d.z];
    let (ti0, ti1) = ray_box(o, &inv_d, &setup.info_lo, &setup.info_hi)?;
    if ti1 < setup.near || ti0 > far {
        return None;
    }
    let tg0 = ray_box(o, &inv_d, &setup.grid_lo, &setup.grid_hi).map_or(ti0, |(a, _)| a);
    let start = (((tg0.max(setup.near) - setup.near) / setup.dt).floor().max(0.0)) as usize;
    let end = (((ti1.min(far) - setup.near) / setup.dt).ceil() as usize).min(setup.n - 1);
    Some(SampleSpan { start, end, info_t: (ti0, ti1) })
}

/// The transmittance T along a ray and its tangent (a, b), advanced one sample at a time:
/// T' = T·(1 − α(p_o)), dT' = dT·(1 − α) − T·α'·∇p_o·(E + tD). Both marchers (the ray sum and
/// the voxel gain) share it, so they see the same T.
pub(super) struct Transmittance {
    /// T before the current sample.
    pub(super) value: f64,
    /// The E part of dT.
    pub(super) a: Vector3<f64>,
    /// The D part of dT.
    pub(super) b: Vector3<f64>,
    opacity_memo: Memo,
}

impl Transmittance {
    /// T = 1 with a zero tangent: the ray leaves the camera.
    pub(super) fn new() -> Self {
        Self { value: 1.0, a: Vector3::zeros(), b: Vector3::zeros(), opacity_memo: Memo::new() }
    }

    /// Passes the sample at distance `t` whose stencil is `(i0, f)`: T (and with `GRAD` its
    /// tangent) is multiplied through by the sample's transparency 1 − α.
    #[inline(always)]
    pub(super) fn absorb<const GRAD: bool>(
        &mut self,
        s: &Sampler,
        setup: &RaySetup,
        i0: &[i64; 3],
        f: &[f64; 3],
        t: f64,
    ) {
        let (po, uniform) = s.occupancy(i0, f);
        let (alpha, dalpha) = match uniform {
            // Identical corners: p_o is the table value and ∇p_o = 0, so only α is needed.
            Some(raw) => self.opacity_memo.get(raw as u16 as u64, || setup.opacity.eval(po.value)),
            None => setup.opacity.eval(po.value),
        };
        if GRAD {
            self.a *= 1.0 - alpha;
            self.b *= 1.0 - alpha;
            if uniform.is_none() {
                let g = po.grad * (self.value * dalpha);
                self.a -= g;
                self.b -= g * t;
            }
        }
        self.value *= 1.0 - alpha;
    }
}

/// Marches one ray; with `GRAD` false the tangents are skipped (left zero) and the gain is the
/// same, bit for bit: the value's arithmetic does not depend on them.
pub(super) fn march<const GRAD: bool>(s: &Sampler, setup: &RaySetup, o: &Vector3<f64>, d: &Vector3<f64>) -> RayResult {
    let mut out = RayResult { gain: 0.0, a: Vector3::zeros(), b: Vector3::zeros(), samples: 0 };
    let Some((i_start, i_end)) = sample_range(setup, o, d) else { return out };
    let mut trans = Transmittance::new();
    let mut entropy_memo = Memo::new();
    for i in i_start..=i_end {
        let t = setup.near + setup.dt * i as f64;
        let x = o + d * t;
        let (i0, f) = s.locate(&x);
        if !setup.prune || s.stencil_touches_roi(&i0) {
            let ps = if setup.prune { s.semantic(&i0, &f) } else { s.semantic_checked(&i0, &f) };
            let (h, dh) = entropy_memo.get(ps.value.to_bits(), || entropy_bits(ps.value));
            if h != 0.0 || dh != 0.0 {
                out.gain += trans.value * h;
                if GRAD {
                    // d(T·H) = dT·H + T·H'·∇p_s·(E + tD)
                    let g = ps.grad * (trans.value * dh);
                    out.a += trans.a * h + g;
                    out.b += trans.b * h + g * t;
                }
            }
        }
        trans.absorb::<GRAD>(s, setup, &i0, &f, t);
        out.samples += 1;
        if setup.prune && trans.value < setup.cutoff {
            break;
        }
    }
    out
}
