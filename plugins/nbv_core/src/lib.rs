//! # nbv_core
//!
//! The pure-Rust core of gradient-nbv: everything a real robot would need to run GradientNBV on
//! its own camera frames, with no dependency on Bevy or the simulator.
//!
//! - [`camera`]: the pinhole RGB-D model and the look-at viewpoint ξ = {p_c, p_t};
//! - [`grid`]: the 4D voxel grid (occupancy, class, semantic probability, ROI);
//! - [`fusion`]: exact 3D-DDA fusion of depth + semantic frames;
//! - [`geometry`]: box corners, ray–box clipping and libm-free roundings shared by the above;
//! - [`utility`]: differentiable ray sampling of the semantic information gain and its gradient;
//! - [`tracker`]: Kalman-filter node tracking with majority-vote labels;
//! - [`metrics`]: ROI coverage, reconstruction F1, detection and trajectory metrics;
//! - [`scan`]: a whole-plant scan's frame log, global sweep and node queue;
//! - [`seed`]: how every random stream's seed derives from the experiment seed.
//!
//! ## Example: fuse a frame, evaluate the utility, take a gradient step
//! ```
//! use nalgebra::Vector3;
//! use nbv_core::prelude::*;
//!
//! let roi = Roi { centre_m: Vector3::new(0.0, 0.0, 1.0), edge_m: 0.06 };
//! let spec = GridSpec::centred(roi.centre_m, Vector3::new(0.2, 0.2, 0.2), 0.002).unwrap();
//! let mut grid = VoxelGrid::new(spec, roi, FusionParams::default()).unwrap();
//! let camera = CameraIntrinsics::realsense_l515().downscaled(8);
//!
//! // A frame of a wall 0.40 m in front of the camera.
//! let view = Viewpoint::new(Vector3::new(-0.35, 0.0, 1.0), roi.centre_m);
//! let mut depth = DepthImage::new(camera.width, camera.height);
//! depth.depth_m.iter_mut().for_each(|d| *d = 0.40);
//! fuse_depth(&mut grid, &camera, &view.pose(), &depth, None).unwrap();
//!
//! // Utility and its exact gradient, then one gradient-ascent step ξ ← ξ + α ∂I_s/∂ξ.
//! let u = UtilityRequest::new(&grid, &camera, &view, &UtilityConfig::default()).evaluate().unwrap().utility;
//! let alpha = 0.065 / u.gradient_norm().max(1e-12);
//! let next = Viewpoint::from_xi(&(view.xi() + alpha * u.gradient));
//! assert!(next.validate().is_ok());
//! ```

pub mod camera;
pub mod class;
pub mod convert;
pub mod detection;
mod error;
pub mod frame;
pub mod fusion;
pub mod geometry;
pub mod grid;
pub mod metrics;
pub mod motion;
pub mod scan;
pub mod seed;
pub mod synthetic;
pub mod tracker;
pub mod utility;

pub use error::{ConfigError, CoreError};

/// The types most users need.
pub mod prelude {
    pub use crate::camera::{CameraIntrinsics, Viewpoint};
    pub use crate::class::NodeClass;
    pub use crate::detection::{label_image, localize_mask, InstanceMask};
    pub use crate::frame::{DepthImage, PixelLabel};
    pub use crate::fusion::{fuse_depth, FusionStats};
    pub use crate::grid::{FusionParams, GridSpec, Roi, VoxelGrid};
    pub use crate::metrics::{reconstruction_f1, F1Score};
    pub use crate::tracker::{Detection3d, NodeTracker, Track, TrackerParams};
    pub use crate::utility::{
        evaluate_utility, Backend, GainImage, GainMeasure, Objective, Opacity, Utility, UtilityConfig,
        UtilityEvaluation, UtilityRequest,
    };
    pub use crate::CoreError;
}
