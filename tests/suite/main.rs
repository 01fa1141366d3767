//! The end-to-end tests: one test binary, one module per concern.
//!
//! One binary rather than one per file: each integration test file is a binary of its own that
//! links the whole app (Bevy, Rerun, the planners), and cargo runs test binaries one after
//! another. In one binary the link happens once, and the long single-threaded tests (the Python
//! suite, the documentation's commands) run beside the others on the test threads instead of
//! alone. Run one module with a filter: `cargo test --release --test suite docs::`.

mod common;

// The Python suite is the longest test (about 2 min on one thread). libtest starts tests in the
// order of their names, so its module's name sorts first: it then runs beside the others rather
// than alone after them (measured: the binary took 313 s with it last).
#[path = "python.rs"]
mod a_python;
mod arm;
mod build_sharing;
mod doc_commands;
mod docs;
mod errors;
mod experiments;
mod fidelity;
mod library;
mod own_planner;
mod planners;
mod plant_files;
mod references;
mod run_trial;
mod scan;
