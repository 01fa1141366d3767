//! The 4D voxel grid of paper §IV-B: occupancy, semantic class, semantic probability and ROI.
//!
//! # Layout and memory
//! The paper stores four floats per voxel (126 MB for the default 150 × 150 × 350 grid). Here:
//! - occupancy is an `i16` log-odds value in fixed point ([`LOGODDS_SCALE`] steps per unit), so
//!   every update is an exact integer addition (bit-for-bit deterministic) and a 64 Ki-entry
//!   lookup table turns it into a probability without calling `exp`;
//! - "observed at least once" is one bit per voxel (for the ROI-coverage metric);
//! - the ROI indicator is the index box of the ROI cube (an axis-aligned cube never changes, so a
//!   per-voxel flag would only repeat it);
//! - semantic class and probability are stored only inside the ROI box. Outside the ROI every
//!   voxel starts as background with p_s = 1 (certain background, zero entropy) and the paper's
//!   update rule can never change that: a matching background measurement keeps it at the clamp,
//!   and a node measurement with score s < 1 loses the "greater probability wins" comparison.
//!   Storing those constants would cost 31.5 MB and change nothing.
//!
//! The default grid is about 19.7 MB resident, and about 34 MB once a full 960 × 540 frame has
//! been fused (the fusion keeps its per-pixel buffers) ([`VoxelGrid::resident_bytes`]).
//!
//! # Semantic probability
//! p_s(x) is the probability that voxel x belongs to class c_s(x) (−1 background, 0 fruit node,
//! 1 leaf node). The paper describes the initial background voxels as having "a probability close
//! to zero", meaning a near-zero probability of being a node; in the representation used here that
//! is p_s(background) = 1. The Shannon entropy used by the utility is symmetric, H(p) = H(1 − p),
//! so the two readings give the same utility.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::class::NodeClass;
use crate::{ConfigError, CoreError};

/// Fixed-point steps per unit of occupancy log-odds (±8 representable, clamps are within ±3.5).
pub const LOGODDS_SCALE: f64 = 4096.0;

/// Geometry of the grid: its lower corner, extent and voxel edge (metres).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GridSpec {
    /// World position of the grid's lower corner in metres.
    pub min_m: Vector3<f64>,
    /// Number of voxels along x, y, z.
    pub dims: [usize; 3],
    /// Voxel edge length in metres.
    pub resolution_m: f64,
}

impl GridSpec {
    /// A grid of `size_m` metres centred on `centre_m` with voxels of `resolution_m`.
    pub fn centred(centre_m: Vector3<f64>, size_m: Vector3<f64>, resolution_m: f64) -> Result<Self, CoreError> {
        if !(resolution_m.is_finite() && resolution_m > 0.0) {
            return Err(CoreError::InvalidConfig(ConfigError::new(
                "resolution_m",
                format!("must be > 0 m, got {resolution_m}"),
            )));
        }
        if !size_m.iter().all(|s| s.is_finite() && *s > 0.0) || !centre_m.iter().all(|c| c.is_finite()) {
            return Err(CoreError::InvalidConfig(ConfigError::new(
                "size_m",
                format!("must be positive and finite, got {size_m:?} at {centre_m:?}"),
            )));
        }
        let dims = [0, 1, 2].map(|k| (size_m[k] / resolution_m).round().max(1.0) as usize);
        let total = dims[0] as u128 * dims[1] as u128 * dims[2] as u128;
        if total > u32::MAX as u128 {
            return Err(CoreError::InvalidConfig(ConfigError::new(
                "size_m",
                format!("a grid of {dims:?} voxels is too large"),
            )));
        }
        let extent = Vector3::new(dims[0] as f64, dims[1] as f64, dims[2] as f64) * resolution_m;
        Ok(Self { min_m: centre_m - extent / 2.0, dims, resolution_m })
    }

