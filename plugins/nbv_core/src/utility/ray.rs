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
#[derive(Clone, Copy)]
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

/// The transmittance of a group of neighbouring rays (one per lane) before each sample they
/// march, from each ray's first sample until the cut-off ends it (the sample that crosses the
/// cut-off included): what the voxel gain's visits read. Stored sample-major with one slot per
/// lane, so the SIMD marcher writes a whole vector per sample; [`TransmittanceRuns::march`]
/// fills it one ray at a time with the same bits.
#[derive(Default)]
pub(super) struct TransmittanceRuns {
    /// Lanes per sample slot.
    lanes: usize,
    /// The group's first sample.
    first: usize,
    /// Per lane: its first sample and how many it marched.
    start: [usize; 8],
    count: [usize; 8],
    /// T before each sample, at `(i − first) · lanes + lane`.
    value: Vec<f64>,
    /// The E part a of its tangent, per axis (with the gradient).
    a: [Vec<f64>; 3],
    /// The D part b of its tangent, per axis (with the gradient).
    b: [Vec<f64>; 3],
}

/// One ray of a [`TransmittanceRuns`] group.
#[derive(Clone, Copy)]
pub(super) struct TransmittanceRun<'a> {
    runs: &'a TransmittanceRuns,
    lane: usize,
}

impl TransmittanceRun<'_> {
    /// Samples marched.
    #[inline(always)]
    pub(super) fn len(&self) -> usize {
        self.runs.count[self.lane]
    }

    #[inline(always)]
    fn slot(&self, k: usize) -> usize {
        (self.runs.start[self.lane] + k - self.runs.first) * self.runs.lanes + self.lane
    }

    /// T before the ray's `k`-th sample.
    #[inline(always)]
    pub(super) fn value(&self, k: usize) -> f64 {
        self.runs.value[self.slot(k)]
    }

    /// The tangent (a, b) of T before the ray's `k`-th sample (recorded with the gradient only).
    #[inline(always)]
    pub(super) fn tangent(&self, k: usize) -> ([f64; 3], [f64; 3]) {
        let i = self.slot(k);
        let (a, b) = (&self.runs.a, &self.runs.b);
        ([a[0][i], a[1][i], a[2][i]], [b[0][i], b[1][i], b[2][i]])
    }
}

impl TransmittanceRuns {
    /// Makes room for `lanes` rays whose samples lie in `first..=last`, every lane empty. Slots
    /// are written before they are read, so the storage is only grown, never cleared.
    pub(super) fn reset(&mut self, lanes: usize, first: usize, last: usize, gradient: bool) {
        debug_assert!((1..=8).contains(&lanes));
        self.lanes = lanes;
        self.first = first;
        self.count = [0; 8];
        self.start = [first; 8];
        let slots = (last + 1).saturating_sub(first) * lanes;
        let grow = |v: &mut Vec<f64>| {
            if v.len() < slots {
                v.resize(slots, 0.0);
            }
        };
        grow(&mut self.value);
        if gradient {
            self.a.iter_mut().chain(self.b.iter_mut()).for_each(grow);
        }
    }

    /// Sets lane `lane`'s first sample and count (the SIMD marcher's result).
    #[inline(always)]
    pub(super) fn set_lane(&mut self, lane: usize, start: usize, count: usize) {
        self.start[lane] = start;
        self.count[lane] = count;
    }

    /// The storage of sample `i`'s slots: T, a and b, each `lanes` wide.
    #[inline(always)]
    pub(super) fn slots_mut(&mut self, i: usize) -> (&mut [f64], [&mut [f64]; 3], [&mut [f64]; 3]) {
        let range = (i - self.first) * self.lanes..(i - self.first + 1) * self.lanes;
        // Without the gradient the tangents' storage is empty: empty slots.
        fn cut(v: &mut [f64], range: std::ops::Range<usize>) -> &mut [f64] {
            v.get_mut(range).unwrap_or_default()
        }
        let [a0, a1, a2] = &mut self.a;
        let [b0, b1, b2] = &mut self.b;
        (
            &mut self.value[range.clone()],
            [cut(a0, range.clone()), cut(a1, range.clone()), cut(a2, range.clone())],
            [cut(b0, range.clone()), cut(b1, range.clone()), cut(b2, range)],
        )
    }

    /// Lane `lane`'s ray.
    #[inline(always)]
    pub(super) fn lane(&self, lane: usize) -> TransmittanceRun<'_> {
        TransmittanceRun { runs: self, lane }
    }

    /// Marches the ray `o + t·d` over `span` one sample at a time with [`Transmittance`], as
    /// the group's only lane.
    pub(super) fn march<const GRAD: bool>(
        &mut self,
        s: &Sampler,
        setup: &RaySetup,
        o: &Vector3<f64>,
        d: &Vector3<f64>,
        span: &SampleSpan,
    ) {
        self.reset(1, span.start, span.end, GRAD);
        let mut trans = Transmittance::new();
        let mut count = 0;
        for i in span.start..=span.end {
            let k = i - span.start;
            self.value[k] = trans.value;
            if GRAD {
                for axis in 0..3 {
                    self.a[axis][k] = trans.a[axis];
                    self.b[axis][k] = trans.b[axis];
                }
            }
            count += 1;
            let t = setup.near + setup.dt * i as f64;
            let (i0, f) = s.locate(&(o + d * t));
            trans.absorb::<GRAD>(s, setup, &i0, &f, t);
            if setup.prune && trans.value < setup.cutoff {
                break;
            }
        }
        self.set_lane(0, span.start, count);
    }
}
