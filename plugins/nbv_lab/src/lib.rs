//! # nbv_lab
//!
//! The laboratory around the simulation, with no command line, report or figures (the `nbv`
//! app adds those; the Python package's native module needs only this), in layers (a module
//! imports only those above it):
//! - [`planners`]: the registry every part reads; [`Error`]: what the entry points return when
//!   they fail, with an [`ErrorKind`] to act on;
//! - [`trial`]: one trial as a Bevy plugin group and its runner; trials driven view by view from
//!   outside ([`trial::session`], the Python package's) and whole-plant scans ([`trial::scan`]);
//!   [`files`]: the trial configurations and output files commands read and write;
//! - [`experiments`]: the paper's experiments and the plant scans as resumable batches.
//!
//! ```no_run
//! use std::sync::{atomic::AtomicBool, Arc};
//! use nbv_lab::trial::{self, RecordTarget, RunOptions};
//!
//! let config = nbv_sim::config::TrialConfig::default_plant();
//! let options = RunOptions { record: RecordTarget::None, log_images: false, with_logging: false, single_threaded: true };
//! let result = trial::prepare(config, &options, Arc::new(AtomicBool::new(false)))?.run()?;
//! println!("ROI coverage after the last view: {:.1} %", result.views.last().unwrap().roi_coverage);
//! # Ok::<(), nbv_lab::Error>(())
//! ```

pub mod error;
pub mod experiments;
pub mod files;
pub mod planners;
pub mod trial;

/// The library's error, its kinds and its `Result`.
pub use error::{Error, ErrorKind, Result};
/// How a command or a batch ended when it did not fail.
pub use experiments::batch::Finished;