    /// The paper's grid: 0.3 × 0.3 × 0.7 m at 2 mm, centred on `centre_m`.
    pub fn paper_default(centre_m: Vector3<f64>) -> Self {
        Self::centred(centre_m, Vector3::new(0.3, 0.3, 0.7), 0.002).expect("the default grid is valid")
    }

    /// Total number of voxels.
    pub fn voxel_count(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    /// Upper corner in metres.
    pub fn max_m(&self) -> Vector3<f64> {
        self.min_m + Vector3::new(self.dims[0] as f64, self.dims[1] as f64, self.dims[2] as f64) * self.resolution_m
    }

    /// Linear index of voxel (i, j, k); x varies fastest.
    #[inline]
    pub fn linear(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }

    /// Voxel (i, j, k) of a linear index.
    #[inline]
    pub fn unlinear(&self, idx: usize) -> [usize; 3] {
        let i = idx % self.dims[0];
        let jk = idx / self.dims[0];
        [i, jk % self.dims[1], jk / self.dims[1]]
    }

    /// Voxel containing a world point, or `None` outside the grid.
    #[inline]
    pub fn voxel_of(&self, p: &Vector3<f64>) -> Option<[usize; 3]> {
        let mut out = [0usize; 3];
        for k in 0..3 {
            // Tested before flooring (equivalent, as the bounds are integers) so that the cast's
            // truncation is the floor, without the libm call `floor` is on baseline x86-64.
            let g = (p[k] - self.min_m[k]) / self.resolution_m;
            if !(g >= 0.0 && g < self.dims[k] as f64) {
                return None;
            }
            out[k] = g as usize;
        }
        Some(out)
    }

    /// Centre of voxel (i, j, k) in metres.
    #[inline]
    pub fn centre_of(&self, v: [usize; 3]) -> Vector3<f64> {
        self.min_m + Vector3::new(v[0] as f64 + 0.5, v[1] as f64 + 0.5, v[2] as f64 + 0.5) * self.resolution_m
    }
}

/// An axis-aligned box of voxel indices `[lo, hi)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct VoxelBox {
    /// Inclusive lower voxel index.
    pub lo: [usize; 3],
    /// Exclusive upper voxel index.
    pub hi: [usize; 3],
}

impl VoxelBox {
    /// Voxel count along each axis.
    pub fn dims(&self) -> [usize; 3] {
        [0, 1, 2].map(|k| self.hi[k].saturating_sub(self.lo[k]))
    }

    /// Number of voxels inside.
    pub fn len(&self) -> usize {
        self.dims().iter().product()
    }

    /// True when the box holds no voxel.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// True when voxel `v` lies inside.
    #[inline]
    pub fn contains(&self, v: [usize; 3]) -> bool {
        (0..3).all(|k| v[k] >= self.lo[k] && v[k] < self.hi[k])
    }

    /// Index of `v` within the box (x fastest); `v` must be inside.
    #[inline]
    pub fn local_index(&self, v: [usize; 3]) -> usize {
        let d = self.dims();
        (v[0] - self.lo[0]) + d[0] * ((v[1] - self.lo[1]) + d[1] * (v[2] - self.lo[2]))
    }

    /// Iterates all voxels inside (x fastest).
    pub fn iter(&self) -> impl Iterator<Item = [usize; 3]> + '_ {
        (self.lo[2]..self.hi[2]).flat_map(move |k| {
            (self.lo[1]..self.hi[1]).flat_map(move |j| (self.lo[0]..self.hi[0]).map(move |i| [i, j, k]))
        })
    }
}

/// The region of interest: an axis-aligned cube around the expected target position.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Roi {
    /// Centre of the cube in metres.
    pub centre_m: Vector3<f64>,
    /// Edge length of the cube in metres (paper: 0.06).
    pub edge_m: f64,
}

impl Roi {
    /// True when the world point lies inside the cube.
    pub fn contains(&self, p: &Vector3<f64>) -> bool {
        (p - self.centre_m).iter().all(|d| d.abs() <= self.edge_m / 2.0)
    }

