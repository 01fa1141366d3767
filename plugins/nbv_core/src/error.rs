//! The core crate's error type.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Errors returned by the core library (serialisable, as a scan's report keeps the motion
/// failures that end its visits).
#[derive(Debug, Error, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CoreError {
    /// A configuration value is out of its valid range. The message names the field and its
    /// problem, so the `ConfigError` is not also the error's `source()` (a chain would print it
    /// twice).
    #[error("invalid configuration: {0}")]
    InvalidConfig(ConfigError),
    /// An input buffer or pose is malformed.
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// A viewpoint is NaN, degenerate or outside its constraints.
    #[error("invalid viewpoint: {0}")]
    InvalidViewpoint(String),
}

/// A configuration value that fails its check, named by its field path in the trial
/// configuration (`robot.speed_fraction`, `planner.screened.probes`); a library's own check
/// names the field within its struct (`near_m`), and the caller nests it (`utility.near_m`).
#[derive(Clone, Debug, PartialEq, Eq, Error, Serialize, Deserialize)]
#[error("{field}: {problem}")]
pub struct ConfigError {
    /// The field's path, dot-separated, as in the configuration file.
    pub field: String,
    /// What is wrong with its value.
    pub problem: String,
}

impl ConfigError {
    /// `field` fails with `problem`.
    pub fn new(field: impl Into<String>, problem: impl Into<String>) -> Self {
        Self { field: field.into(), problem: problem.into() }
    }

    /// The same error, its field nested inside `parent` (`probes` → `planner.screened.probes`).
    pub fn within(self, parent: &str) -> Self {
        Self { field: format!("{parent}.{}", self.field), problem: self.problem }
    }

    /// `Ok` when `x` is a positive finite number, else the error naming `field`.
    pub fn require_positive(field: &str, x: f64) -> Result<(), Self> {
        if x.is_finite() && x > 0.0 {
            Ok(())
        } else {
            Err(Self::new(field, format!("must be a positive finite number, got {x}")))
        }
    }

    /// `Ok` when the length `x_m` is finite and above `low_m`, the value of field `low_field`,
    /// else the error naming `field` (a range's far end: `max_depth_m` above `min_depth_m`).
    pub fn require_above_m(field: &str, x_m: f64, low_field: &str, low_m: f64) -> Result<(), Self> {
        if x_m.is_finite() && x_m > low_m {
            Ok(())
        } else {
            Err(Self::new(field, format!("must be finite and above {low_field} ({low_m} m), got {x_m} m")))
        }
    }

    /// `Ok` when `x` is a finite number ≥ 0, else the error naming `field`.
    pub fn require_non_negative(field: &str, x: f64) -> Result<(), Self> {
        if x.is_finite() && x >= 0.0 {
            Ok(())
        } else {
            Err(Self::new(field, format!("must be a finite number ≥ 0, got {x}")))
        }
    }
}

impl From<ConfigError> for CoreError {
    fn from(e: ConfigError) -> Self {
        Self::InvalidConfig(e)
    }
}
