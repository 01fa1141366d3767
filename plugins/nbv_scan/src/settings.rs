//! The scan's settings: its phases, region, view budget and probe geometry, with their checks.

use bevy::prelude::*;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use nbv_core::scan::ScanRegion;
use nbv_core::utility::GainMeasure;
use nbv_sim::scene::TARGET_HEIGHT_BAND_M;
use nbv_sim::SimError;

/// A node counts as localised within this distance of the truth, with its class (as in trials).
pub const DETECTION_RADIUS_M: f64 = 0.02;

/// Bounds of the internode length that [`nbv_core::scan::stem_gaps`] estimates from the tracks,
/// metres: tomato internodes are some 5–10 cm long; one wrong track must not make it absurd.
pub const STEM_SPACING_BOUNDS_M: (f64, f64) = (0.04, 0.12);

/// The poses a scan tries when it asks whether the arm can view a node at all
/// ([`nbv_core::scan::viewing_probes`]): from a visit's start distance and the sweep's (metres),
/// straight and turned by up to the 40° a visit's views turn about the vertical, level and
/// 20° up or down.
pub const VIEW_PROBE_STANDOFFS_M: [f64; 2] = [0.35, 0.45];
/// See [`VIEW_PROBE_STANDOFFS_M`], degrees.
pub const VIEW_PROBE_YAWS_DEG: [f64; 5] = [0.0, 20.0, -20.0, 40.0, -40.0];
/// See [`VIEW_PROBE_STANDOFFS_M`], degrees.
pub const VIEW_PROBE_PITCHES_DEG: [f64; 3] = [0.0, 20.0, -20.0];

/// The default [`ScanSettings::local_camera_half_m`], metres.
pub const DEFAULT_LOCAL_CAMERA_HALF_M: [f64; 3] = [0.20, 0.30, 0.15];

/// How the global phase chooses its views.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", deny_unknown_fields)]
pub enum GlobalPhase {
    /// A fixed boustrophedon sweep of the region's face ([`nbv_core::scan::sweep_views`]).
    #[default]
    Sweep,
    /// Next-best views on the coarse map of the region: view 0 is the sweep's first, and each
    /// next one the reachable candidate of greatest voxel gain G over the whole region
    /// (value-only calls, one per candidate, counted as the scan's utility calls).
    NextBestView {
        /// Lattice points on the stem's plane the candidates look at
        /// ([`nbv_core::scan::global_candidates`]).
        targets: usize,
        /// The candidates' turn about the vertical through their point, ± degrees (0: straight
        /// views only).
        yaw_deg: f64,
        /// The utility is scored with one ray per `stride × stride` pixel block: ranking views
        /// of a 0.6 m region needs far fewer rays than a 6 cm ROI's fine gradient.
        stride: u32,
        /// What ranks the candidates: the voxel gain G, or the paper's ray sum I_s.
        measure: GainMeasure,
    },
}

impl GlobalPhase {
    /// Global next-best views with the defaults, ranked by `measure`: 12 lattice points, each
    /// seen straight and turned by ±30° (36 candidates), scored with one ray per 16 × 16 pixels
    /// (2040 rays of the L515's 960 × 540, a ray per 1.4 cm at the stem: the coarse map's voxels
    /// are 6 mm).
    pub const fn next_best_view(measure: GainMeasure) -> Self {
        GlobalPhase::NextBestView { targets: 12, yaw_deg: 30.0, stride: 16, measure }
    }
}