    /// Projects a point onto the cube (closest point inside it).
    pub fn clamp(&self, p: &Vector3<f64>) -> Vector3<f64> {
        let h = self.edge_m / 2.0;
        Vector3::from_fn(|k, _| p[k].clamp(self.centre_m[k] - h, self.centre_m[k] + h))
    }
}

/// Log-odds sensor model and clamping for occupancy and semantics.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FusionParams {
    /// P(occupied | hit). OctoMap default 0.7.
    pub prob_hit: f64,
    /// P(occupied | miss). OctoMap default 0.4.
    pub prob_miss: f64,
    /// Lower occupancy clamp. OctoMap default 0.1192.
    pub clamp_min: f64,
    /// Upper occupancy clamp. OctoMap default 0.971.
    pub clamp_max: f64,
    /// Probability that a voxel is background when a ray ends in it on a pixel outside every
    /// detection mask, or passes through it (free space is not a node).
    pub background_prob: f64,
    /// Semantic log-odds are clamped to ±this value (default logit(1 − 1e-6) ≈ 13.8).
    pub semantic_clamp_logodds: f64,
    /// Mark free space up to the maximum range along pixels with no depth return.
    pub free_space_on_no_return: bool,
}

impl Default for FusionParams {
    fn default() -> Self {
        Self {
            prob_hit: 0.7,
            prob_miss: 0.4,
            clamp_min: 0.1192,
            clamp_max: 0.971,
            background_prob: 0.7,
            semantic_clamp_logodds: 13.8155,
            free_space_on_no_return: true,
        }
    }
}

impl FusionParams {
    /// Checks that all probabilities are inside (0, 1) and on their side of ½; the error names
    /// the field.
    pub fn validate(&self) -> Result<(), CoreError> {
        let fields = [
            ("prob_hit", self.prob_hit, 0.5, 1.0),
            ("prob_miss", self.prob_miss, 0.0, 0.5),
            ("clamp_min", self.clamp_min, 0.0, 0.5),
            ("clamp_max", self.clamp_max, 0.5, 1.0),
            ("background_prob", self.background_prob, 0.0, 1.0),
        ];
        for (field, p, low, high) in fields {
            if !(p > low && p < high) {
                return Err(ConfigError::new(field, format!("must lie in ({low}, {high}), got {p}")).into());
            }
        }
        ConfigError::require_positive("semantic_clamp_logodds", self.semantic_clamp_logodds)?;
        Ok(())
    }
}

/// log(p / (1 − p)).
#[inline]
pub fn logit(p: f64) -> f64 {
    (p / (1.0 - p)).ln()
}

/// 1 / (1 + e^(−l)).
#[inline]
pub fn sigmoid(l: f64) -> f64 {
    1.0 / (1.0 + (-l).exp())
}

/// Fixed-point log-odds of a probability.
#[inline]
pub fn quantize_logodds(p: f64) -> i16 {
    (logit(p) * LOGODDS_SCALE).round().clamp(i16::MIN as f64, i16::MAX as f64) as i16
}

/// Semantic state of one ROI voxel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SemanticVoxel {
    /// Class c_s (`None`: background).
    pub class: Option<NodeClass>,
    /// Log-odds of p_s.
    pub logodds: f32,
}

/// Which map a grid holds: equal versions mean equal contents, so a result computed on one
/// (a utility evaluation, say) holds for the other.
///
/// Each grid (a new one, or a clone) gets its own `map` number, and every change to its
/// contents (each stage of fusing a frame) counts one `revision`, so `(map, revision)` names
/// them. The numbers come from a process-wide counter: they only tell maps apart within one
/// run and are never part of a result.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct MapVersion {
    /// The grid's number (fresh for every new grid and every clone).
    pub map: u64,
    /// Changes to its contents since.
    pub revision: u64,
}

/// A number no other grid of this process has ([`MapVersion::map`]).
fn fresh_map_number() -> u64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    static NEXT: AtomicU64 = AtomicU64::new(0);
    NEXT.fetch_add(1, Ordering::Relaxed)
}

