//! The one place where nalgebra's f64 types (this workspace's math) become glam's f32 ones and
//! back: Bevy's transforms, parry's shapes, rays and poses, and Rerun's arrays all use glam 0.32,
//! and nalgebra converts to it itself (its `convert-glam032` feature); only the precision is
//! changed here.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

pub use glam::{Quat, Vec3};

/// nalgebra f64 vector → glam f32 vector.
#[inline]
pub fn to_vec3(v: &Vector3<f64>) -> Vec3 {
    v.cast::<f32>().into()
}

/// glam f32 vector → nalgebra f64 vector.
#[inline]
pub fn to_vector3(v: Vec3) -> Vector3<f64> {
    Vector3::<f32>::from(v).cast()
}

/// nalgebra f64 unit quaternion → glam f32 quaternion.
#[inline]
pub fn to_quat(q: &UnitQuaternion<f64>) -> Quat {
    q.cast::<f32>().into()
}

/// glam f32 quaternion → nalgebra f64 unit quaternion, normalised again in f64 (a unit
/// quaternion in f32 is one only to f32's precision).
#[inline]
pub fn to_unit_quaternion(q: Quat) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::<f32>::from(q).cast())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conversions_change_only_the_precision() {
        let v = Vector3::new(0.1, -0.2, 0.3);
        assert_eq!(to_vec3(&v), Vec3::new(0.1f64 as f32, -0.2f64 as f32, 0.3f64 as f32));
        assert!((to_vector3(to_vec3(&v)) - v).norm() < 1e-7);
        let q = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1);
        let g = to_quat(&q);
        assert_eq!(g.to_array(), [q.i as f32, q.j as f32, q.k as f32, q.w as f32]);
        let back = to_unit_quaternion(g);
        assert!(back.angle_to(&q) < 1e-6);
        assert!((back.norm() - 1.0).abs() < 1e-15, "normalised in f64");
    }
}
