//! The commands around the experiments: `nbv bench` (where the time goes), `nbv compare` (the
//! planners side by side on one trial), `nbv diagnose` (how well the gain measures rank local
//! candidates) and `nbv plant` (presets as mesh files).

pub mod bench;
pub mod compare;
pub mod diagnose;
pub mod plant;
