//! What a camera carrier (an arm, a gantry) answers when it cannot take a viewpoint: shared by
//! the planners that ask and the carriers that answer, so neither depends on the other.
//!
//! Each answer is a typed value (a planner can react to a collision differently from a pose out
//! of reach); its text is what the trial's warnings and results files carry.

use serde::{Deserialize, Serialize};

use crate::CoreError;

/// Why the camera cannot move to a viewpoint.
#[derive(Clone, Debug, PartialEq, thiserror::Error, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MotionFailure {
    /// No joint configuration within the limits puts the camera there.
    #[error("unreachable: {0}")]
    Unreachable(Unreachable),
    /// Every way there collides (with the scene, the floor or the arm itself): the first
    /// contact found on the nearest path, and where on it.
    #[error("in collision: {contact} {at}")]
    Collision {
        /// What touched what.
        contact: Contact,
        /// Where on the path.
        at: PathPoint,
    },
    /// The request itself is malformed (NaN, outside the constraints).
    #[error("invalid: {0}")]
    Invalid(InvalidMotion),
}

/// Why no joint configuration puts the camera at a pose.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Unreachable {
    /// The wrist centre the pose asks for lies outside the reach of the upper arm and forearm.
    #[error(transparent)]
    OutOfReach(#[from] OutOfReach),
    /// Inverse kinematics has solutions, but each has a joint outside its limits.
    #[error("all {solutions} inverse-kinematics solutions are outside the joint limits")]
    JointLimits {
        /// The solutions found.
        solutions: usize,
    },
}

/// No joint configuration puts the camera at the pose: its wrist centre lies outside the reach
/// of the upper arm and forearm (an inverse-kinematics solver's miss).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error, Serialize, Deserialize)]
#[error("the wrist centre would be {wrist_distance_m:.3} m from joint 2, outside the reach {min_m:.3}–{max_m:.3} m")]
pub struct OutOfReach {
    /// Distance of the wrist centre the pose asks for from joint 2, metres.
    pub wrist_distance_m: f64,
    /// The shortest wrist-centre distance the arm reaches, metres.
    pub min_m: f64,
    /// The longest, metres.
    pub max_m: f64,
}

/// A contact the carrier found (link and part names as the carrier's model has them).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Contact {
    /// Two links of the arm touch.
    SelfCollision(String, String),
    /// A link is within the clearance of the floor (z = 0).
    Floor(String),
    /// A link is within the clearance of a scene part (plant, occluder, target).
    Scene(String),
}

impl std::fmt::Display for Contact {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Contact::SelfCollision(a, b) => write!(f, "{a} collides with {b}"),
            Contact::Floor(l) => write!(f, "{l} hits the floor"),
            Contact::Scene(l) => write!(f, "{l} hits the scene"),
        }
    }
}

/// Where on a path a contact happens: the fraction of the path from its start (1 = the goal).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PathPoint(pub f64);

impl std::fmt::Display for PathPoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.0 >= 1.0 {
            write!(f, "at the goal")
        } else {
            write!(f, "{:.0} % of the way there", 100.0 * self.0)
        }
    }
}

/// Why a motion request is malformed.
#[derive(Clone, Debug, PartialEq, thiserror::Error, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InvalidMotion {
    /// The camera pose has a NaN or infinite component.
    #[error("the camera pose is not finite")]
    NonFinitePose,
    /// The viewpoint fails its own check.
    #[error(transparent)]
    Viewpoint(CoreError),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_failure_reads_as_the_results_files_have_it() {
        // The texts are what trials' warnings and results files carry: they stay as they were
        // when the details were strings.
        let cases = [
            (
                MotionFailure::Unreachable(Unreachable::OutOfReach(OutOfReach {
                    wrist_distance_m: 0.91234,
                    min_m: 0.1,
                    max_m: 0.7,
                })),
                "unreachable: the wrist centre would be 0.912 m from joint 2, outside the reach 0.100–0.700 m",
            ),
            (
                MotionFailure::Unreachable(Unreachable::JointLimits { solutions: 8 }),
                "unreachable: all 8 inverse-kinematics solutions are outside the joint limits",
            ),
            (
                MotionFailure::Collision { contact: Contact::Scene("link_6".into()), at: PathPoint(1.0) },
                "in collision: link_6 hits the scene at the goal",
            ),
            (
                MotionFailure::Collision {
                    contact: Contact::SelfCollision("base_link".into(), "link_6".into()),
                    at: PathPoint(0.375),
                },
                "in collision: base_link collides with link_6 38 % of the way there",
            ),
            (
                MotionFailure::Collision { contact: Contact::Floor("link_3".into()), at: PathPoint(0.0) },
                "in collision: link_3 hits the floor 0 % of the way there",
            ),
            (MotionFailure::Invalid(InvalidMotion::NonFinitePose), "invalid: the camera pose is not finite"),
            (
                MotionFailure::Invalid(InvalidMotion::Viewpoint(CoreError::InvalidViewpoint("p_c is NaN".into()))),
                "invalid: invalid viewpoint: p_c is NaN",
            ),
        ];
        for (failure, text) in cases {
            assert_eq!(failure.to_string(), text);
        }
    }
}