/// The voxel grid: occupancy everywhere, semantics and ROI inside the ROI box.
pub struct VoxelGrid {
    spec: GridSpec,
    roi: Roi,
    roi_box: VoxelBox,
    params: FusionParams,
    occupancy: Vec<i16>,
    observed: Vec<u64>,
    semantic: Vec<SemanticVoxel>,
    /// p_s of each ROI-box voxel, refreshed after every fusion (the utility reads it), stored
    /// with a one-voxel border of 1.0 (certain background) so that any trilinear stencil that
    /// touches the ROI reads it without bounds checks.
    semantic_prob: Vec<f64>,
    /// Dimensions of the padded `semantic_prob` array.
    semantic_pad_dims: [usize; 3],
    /// Occupancy log-odds (fixed point) → probability.
    occupancy_lut: Vec<f64>,
    hit_q: i16,
    miss_q: i16,
    clamp_min_q: i16,
    clamp_max_q: i16,
    pub(crate) scratch: crate::fusion::FrameMarks,
    frames_fused: u64,
    /// See [`MapVersion`].
    version: MapVersion,
}

impl Clone for VoxelGrid {
    /// The same map (occupancy, observed bits, semantics), with fresh fusion scratch buffers.
    fn clone(&self) -> Self {
        Self {
            spec: self.spec,
            roi: self.roi,
            roi_box: self.roi_box,
            params: self.params,
            occupancy: self.occupancy.clone(),
            observed: self.observed.clone(),
            semantic: self.semantic.clone(),
            semantic_prob: self.semantic_prob.clone(),
            semantic_pad_dims: self.semantic_pad_dims,
            occupancy_lut: self.occupancy_lut.clone(),
            hit_q: self.hit_q,
            miss_q: self.miss_q,
            clamp_min_q: self.clamp_min_q,
            clamp_max_q: self.clamp_max_q,
            scratch: crate::fusion::FrameMarks::new(self.occupancy.len()),
            frames_fused: self.frames_fused,
            // The clone changes apart from the original from here on.
            version: MapVersion { map: fresh_map_number(), revision: 0 },
        }
    }
}

impl VoxelGrid {
    /// Whether a grid can be made around `roi` with `params`: the errors [`VoxelGrid::new`]
    /// would give, without allocating the grid.
    pub fn check(roi: &Roi, params: &FusionParams) -> Result<(), CoreError> {
        params.validate()?;
        if !(roi.edge_m.is_finite() && roi.edge_m > 0.0 && roi.centre_m.iter().all(|c| c.is_finite())) {
            return Err(CoreError::InvalidConfig(ConfigError::new("roi", format!("not usable: {roi:?}"))));
        }
        Ok(())
    }

    /// A grid initialised as in the paper: p_o = 0.5 everywhere, background outside the ROI,
    /// p_s = 0.5 inside it.
    pub fn new(spec: GridSpec, roi: Roi, params: FusionParams) -> Result<Self, CoreError> {
        Self::check(&roi, &params)?;
        let n = spec.voxel_count();
        let roi_box = roi_voxel_box(&spec, &roi);
        let semantic = vec![SemanticVoxel { class: None, logodds: 0.0 }; roi_box.len()];
        let occupancy_lut = (0..=u16::MAX).map(|bits| sigmoid(bits as i16 as f64 / LOGODDS_SCALE)).collect();
        Ok(Self {
            spec,
            roi,
            roi_box,
            params,
            occupancy: vec![0; n],
            observed: vec![0; n.div_ceil(64)],
            semantic_prob: padded_semantic(&roi_box),
            semantic_pad_dims: roi_box.dims().map(|d| d + 2),
            semantic,
            occupancy_lut,
            hit_q: quantize_logodds(params.prob_hit),
            miss_q: quantize_logodds(params.prob_miss),
            clamp_min_q: quantize_logodds(params.clamp_min),
            clamp_max_q: quantize_logodds(params.clamp_max),
            scratch: crate::fusion::FrameMarks::new(n),
            frames_fused: 0,
            version: MapVersion { map: fresh_map_number(), revision: 0 },
        })
    }

