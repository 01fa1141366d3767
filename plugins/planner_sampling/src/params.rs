//! SamplingNBV's parameters, as trial files write them under `"planner": {"sampling": {…}}`.

use serde::{Deserialize, Serialize};

use nbv_core::utility::GainMeasure;
use nbv_sim::ConfigError;

/// SamplingNBV's parameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SamplingParams {
    /// What ranks the candidates: the paper's ray sum I_s (the default) or the voxel gain G.
    pub objective: GainMeasure,
    /// Local candidates drawn and evaluated per view, so also the utility calls per view (the
    /// paper's N_c = 10). Fewer puts SamplingNBV on another planner's call budget.
    pub candidates: usize,
}

impl Default for SamplingParams {
    fn default() -> Self {
        Self { objective: GainMeasure::default(), candidates: super::CANDIDATES }
    }
}

impl SamplingParams {
    /// Checks the parameters, naming the field at fault.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.candidates == 0 {
            return Err(ConfigError::new("candidates", "must be at least 1, got 0"));
        }
        Ok(())
    }
}
