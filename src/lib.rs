//! # nbv_lab
//!
//! The laboratory around the simulation, by concern, in layers (a module imports only those
//! above it in this list; a test keeps it so):
//! - [`planners`]: the registry every part reads; [`Error`]: what the entry points return when
//!   they fail, with an [`ErrorKind`] to act on;
//! - [`trial`]: one trial as a Bevy plugin group and its runner; trials driven view by view from
//!   outside ([`trial::session`], the Python package's) and whole-plant scans ([`trial::scan`]);
//!   [`files`]: the trial configurations and output files commands read and write;
//! - [`experiments`]: the paper's experiments and the plant scans as resumable batches;
//! - [`report`]: their tables and figures, the ablation, and the published numbers;
//!   [`options`]: the command-line options several commands share;
//! - [`tools`]: `nbv bench`, `nbv compare`, `nbv diagnose`, `nbv plant`, `nbv scenes`;
//! - [`cli`]: the `nbv` command line, the leaf, which the binary is a thin `main` over
//!   ([`cli::main_with`] runs it with a library's own planners).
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
pub mod files;
pub mod options;
pub mod planners;
pub mod report;
pub mod tools;
pub mod trial;

/// The library's error, its kinds and its `Result`.
pub use error::{Error, ErrorKind, Result};
/// How a command ended when it did not fail (what [`cli::run_with`] returns).
pub use experiments::batch::Finished;