    /// The grid's geometry.
    pub fn spec(&self) -> &GridSpec {
        &self.spec
    }

    /// The region of interest.
    pub fn roi(&self) -> &Roi {
        &self.roi
    }

    /// Voxels whose centres lie inside the ROI cube.
    pub fn roi_box(&self) -> &VoxelBox {
        &self.roi_box
    }

    /// Fusion parameters.
    pub fn params(&self) -> &FusionParams {
        &self.params
    }

    /// Number of frames fused so far.
    pub fn frames_fused(&self) -> u64 {
        self.frames_fused
    }

    /// Which map this grid holds now (it changes with every fused frame).
    pub fn version(&self) -> MapVersion {
        self.version
    }

    /// Bytes held by the grid and its scratch buffers.
    pub fn resident_bytes(&self) -> usize {
        self.occupancy.len() * 2
            + self.observed.len() * 8
            + self.semantic.len() * std::mem::size_of::<SemanticVoxel>()
            + self.semantic_prob.len() * 8
            + self.occupancy_lut.len() * 8
            + self.scratch.bytes()
    }

    /// Occupancy probability p_o of voxel (i, j, k).
    #[inline]
    pub fn occupancy_prob(&self, v: [usize; 3]) -> f64 {
        self.occupancy_lut[self.occupancy[self.spec.linear(v[0], v[1], v[2])] as u16 as usize]
    }

    /// Occupancy probability of a linear index.
    #[inline]
    pub fn occupancy_prob_linear(&self, idx: usize) -> f64 {
        self.occupancy_lut[self.occupancy[idx] as u16 as usize]
    }

    /// True when the voxel has been updated by at least one measurement.
    #[inline]
    pub fn is_observed(&self, v: [usize; 3]) -> bool {
        let idx = self.spec.linear(v[0], v[1], v[2]);
        self.observed[idx / 64] >> (idx % 64) & 1 == 1
    }

    /// True when the voxel belongs to the ROI (the paper's ROI indicator channel).
    #[inline]
    pub fn is_roi(&self, v: [usize; 3]) -> bool {
        self.roi_box.contains(v)
    }

    /// Semantic class c_s and probability p_s of voxel (i, j, k).
    #[inline]
    pub fn semantic(&self, v: [usize; 3]) -> (Option<NodeClass>, f64) {
        if self.roi_box.contains(v) {
            let l = self.roi_box.local_index(v);
            (self.semantic[l].class, self.semantic_prob[self.padded_index(v)])
        } else {
            (None, 1.0)
        }
    }

    /// Index of ROI voxel `v` in the padded semantic array.
    #[inline]
    fn padded_index(&self, v: [usize; 3]) -> usize {
        let b = &self.roi_box;
        let d = self.semantic_pad_dims;
        (v[0] + 1 - b.lo[0]) + d[0] * ((v[1] + 1 - b.lo[1]) + d[1] * (v[2] + 1 - b.lo[2]))
    }

    /// The padded p_s array, its dimensions and the grid index of its first element (lo − 1).
    pub(crate) fn padded_semantic(&self) -> (&[f64], [usize; 3], [i64; 3]) {
        let lo = self.roi_box.lo.map(|v| v as i64 - 1);
        (&self.semantic_prob, self.semantic_pad_dims, lo)
    }

    /// Sets every voxel's occupancy to `p` (tests build maps with known free space with it).
    #[cfg(test)]
    pub(crate) fn fill_occupancy(&mut self, p: f64) {
        self.version.revision += 1;
        self.occupancy.fill(quantize_logodds(p));
    }

    /// Raw fixed-point occupancy log-odds (x fastest), for samplers that need speed.
    pub(crate) fn occupancy_raw(&self) -> &[i16] {
        &self.occupancy
    }

    /// Occupancy log-odds → probability table.
    pub(crate) fn occupancy_lut(&self) -> &[f64] {
        &self.occupancy_lut
    }

