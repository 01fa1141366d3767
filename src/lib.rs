//! # nbv_app
//!
//! The `nbv` app over [`nbv_lab`]: its command line, its reports and its tools, in layers (a
//! module imports only those above it in this list; a test keeps it so):
//! - [`nbv_lab`]'s modules, re-exported here: [`planners`], [`trial`], [`files`],
//!   [`experiments`] and [`Error`];
//! - [`report`]: the experiments' tables and figures, the ablation, and the published numbers;
//!   [`options`]: the command-line options several commands share;
//! - [`tools`]: `nbv bench`, `nbv compare`, `nbv diagnose`, `nbv plant`, `nbv scenes`;
//! - [`cli`]: the `nbv` command line, the leaf, which the binary is a thin `main` over
//!   ([`cli::main_with`] runs it with a library's own planners).

pub mod cli;
pub mod options;
pub mod report;
pub mod tools;

pub use nbv_lab::{error, experiments, files, planners, trial, Error, ErrorKind, Finished, Result};