/// How a scan runs (`nbv scan`'s options; the budget and the rest are the trial's).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScanSettings {
    /// Views of the global phase; view 0 is the sweep's first.
    pub sweep_views: usize,
    /// How the global phase chooses its views after view 0 (and the views left once nothing is
    /// left to visit).
    pub global: GlobalPhase,
    /// Distance of the sweep's cameras in front of the stem, metres.
    pub sweep_standoff_m: f64,
    /// Half-width of the mapped region around the stem along x and y, metres.
    pub region_half_width_m: f64,
    /// Lowest and highest point of the mapped region, metres above the floor (default the
    /// trials' target band [`TARGET_HEIGHT_BAND_M`], which the experiments' tables use).
    pub region_height_m: [f64; 2],
    /// Views a planner plans for each node after the view that brings the camera to it
    /// (0: no local phase, the sweep alone).
    pub local_views: usize,
    /// A node's local phase ends early once its track's σ is at or below this, metres (default a
    /// quarter of the 2 cm detection radius: the track then lies within 2 cm of its mean with
    /// near certainty, so more views of it cannot make it count more).
    pub local_sigma_m: f64,
    /// Voxel edge of the coarse map of the whole region that the global phase fuses, metres.
    pub global_resolution_m: f64,
    /// Half-extents of a node's camera region V^C around its start view, metres. The default is
    /// the trial's ([`nbv_sim::planner::CAMERA_REGION_HALF_M`]) widened in y to the mapped
    /// region's half-width: a node the sweep missed is hidden from the front, and the trial's
    /// ±0.10 m turn the camera at most 16° around it (±0.30 m: 40°). Measured on experiment
    /// seeds 5 and 6 (16 scans, not the reported seeds 0 and 1): +3.0 ± 1.9 points of the
    /// nodes found against the trial's region; ±0.40 m in y and ±0.20 m in z gave +0.6 ± 0.6
    /// more.
    pub local_camera_half_m: [f64; 3],
    /// Once every track is visited, visit the stem's gaps: where the tracked nodes' spacing says
    /// an untracked node should be ([`nbv_core::scan::stem_gaps`]).
    pub stem_gaps: bool,
}

impl Default for ScanSettings {
    fn default() -> Self {
        Self {
            sweep_views: 8,
            global: GlobalPhase::Sweep,
            sweep_standoff_m: 0.45,
            region_half_width_m: 0.3,
            region_height_m: [TARGET_HEIGHT_BAND_M.0, TARGET_HEIGHT_BAND_M.1],
            local_views: 3,
            local_sigma_m: DETECTION_RADIUS_M / 4.0,
            global_resolution_m: 0.006,
            stem_gaps: true,
            local_camera_half_m: DEFAULT_LOCAL_CAMERA_HALF_M,
        }
    }
}

impl ScanSettings {
    /// Checks every value; the error names the field.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |field: &str, problem: &str| Err(nbv_sim::ConfigError::new(format!("scan.{field}"), problem).into());
        if self.sweep_views == 0 {
            return bad("sweep_views", "must be at least 1 (view 0 is the sweep's first)");
        }
        let positive = |x: f64| x > 0.0 && x.is_finite();
        if !positive(self.sweep_standoff_m) {
            return bad("sweep_standoff_m", "must be a positive finite distance");
        }
        if !positive(self.region_half_width_m) {
            return bad("region_half_width_m", "must be a positive finite distance");
        }
        let [low_m, high_m] = self.region_height_m;
        if !(low_m >= 0.0 && low_m < high_m && high_m.is_finite()) {
            return bad("region_height_m", "must be two finite heights, 0 ≤ low < high");
        }
        if !(self.local_sigma_m >= 0.0 && self.local_sigma_m.is_finite()) {
            return bad("local_sigma_m", "must be a finite distance ≥ 0");
        }
        if !positive(self.global_resolution_m) {
            return bad("global_resolution_m", "must be a positive finite distance");
        }
        if !self.local_camera_half_m.iter().all(|h| *h >= 0.0 && h.is_finite()) {
            return bad("local_camera_half_m", "every half-extent must be a finite distance ≥ 0");
        }
        if let GlobalPhase::NextBestView { targets, yaw_deg, stride, .. } = self.global {
            if targets == 0 {
                return bad("global.targets", "must be at least 1");
            }
            if !(0.0..90.0).contains(&yaw_deg) {
                return bad("global.yaw_deg", "must lie in [0, 90)");
            }
            if stride == 0 {
                return bad("global.stride", "must be at least 1");
            }
        }
        Ok(())
    }
}

/// The mapped region around a stem whose base is at `base_m`, `half_width_m` either side of it
/// along x and y, between the heights `height_m` (metres above the floor).
pub fn scan_region(base_m: &Vector3<f64>, half_width_m: f64, height_m: [f64; 2]) -> ScanRegion {
    ScanRegion {
        min_m: Vector3::new(base_m.x - half_width_m, base_m.y - half_width_m, height_m[0]),
        max_m: Vector3::new(base_m.x + half_width_m, base_m.y + half_width_m, height_m[1]),
    }
}