    /// Fraction (0–1) of ROI voxels observed at least once.
    pub fn roi_coverage(&self) -> f64 {
        if self.roi_box.is_empty() {
            return 0.0;
        }
        let seen = self.roi_box.iter().filter(|v| self.is_observed(*v)).count();
        seen as f64 / self.roi_box.len() as f64
    }

    /// Centres of voxels with p_o above `threshold` inside an axis-aligned box (metres).
    pub fn occupied_centres_in(&self, min_m: &Vector3<f64>, max_m: &Vector3<f64>, threshold: f64) -> Vec<Vector3<f64>> {
        let b = self.box_of(min_m, max_m);
        b.iter().filter(|v| self.occupancy_prob(*v) > threshold).map(|v| self.spec.centre_of(v)).collect()
    }

    /// Voxels whose centres lie in the world box `[min_m, max_m]`, clipped to the grid.
    pub fn box_of(&self, min_m: &Vector3<f64>, max_m: &Vector3<f64>) -> VoxelBox {
        centre_box(&self.spec, min_m, max_m)
    }

    /// Whether the segment from `from_m` to `to_m` crosses a voxel outside the ROI with
    /// p_o > `threshold` before it reaches the ROI: a line of sight into the ROI that a surface
    /// already in the map cuts off (voxels inside the ROI are what is to be seen, not occluders).
    pub fn blocked_before_roi(&self, from_m: &Vector3<f64>, to_m: &Vector3<f64>, threshold: f64) -> bool {
        let q = quantize_logodds(threshold.clamp(1e-6, 1.0 - 1e-6));
        let (mut blocked, mut in_roi) = (false, false);
        crate::fusion::traverse_segment(&self.spec, from_m, to_m, |idx, _| {
            in_roi = in_roi || self.roi_box.contains(self.spec.unlinear(idx));
            blocked = blocked || (!in_roi && self.occupancy[idx] > q);
        });
        blocked
    }

    /// Iterates (voxel, p_o, c_s) of every voxel with p_o > `threshold`.
    pub fn occupied_voxels(&self, threshold: f64) -> impl Iterator<Item = ([usize; 3], f64, Option<NodeClass>)> + '_ {
        let q = quantize_logodds(threshold.clamp(1e-6, 1.0 - 1e-6));
        self.occupancy.iter().enumerate().filter(move |(_, &l)| l > q).map(move |(idx, &l)| {
            let v = self.spec.unlinear(idx);
            (v, self.occupancy_lut[l as u16 as usize], self.semantic(v).0)
        })
    }

    /// Applies this frame's hit/miss marks to occupancy and the observed bits.
    pub(crate) fn apply_occupancy_marks(&mut self) {
        self.version.revision += 1;
        use rayon::prelude::*;
        const WORDS_PER_TASK: usize = 256;
        let (hit_q, miss_q, lo, hi) = (self.hit_q, self.miss_q, self.clamp_min_q, self.clamp_max_q);
        let marks = &self.scratch;
        self.occupancy
            .par_chunks_mut(64 * WORDS_PER_TASK)
            .zip(self.observed.par_chunks_mut(WORDS_PER_TASK))
            .enumerate()
            .for_each(|(task, (occ, obs))| {
                for (w, obs_word) in obs.iter_mut().enumerate() {
                    let word = task * WORDS_PER_TASK + w;
                    let hits = marks.hit_word(word);
                    let misses = marks.miss_word(word) & !hits;
                    let any = hits | misses;
                    if any == 0 {
                        continue;
                    }
                    *obs_word |= any;
                    if hits == 0 && misses == u64::MAX {
                        // A word of misses only (free space, the common case): one vectorised
                        // pass over its 64 cells instead of 64 bit lookups.
                        if let Some(cells) = occ.get_mut(w * 64..w * 64 + 64) {
                            for cell in cells {
                                *cell = cell.saturating_add(miss_q).clamp(lo, hi);
                            }
                            continue;
                        }
                    }
                    let mut bits = any;
                    while bits != 0 {
                        let b = bits.trailing_zeros() as usize;
                        bits &= bits - 1;
                        let delta = if hits >> b & 1 == 1 { hit_q } else { miss_q };
                        if let Some(cell) = occ.get_mut(w * 64 + b) {
                            *cell = cell.saturating_add(delta).clamp(lo, hi);
                        }
                    }
                }
            });
    }

    /// Applies one frame's semantic measurements to the ROI voxels.
    ///
    /// `measurement(v)` gives the measured (class, probability of that class) of ROI voxel `v`,
    /// or `None` when the frame did not observe it. The rule (paper §IV-B): when the measured
    /// class equals c_s, p_s gets a clamped log-odds update with the measured probability; when
    /// it differs, the measured class replaces c_s only if its probability is strictly greater
    /// than the current p_s (a tie keeps the current label).
    pub(crate) fn apply_semantic(
        &mut self,
        mut measurement: impl FnMut([usize; 3]) -> Option<(Option<NodeClass>, f64)>,
    ) {
        self.version.revision += 1;
        let clamp = self.params.semantic_clamp_logodds;
        let b = self.roi_box;
        for v in b.iter() {
            let Some((class, prob)) = measurement(v) else { continue };
            let l = b.local_index(v);
            let pl = self.padded_index(v);
            let cell = &mut self.semantic[l];
            let prob = prob.clamp(1e-6, 1.0 - 1e-6);
            if class == cell.class {
                cell.logodds = (cell.logodds as f64 + logit(prob)).clamp(-clamp, clamp) as f32;
            } else if prob > self.semantic_prob[pl] {
                cell.class = class;
                cell.logodds = logit(prob).clamp(-clamp, clamp) as f32;
            }
            self.semantic_prob[pl] = sigmoid(cell.logodds as f64);
        }
        self.frames_fused += 1;
    }
}

