//! GradientNBV's command-line flags: shorthands for some of its [`GradientParams`], kept because
//! the paper's experiments are written with them (`--gradient-optimizer adam`, `--step-size`).
//! The registry gives them to `nbv run` ([`nbv_sim::registry::Planner::flags`]).

use crate::{GradientParams, Optimizer, OptimizerKind};

/// GradientNBV's flags, for a command line to flatten in.
#[derive(clap::Args, Debug, Clone, Copy, PartialEq)]
pub struct GradientFlags {
    /// GradientNBV's optimiser: plain ascent (paper, α = --step-size) or Adam on −log(mean gain)
    /// with learning rate 0.03 (authors' code).
    #[arg(long, value_enum, default_value = "ascent")]
    pub gradient_optimizer: OptimizerKind,
    /// GradientNBV's step size α in m² (ascent on the mean gain per ROI ray; paper: 0.065).
    #[arg(long, default_value_t = nbv_sim::planner::PAPER_STEP_SIZE, value_parser = parse_positive, allow_hyphen_values = true)]
    pub step_size: f64,
    /// Keep GradientNBV's α fixed (the paper's rule) instead of halving it each time the
    /// camera's step turns back.
    #[arg(long)]
    pub fixed_step: bool,
}

impl GradientFlags {
    /// The parameters these flags stand for (the others at their defaults).
    pub fn params(&self) -> GradientParams {
        match self.gradient_optimizer {
            OptimizerKind::Ascent => GradientParams {
                optimizer: Optimizer::Ascent { step_size: self.step_size },
                settle: !self.fixed_step,
                ..Default::default()
            },
            OptimizerKind::Adam => GradientParams::adam(),
        }
    }
}

fn parse_positive(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("{s:?} is not a number"))?;
    nbv_sim::ConfigError::require_positive("step_size", v).map_err(|e| e.problem)?;
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        flags: GradientFlags,
    }

    #[test]
    fn no_flags_are_the_default_parameters_and_adam_its_published_settings() {
        assert_eq!(Cli::parse_from(["x"]).flags.params(), GradientParams::default());
        assert_eq!(Cli::parse_from(["x", "--gradient-optimizer", "adam"]).flags.params(), GradientParams::adam());
        let fixed = Cli::parse_from(["x", "--step-size", "0.1", "--fixed-step"]).flags.params();
        assert_eq!(fixed.optimizer, Optimizer::Ascent { step_size: 0.1 });
        assert!(!fixed.settle);
        assert!(Cli::try_parse_from(["x", "--step-size", "-1"]).is_err());
    }

    #[test]
    fn the_flags_kinds_are_the_trial_files_kinds() {
        use clap::ValueEnum;
        for optimizer in [GradientParams::default().optimizer, GradientParams::adam().optimizer] {
            let kind = OptimizerKind::from(optimizer);
            let tag = serde_json::to_value(optimizer).unwrap()["kind"].clone();
            assert_eq!(tag, <&str>::from(kind), "{optimizer:?}");
            assert_eq!(kind.to_possible_value().unwrap().get_name(), <&str>::from(kind));
        }
        assert_eq!(OptimizerKind::value_variants().len(), 2, "one kind per optimiser");
    }
}
