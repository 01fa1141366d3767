//! The commands around the experiments: `nbv bench` (where the time goes), `nbv compare` (the
//! planners side by side on one trial), `nbv diagnose` (how well the gain measures rank local
//! candidates), `nbv plant` (presets as mesh files) and `nbv scenes` (how hard the scenes are).

pub mod bench;
pub mod compare;
pub mod diagnose;
pub mod plant;
pub mod scenes;
