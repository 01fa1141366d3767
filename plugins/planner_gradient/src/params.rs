//! GradientNBV's parameters, as trial files write them under `"planner": {"gradient": {…}}`.

use serde::{Deserialize, Serialize};

use nbv_core::utility::GainMeasure;
use nbv_sim::ConfigError;

/// How GradientNBV turns the gradient into a step. Its kinds, without their settings, are
/// [`OptimizerKind`] (`--gradient-optimizer`), derived from it so the names cannot part.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, strum::EnumDiscriminants)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
#[strum_discriminants(name(OptimizerKind), derive(strum::IntoStaticStr))]
#[strum_discriminants(strum(serialize_all = "snake_case"))]
#[cfg_attr(feature = "clap", strum_discriminants(derive(clap::ValueEnum)))]
pub enum Optimizer {
    /// The paper's plain ascent on the mean gain per ROI ray, ξ ← ξ + α ∂f/∂ξ (α in m² per bit).
    Ascent {
        /// α (paper: 0.065).
        step_size: f64,
    },
    /// Adam on −log(mean gain), as the authors' code (its learning rate: 0.03).
    Adam {
        /// Learning rate (authors' code: 0.03).
        learning_rate: f64,
        /// First-moment decay.
        beta1: f64,
        /// Second-moment decay.
        beta2: f64,
    },
}

/// GradientNBV's parameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GradientParams {
    /// The optimiser.
    pub optimizer: Optimizer,
    /// Largest move of p_c, and of p_t, in one view, metres.
    pub max_step_m: f64,
    /// Halve the ascent's step size whenever the camera's step turns back; `false` keeps the
    /// paper's fixed α.
    pub settle: bool,
    /// What the ascent climbs: the paper's ray sum I_s, or the voxel gain G.
    pub objective: GainMeasure,
    /// Put the p_s = 0.5 prior also on unobserved voxels up to this far around the ROI, metres
    /// (the authors' released code: ±25 voxels, 0.05 m at the paper's 2 mm; 0: the ROI alone,
    /// as the paper writes),
    /// so a wholly hidden ROI still leaves a gradient towards the unknown space around it.
    pub prior_margin_m: f64,
}

impl Default for GradientParams {
    fn default() -> Self {
        Self {
            optimizer: Optimizer::Ascent { step_size: nbv_sim::planner::PAPER_STEP_SIZE },
            max_step_m: 0.15,
            settle: true,
            objective: GainMeasure::RaySum,
            prior_margin_m: 0.0,
        }
    }
}

impl GradientParams {
    /// Adam with the authors' learning rate.
    pub fn adam() -> Self {
        Self { optimizer: Optimizer::Adam { learning_rate: 0.03, beta1: 0.9, beta2: 0.999 }, ..Self::default() }
    }

    /// Checks every value; the error names the field's path inside the parameters.
    pub fn validate(&self) -> Result<(), ConfigError> {
        ConfigError::require_positive("max_step_m", self.max_step_m)?;
        ConfigError::require_non_negative("prior_margin_m", self.prior_margin_m)?;
        match self.optimizer {
            Optimizer::Ascent { step_size } => ConfigError::require_positive("optimizer.step_size", step_size),
            Optimizer::Adam { learning_rate, beta1, beta2 } => {
                ConfigError::require_positive("optimizer.learning_rate", learning_rate)?;
                for (name, b) in [("beta1", beta1), ("beta2", beta2)] {
                    if !(0.0..1.0).contains(&b) {
                        return Err(ConfigError::new(
                            format!("optimizer.{name}"),
                            format!("must lie in [0, 1), got {b}"),
                        ));
                    }
                }
                Ok(())
            }
        }
    }
}
