//! # nbv_scene
//!
//! The simulated world in pure Rust (no Bevy): tomato plants grown from presets or loaded from
//! mesh files ([`plant`], [`plant_file`]), the occlusion experiment's props and the trial's
//! ground truth ([`scene`]), a ray-castable BVH and a depth-buffer rasteriser ([`raycast`],
//! [`raster`]), the RGB-D sensor ([`sensor`]), the node detector ([`detector`]) and the typed
//! trial configuration ([`config`], [`planner_spec`]). The `nbv_sim` crate runs them as Bevy
//! systems.

pub mod config;
pub mod detector;
pub mod planner_spec;
pub mod plant;
pub mod plant_file;
pub mod raster;
pub mod raycast;
pub mod scene;
pub mod sensor;

use thiserror::Error;

/// A configuration value that fails its check, named by its field path in the trial
/// configuration (`robot.speed_fraction`, `planner.screened.probes`).
#[derive(Clone, Debug, PartialEq, Eq, Error)]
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

    /// `Ok` when `x` is a finite number ≥ 0, else the error naming `field`.
    pub fn require_non_negative(field: &str, x: f64) -> Result<(), Self> {
        if x.is_finite() && x >= 0.0 {
            Ok(())
        } else {
            Err(Self::new(field, format!("must be a finite number ≥ 0, got {x}")))
        }
    }
}

/// Errors of the scene, its configuration and the simulation.
#[derive(Debug, Error)]
pub enum SimError {
    /// A configuration value is invalid.
    #[error("invalid configuration: {0}")]
    InvalidConfig(#[from] ConfigError),
    /// An unknown plant preset was requested.
    #[error("unknown plant preset {0}")]
    UnknownPreset(String),
    /// The requested target node does not exist.
    #[error("invalid target node: {0}")]
    InvalidTarget(String),
    /// A plant file cannot be used.
    #[error(transparent)]
    PlantFile(#[from] plant_file::PlantFileError),
    /// Scene geometry could not be built.
    #[error("scene geometry: {0}")]
    Geometry(String),
    /// A core computation failed.
    #[error(transparent)]
    Core(#[from] nbv_core::CoreError),
}
