//! What a camera carrier (an arm, a gantry) answers when it cannot take a viewpoint: shared by
//! the planners that ask and the carriers that answer, so neither depends on the other.

/// Why the camera cannot move to a viewpoint.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum MotionFailure {
    /// No joint configuration within the limits puts the camera there.
    #[error("unreachable: {0}")]
    Unreachable(String),
    /// Every way there collides (with the scene, the floor or the arm itself).
    #[error("in collision: {0}")]
    Collision(String),
    /// The request itself is malformed (NaN, outside the constraints).
    #[error("invalid: {0}")]
    Invalid(String),
}
