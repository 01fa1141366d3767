//! SamplingNBV's parameters, as trial files write them under `"planner": {"sampling": {…}}`.

use serde::{Deserialize, Serialize};

use nbv_core::utility::GainMeasure;

/// SamplingNBV's parameters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SamplingParams {
    /// What ranks the candidates: the paper's ray sum I_s (the default) or the voxel gain G.
    pub objective: GainMeasure,
}
