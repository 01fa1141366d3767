//! # nbv_arm
//!
//! The arm that carries the camera, in pure Rust (no Bevy), so it runs on a real robot: an ABB
//! IRB 1200-5/0.9 with a RealSense L515 on its flange, loaded from URDF ([`model`]), with
//! closed-form inverse kinematics ([`ik`]), collision checks against itself, the floor and the
//! scene ([`collision`]), and joint-space motion within the velocity limits ([`motion`]). The
//! `nbv_robot` crate puts it into the simulation.
//!
//! ```
//! use nbv_arm::model::ArmModel;
//! use nbv_arm::ik::WristIk;
//!
//! let arm = ArmModel::irb1200();
//! let ik = WristIk::new(&arm).unwrap();
//! let q = [0.3, 0.2, -0.4, 0.5, 0.6, -0.7];
//! let camera = arm.camera_pose(&q);
//! let solutions = ik.solve(&arm, &camera, &q).unwrap();
//! assert!(solutions.iter().any(|s| s.iter().zip(&q).all(|(a, b)| (a - b).abs() < 1e-6)));
//! ```

pub mod collision;
pub mod ik;
pub mod model;
pub mod motion;

use nbv_core::motion::MotionFailure;
use thiserror::Error;

/// Errors of the arm: its URDF, its kinematics, the trial's start view.
#[derive(Debug, Error)]
pub enum RobotError {
    /// The URDF is malformed or describes an arm this crate cannot use.
    #[error("URDF {element}: {message}")]
    Urdf {
        /// The offending element (`joint joint_3`, `link link_2`, `robot`).
        element: String,
        /// What is wrong with it.
        message: String,
    },
    /// The URDF file could not be read.
    #[error("cannot read URDF file {path}: {message}")]
    Io {
        /// The path.
        path: String,
        /// The OS error.
        message: String,
    },
    /// The arm's kinematics are not supported by the solver.
    #[error("kinematics: {0}")]
    Kinematics(String),
    /// The trial's start view cannot be taken by the arm.
    #[error("the arm cannot take the start view, camera at {camera_m:?}: {failure}")]
    StartUnreachable {
        /// The start view's camera position, metres.
        camera_m: [f64; 3],
        /// Why not.
        failure: MotionFailure,
    },
}

impl RobotError {
    pub(crate) fn urdf(element: &str, message: impl Into<String>) -> Self {
        Self::Urdf { element: element.to_string(), message: message.into() }
    }
}
