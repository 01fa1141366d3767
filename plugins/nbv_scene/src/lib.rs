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
pub mod region;
pub mod scene;
pub mod sensor;

use thiserror::Error;

pub use nbv_core::ConfigError;

impl From<ConfigError> for SimError {
    fn from(e: ConfigError) -> Self {
        Self::InvalidConfig(e)
    }
}

/// Errors of the scene, its configuration and the simulation.
#[derive(Debug, Error)]
pub enum SimError {
    /// A configuration value is invalid. The message names the field and its problem, so the
    /// `ConfigError` is not also the error's `source()` (a chain would print it twice).
    #[error("invalid configuration: {0}")]
    InvalidConfig(ConfigError),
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
