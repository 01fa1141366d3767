//! # nbv_robot
//!
//! The arm that carries the camera: an ABB IRB 1200-5/0.9 with a RealSense L515 on its flange,
//! loaded from URDF ([`model`]), with closed-form inverse kinematics ([`ik`]), collision checks
//! against itself, the floor and the scene ([`collision`]), and joint-space motion within the
//! velocity limits ([`motion`]). [`ArmPlugin`] puts it into the simulation: every link is an
//! entity with a transform and a rapier collider, updated from the joint state every tick; the
//! arm is the camera's carrier ([`nbv_sim::CameraCarrier::Arm`]) and answers the planners'
//! reachability questions ([`nbv_sim::planner::Reachability`]).
//!
//! ```
//! use nbv_robot::model::ArmModel;
//! use nbv_robot::ik::WristIk;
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
mod plugin;

pub use plugin::{Arm, ArmLink, ArmPlugin, ArmState};

use thiserror::Error;

/// Errors of the robot crate.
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
    #[error("the arm cannot take the start view: {0}")]
    StartUnreachable(String),
}

impl RobotError {
    pub(crate) fn urdf(element: &str, message: impl Into<String>) -> Self {
        Self::Urdf { element: element.to_string(), message: message.into() }
    }
}
