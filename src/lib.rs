//! # nbv_lab
//!
//! The laboratory around the simulation: one trial as a Bevy plugin group and its runner
//! ([`trial`]), the paper's experiments as resumable batches ([`experiment`]), their tables and
//! figures ([`report`], [`figures`], [`ablation`]), the published numbers ([`paper`]), trials
//! driven view by view from outside ([`session`], the Python package's), and the `nbv` command
//! line ([`cli`]) that the binary is a thin `main` over.
//!
//! ```no_run
//! use std::sync::{atomic::AtomicBool, Arc};
//! use nbv_lab::trial::{self, RecordTarget, RunOptions};
//!
//! let config = nbv_sim::config::TrialConfig::default_plant();
//! let options = RunOptions { record: RecordTarget::None, log_images: false, with_logging: false, single_threaded: true };
//! let result = trial::prepare(config, &options, Arc::new(AtomicBool::new(false)))?.run()?;
//! println!("ROI coverage after the last view: {:.1} %", result.views.last().unwrap().roi_coverage);
//! # Ok::<(), anyhow::Error>(())
//! ```

pub mod ablation;
pub mod batch;
pub mod bench;
pub mod cli;
pub mod compare;
pub mod diagnose;
pub mod experiment;
pub mod figures;
pub mod paper;
pub mod planners;
pub mod plant;
pub mod plant_scans;
pub mod report;
pub mod scan;
pub mod scenes;
pub mod session;
pub mod table;
pub mod trial;

pub use cli::Finished;
pub use cli::{load_config, RunArgs, SceneKind, TrialArgs};
