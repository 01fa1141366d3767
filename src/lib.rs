//! # nbv_lab
//!
//! The laboratory around the simulation, by concern:
//! - [`trial`]: one trial as a Bevy plugin group and its runner; trials driven view by view from
//!   outside ([`trial::session`], the Python package's) and whole-plant scans ([`trial::scan`]);
//! - [`experiments`]: the paper's experiments and the plant scans as resumable batches, and the
//!   difficulty of their scenes;
//! - [`report`]: their tables and figures, the ablation, and the published numbers;
//! - [`tools`]: `nbv bench`, `nbv compare`, `nbv diagnose`, `nbv plant`;
//! - [`planners`]: the registry every part reads;
//! - [`cli`]: the `nbv` command line, which the binary is a thin `main` over
//!   ([`cli::main_with`] runs it with a library's own planners);
//! - [`Error`]: what its entry points return when they fail, with an [`ErrorKind`] to act on.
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

pub mod cli;
mod error;
pub mod experiments;
pub mod planners;
pub mod report;
pub mod tools;
pub mod trial;

/// How a command ended when it did not fail (what [`cli::run_with`] returns).
pub use cli::Finished;
/// The library's error, its kinds and its `Result`.
pub use error::{Error, ErrorKind, Result};
