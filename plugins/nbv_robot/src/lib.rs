//! # nbv_robot
//!
//! The arm in the simulation: [`ArmPlugin`] puts the pure arm of [`nbv_arm`] (URDF model,
//! closed-form IK, collision checks, joint-space motion) into the Bevy world. Every link is an
//! entity of a transform hierarchy with a rapier collider, updated from the joint state every
//! tick; the plugin is the camera's carrier (added instead of [`nbv_sim::FreeCameraPlugin`], it
//! answers `MoveRequested` with `MoveArrived` or `MoveRefused`) and answers the planners' reachability
//! questions ([`nbv_sim::planner::Reachability`]).

mod plugin;

pub use nbv_arm::{collision, ik, model, motion, RobotError};
pub use plugin::{Arm, ArmLink, ArmPlugin, ArmState};
