//! The core crate's error type.

use thiserror::Error;

/// Errors returned by the core library.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum CoreError {
    /// A configuration value is out of its valid range.
    #[error("invalid configuration: {0}")]
    InvalidConfig(String),
    /// An input buffer or pose is malformed.
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// A viewpoint is NaN, degenerate or outside its constraints.
    #[error("invalid viewpoint: {0}")]
    InvalidViewpoint(String),
}
