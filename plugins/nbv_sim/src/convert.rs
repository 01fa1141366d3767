//! Bevy transforms ↔ nalgebra isometries, over the vector and quaternion conversions of
//! [`nbv_core::convert`] (re-exported here), the one place precision changes.

use bevy::math::Vec3;
use nalgebra::{Isometry3, Translation3};

pub use nbv_core::convert::{to_quat, to_unit_quaternion, to_vec3, to_vector3};

/// nalgebra isometry → Bevy transform.
pub fn to_transform(iso: &Isometry3<f64>) -> bevy::transform::components::Transform {
    bevy::transform::components::Transform {
        translation: to_vec3(&iso.translation.vector),
        rotation: to_quat(&iso.rotation),
        scale: Vec3::ONE,
    }
}

/// Bevy transform (scale ignored) → nalgebra isometry.
pub fn to_isometry(t: &bevy::transform::components::Transform) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(to_vector3(t.translation)), to_unit_quaternion(t.rotation))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn round_trips() {
        let iso = Isometry3::new(Vector3::new(0.1, -0.2, 0.3), Vector3::new(0.3, 0.2, -0.1));
        let back = to_isometry(&to_transform(&iso));
        assert!((back.translation.vector - iso.translation.vector).norm() < 1e-6);
        assert!(back.rotation.angle_to(&iso.rotation) < 1e-6);
    }
}
