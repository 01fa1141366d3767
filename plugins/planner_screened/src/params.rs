//! ScreenedNBV's parameters, as trial files write them under `"planner": {"screened": {…}}`.

use serde::{Deserialize, Serialize};

use nbv_core::utility::GainMeasure;
use nbv_sim::ConfigError;

/// ScreenedNBV's parameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScreenedParams {
    /// M: candidates drawn and screened per view (free: no utility call).
    pub candidates: usize,
    /// K: candidates checked by a value-only utility call per view.
    pub probes: usize,
    /// r: sampling radius around the current p_c and p_t, metres (SamplingNBV: 0.1).
    pub radius_m: f64,
    /// θ_min: least angle between the camera displacements of two probes, degrees.
    pub min_probe_angle_deg: f64,
    /// λ: weight of the camera's travel in the final choice, 1/m (0: gain alone).
    pub travel_weight_per_m: f64,
    /// Keep the current view when its own I_s (known from the gradient call) beats every probe.
    pub stay_when_best: bool,
    /// Make GradientNBV's own step (α = 0.065 on the mean gain per ROI ray, capped at r) the
    /// first probe, so the value check chooses between the gradient's short step and the best
    /// screened candidate in another direction.
    pub gradient_probe: bool,
    /// Rank candidates by a quadratic model g·δ − ½ (‖g‖ / L) ‖δ‖² instead of the first-order
    /// g·δ, with the trust length L (metres) learned during the trial from where the quadratic
    /// through each past probe's gains peaked.
    pub curvature_model: bool,
    /// Shorten the chosen probe's step to where the quadratic through I_s(ξ₀), the gradient's
    /// slope along the step and the probe's I_s peaks, when that lies inside the step (at most
    /// halving it): a line search on the numbers the three calls already gave.
    pub line_search: bool,
    /// Rank candidates whose line of sight from p_c to p_t is cut off before the ROI by a voxel
    /// the map holds occupied (p_o > ½) after every clear one: one ray per candidate through
    /// the map, no utility call.
    pub occlusion_screen: bool,
    /// Add to each candidate's prediction the change of I_s(ξ₀) with the solid angle the ROI
    /// fills, I_s(ξ₀) ((r₀ / r_i)² − 1), r the camera's distance to the current target p_t.
    pub range_model: bool,
    /// Rank candidates by the predicted slope g·δ / ‖δ‖ (bits per metre of ξ) instead of the
    /// predicted gain g·δ: the gradient says which way, not how far.
    pub rank_by_slope: bool,
    /// What the gradient, the probes and the stay rule evaluate: the voxel gain G (the default;
    /// `voxel_gain_chord` for G with chord visits) or the paper's ray sum I_s.
    pub objective: GainMeasure,
}

impl Default for ScreenedParams {
    fn default() -> Self {
        Self {
            candidates: 16,
            probes: 2,
            radius_m: nbv_sim::planner::PAPER_CANDIDATE_RADIUS_M,
            min_probe_angle_deg: 60.0,
            travel_weight_per_m: 0.0,
            stay_when_best: false,
            gradient_probe: false,
            curvature_model: false,
            line_search: false,
            occlusion_screen: false,
            range_model: false,
            rank_by_slope: false,
            objective: GainMeasure::VoxelGain,
        }
    }
}

impl ScreenedParams {
    /// Checks every value; the error names the field's path inside the parameters.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.probes == 0 || self.probes > self.candidates {
            return Err(ConfigError::new(
                "probes",
                format!("must lie in 1..=candidates ({}), got {}", self.candidates, self.probes),
            ));
        }
        ConfigError::require_positive("radius_m", self.radius_m)?;
        if !(0.0..=180.0).contains(&self.min_probe_angle_deg) {
            return Err(ConfigError::new(
                "min_probe_angle_deg",
                format!("must lie in [0, 180], got {}", self.min_probe_angle_deg),
            ));
        }
        ConfigError::require_non_negative("travel_weight_per_m", self.travel_weight_per_m)
    }
}