/// The initial padded p_s array: 0.5 inside the ROI box, 1.0 on its one-voxel border.
fn padded_semantic(b: &VoxelBox) -> Vec<f64> {
    let d = b.dims().map(|d| d + 2);
    let mut out = vec![1.0; d[0] * d[1] * d[2]];
    for k in 1..d[2] - 1 {
        for j in 1..d[1] - 1 {
            for i in 1..d[0] - 1 {
                out[i + d[0] * (j + d[1] * k)] = 0.5;
            }
        }
    }
    out
}

/// Voxels whose centres lie inside the ROI cube.
fn roi_voxel_box(spec: &GridSpec, roi: &Roi) -> VoxelBox {
    let h = Vector3::repeat(roi.edge_m / 2.0);
    centre_box(spec, &(roi.centre_m - h), &(roi.centre_m + h))
}

/// Voxels whose centres lie in `[min_m, max_m]`, clipped to the grid.
fn centre_box(spec: &GridSpec, min_m: &Vector3<f64>, max_m: &Vector3<f64>) -> VoxelBox {
    let mut lo = [0usize; 3];
    let mut hi = [0usize; 3];
    for k in 0..3 {
        // Centre of voxel i is min + (i + 0.5) res; it lies in [a, b] for i in [ceil(a'-0.5), floor(b'-0.5)].
        let a = ((min_m[k] - spec.min_m[k]) / spec.resolution_m - 0.5 - 1e-9).ceil();
        let b = ((max_m[k] - spec.min_m[k]) / spec.resolution_m - 0.5 + 1e-9).floor() + 1.0;
        lo[k] = a.clamp(0.0, spec.dims[k] as f64) as usize;
        hi[k] = b.clamp(0.0, spec.dims[k] as f64) as usize;
        hi[k] = hi[k].max(lo[k]);
    }
    VoxelBox { lo, hi }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small_grid() -> VoxelGrid {
        let spec = GridSpec::centred(Vector3::zeros(), Vector3::new(0.1, 0.1, 0.1), 0.002).unwrap();
        VoxelGrid::new(spec, Roi { centre_m: Vector3::zeros(), edge_m: 0.06 }, FusionParams::default()).unwrap()
    }

    #[test]
    fn a_line_of_sight_is_blocked_only_by_occupied_voxels_before_the_roi() {
        let mut g = small_grid();
        let (from, to) = (Vector3::new(-0.049, 0.001, 0.001), Vector3::new(0.001, 0.001, 0.001));
        assert!(!g.blocked_before_roi(&from, &to, 0.5), "unknown space (p_o = 0.5) does not block");
        // An occupied voxel inside the ROI, on the line: still clear.
        let inside = g.spec.linear(20, 25, 25);
        g.occupancy[inside] = quantize_logodds(0.9);
        assert!(!g.blocked_before_roi(&from, &to, 0.5));
        // One in front of the ROI, on the line: blocked; off the line: clear.
        let front = g.spec.voxel_of(&Vector3::new(-0.04, 0.001, 0.001)).unwrap();
        let beside = g.spec.voxel_of(&Vector3::new(-0.04, 0.02, 0.001)).unwrap();
        g.occupancy[g.spec.linear(beside[0], beside[1], beside[2])] = quantize_logodds(0.9);
        assert!(!g.blocked_before_roi(&from, &to, 0.5));
        g.occupancy[g.spec.linear(front[0], front[1], front[2])] = quantize_logodds(0.9);
        assert!(g.blocked_before_roi(&from, &to, 0.5));
        assert!(!g.blocked_before_roi(&from, &to, 0.95), "below the threshold it does not count");
    }

    #[test]
    fn initial_state_matches_the_paper() {
        let g = small_grid();
        assert_eq!(g.roi_box().dims(), [30, 30, 30], "6 cm ROI at 2 mm is 30 voxels a side");
        assert_eq!(g.occupancy_prob([0, 0, 0]), 0.5);
        assert_eq!(g.semantic([0, 0, 0]), (None, 1.0));
        assert_eq!(g.semantic([25, 25, 25]), (None, 0.5));
        assert!(g.is_roi([25, 25, 25]) && !g.is_roi([0, 0, 0]));
        assert_eq!(g.roi_coverage(), 0.0);
    }

    #[test]
    fn default_grid_fits_in_64_mb_after_a_full_frame() {
        let scene = crate::synthetic::SyntheticScene::cluttered_roi();
        let mut g = scene.paper_grid();
        assert_eq!(g.spec().dims, [150, 150, 350]);
        let camera = crate::camera::CameraIntrinsics::realsense_l515();
        let view = scene.arc_views(1, 0.0)[0];
        let depth = scene.render_depth(&camera, &view);
        crate::fusion::fuse_depth(&mut g, &camera, &view.pose(), &depth, None).unwrap();
        assert!(g.resident_bytes() <= 64_000_000, "{} bytes", g.resident_bytes());
    }

    #[test]
    fn semantic_rule_keeps_the_more_probable_label() {
        let mut g = small_grid();
        let v = [25, 25, 25];
        g.apply_semantic(|x| (x == v).then_some((Some(NodeClass::Fruit), 0.9)));
        assert_eq!(g.semantic(v).0, Some(NodeClass::Fruit));
        assert!((g.semantic(v).1 - 0.9).abs() < 1e-6);
        // A weaker contradicting label loses; a matching one reinforces.
        g.apply_semantic(|x| (x == v).then_some((Some(NodeClass::Leaf), 0.8)));
        assert_eq!(g.semantic(v).0, Some(NodeClass::Fruit));
        g.apply_semantic(|x| (x == v).then_some((Some(NodeClass::Fruit), 0.9)));
        assert!(g.semantic(v).1 > 0.98);
        // Probabilities never leave (0, 1).
        for _ in 0..100 {
            g.apply_semantic(|x| (x == v).then_some((Some(NodeClass::Fruit), 0.999)));
        }
        let p = g.semantic(v).1;
        assert!(p > 0.0 && p < 1.0, "p_s = {p}");
    }
}
