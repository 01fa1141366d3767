//! Where glam (Bevy) and nalgebra (the core) types are converted for the Bevy plugins (the pure
//! arm crate converts its own to parry's).

use bevy::math::{Quat, Vec3};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

/// nalgebra f64 vector → glam f32 vector.
#[inline]
pub fn to_vec3(v: &Vector3<f64>) -> Vec3 {
    Vec3::new(v.x as f32, v.y as f32, v.z as f32)
}

/// glam f32 vector → nalgebra f64 vector.
#[inline]
pub fn to_vector3(v: Vec3) -> Vector3<f64> {
    Vector3::new(v.x as f64, v.y as f64, v.z as f64)
}

/// nalgebra f64 unit quaternion → glam f32 quaternion.
#[inline]
pub fn to_quat(q: &UnitQuaternion<f64>) -> Quat {
    Quat::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32)
}

/// glam f32 quaternion → nalgebra f64 unit quaternion.
#[inline]
pub fn to_unit_quaternion(q: Quat) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(q.w as f64, q.x as f64, q.y as f64, q.z as f64))
}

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

    #[test]
    fn round_trips() {
        let iso = Isometry3::new(Vector3::new(0.1, -0.2, 0.3), Vector3::new(0.3, 0.2, -0.1));
        let back = to_isometry(&to_transform(&iso));
        assert!((back.translation.vector - iso.translation.vector).norm() < 1e-6);
        assert!(back.rotation.angle_to(&iso.rotation) < 1e-6);
    }
}
