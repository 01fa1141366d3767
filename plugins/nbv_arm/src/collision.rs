//! Collision checks of an arm configuration: against itself, the floor and the scene.
//!
//! Link shapes are the URDF's collision primitives as parry shapes (one compound per link).
//! Against the scene and the floor they are inflated by the clearance, so "collision-free"
//! means at least that far from every plant part, prop and the floor. Self-collision uses the
//! exact primitives and skips link pairs that are adjacent in the chain or already touch at
//! zero joints (primitive shapes overlap at the joints by construction — the same rule as
//! MoveIt's "adjacent" and "default" disabled pairs).

use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use nbv_core::convert::{to_quat, to_vec3};
use parry3d::bounding_volume::Aabb;
use parry3d::math::{Pose, Vector as PVec};
use parry3d::partitioning::{Bvh, BvhBuildStrategy};
use parry3d::query::intersection_test;
use parry3d::shape::SharedShape;

use crate::model::{ArmModel, Geometry, Joints, PlacedGeometry};

/// A contact of the arm (its type lives with the carriers' answers, which report it).
pub use nbv_core::motion::Contact;

/// nalgebra isometry → parry pose (the collision queries' frame).
fn to_parry_pose(iso: &Isometry3<f64>) -> Pose {
    Pose::from_parts(to_vec3(&iso.translation.vector), to_quat(&iso.rotation))
}

/// A parry shape for one primitive, grown by `inflate_m` on every side.
pub fn primitive_shape(g: &Geometry, inflate_m: f64) -> SharedShape {
    let m = inflate_m as f32;
    match *g {
        Geometry::Box { size_m } => {
            SharedShape::cuboid(size_m[0] as f32 / 2.0 + m, size_m[1] as f32 / 2.0 + m, size_m[2] as f32 / 2.0 + m)
        }
        Geometry::Cylinder { radius_m, length_m } => {
            // parry's cylinders run along y; URDF's along z: turned by the caller (see `link_shape`).
            SharedShape::cylinder(length_m as f32 / 2.0 + m, radius_m as f32 + m)
        }
        Geometry::Capsule { radius_m, length_m } => SharedShape::capsule_z(length_m as f32 / 2.0, radius_m as f32 + m),
        Geometry::Sphere { radius_m } => SharedShape::ball(radius_m as f32 + m),
    }
}

/// Pose of a primitive's parry shape in its link frame (cylinders turned from y to z).
pub fn primitive_pose(p: &PlacedGeometry) -> Isometry3<f64> {
    match p.geometry {
        Geometry::Cylinder { .. } => {
            p.origin * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2)
        }
        _ => p.origin,
    }
}

/// One compound shape for a link's collision primitives, or `None` when it has none.
pub fn link_shape(parts: &[PlacedGeometry], inflate_m: f64) -> Option<SharedShape> {
    if parts.is_empty() {
        return None;
    }
    let shapes = parts
        .iter()
        .map(|p| {
            let pose = primitive_pose(p);
            (
                Pose::from_parts(to_vec3(&pose.translation.vector), to_quat(&pose.rotation)),
                primitive_shape(&p.geometry, inflate_m),
            )
        })
        .collect();
    Some(SharedShape::compound(shapes))
}

struct LinkShapes {
    link: usize,
    exact: SharedShape,
    inflated: SharedShape,
    on_floor: bool,
}

/// The scene's obstacles as the arm checks them: the parts' own shared shapes (the scene's,
/// not copies), with a tree of their bounding boxes to find the parts a link's box reaches.
struct SceneObstacles {
    shapes: Vec<SharedShape>,
    boxes: Bvh,
}

impl SceneObstacles {
    fn new(shapes: Vec<SharedShape>) -> Self {
        let aabbs: Vec<Aabb> = shapes.iter().map(|s| s.compute_aabb(&Pose::IDENTITY)).collect();
        Self { boxes: Bvh::from_leaves(BvhBuildStrategy::default(), &aabbs), shapes }
    }

    /// Whether `shape` at `pose` (world) touches any obstacle.
    fn touches(&self, pose: &Pose, shape: &SharedShape) -> bool {
        let reach = shape.compute_aabb(pose);
        // The tree yields the parts whose boxes overlap the link's; their triangles decide.
        let touching = self
            .boxes
            .intersect_aabb(&reach)
            .any(|i| intersection_test(&Pose::IDENTITY, &*self.shapes[i as usize], pose, &**shape).unwrap_or(true));
        touching
    }
}

/// The arm's collision model and the world it moves in (root-frame scene geometry).
pub struct ArmCollision {
    shapes: Vec<LinkShapes>,
    self_pairs: Vec<(usize, usize)>,
    names: Vec<String>,
    scene: Option<SceneObstacles>,
    /// Root frame in the world.
    base: Isometry3<f64>,
}

impl ArmCollision {
    /// Collision model of `model` standing at `base` (root frame in the world), with
    /// `clearance_m` kept from the scene and the floor. The root link and its fixed children
    /// rest on the floor and are not checked against it.
    pub fn new(model: &ArmModel, base: Isometry3<f64>, clearance_m: f64) -> Self {
        let mut shapes = Vec::new();
        // Links rigidly attached to the root (before joint 1) stand on the floor.
        let first_moving = model.actuated_links[0];
        let mut fixed_to_root = vec![false; model.links.len()];
        fixed_to_root[0] = true;
        for j in &model.joints {
            if j.child != first_moving
                && fixed_to_root[j.parent]
                && matches!(j.motion, crate::model::JointMotion::Fixed)
            {
                fixed_to_root[j.child] = true;
            }
        }
        for (i, l) in model.links.iter().enumerate() {
            if let (Some(exact), Some(inflated)) =
                (link_shape(&l.collisions, 0.0), link_shape(&l.collisions, clearance_m))
            {
                shapes.push(LinkShapes { link: i, exact, inflated, on_floor: fixed_to_root[i] });
            }
        }
        let mut this = Self {
            shapes,
            self_pairs: Vec::new(),
            names: model.links.iter().map(|l| l.name.clone()).collect(),
            scene: None,
            base,
        };
        // Adjacent pairs: links whose frames are joined by one joint, looking through links
        // without geometry (tool0 between link_6 and the camera).
        let geometric = |l: usize| this.shapes.iter().any(|s| s.link == l);
        let mut parent_geometric = vec![None; model.links.len()];
        for j in &model.joints {
            let p = if geometric(j.parent) { Some(j.parent) } else { parent_geometric[j.parent] };
            parent_geometric[j.child] = p;
        }
        let zero = model.link_poses(&[0.0; 6]);
        let mut pairs = Vec::new();
        for a in 0..this.shapes.len() {
            for b in a + 1..this.shapes.len() {
                let (la, lb) = (this.shapes[a].link, this.shapes[b].link);
                if parent_geometric[lb] == Some(la) || parent_geometric[la] == Some(lb) {
                    continue;
                }
                if this.touch(&zero, a, b) {
                    continue;
                }
                pairs.push((a, b));
            }
        }
        this.self_pairs = pairs;
        this
    }

    /// Adds the scene's static geometry: its obstacles' shapes in world coordinates, shared with
    /// whoever else holds them (a `SharedShape` is an `Arc`). No shapes, no scene.
    pub fn with_scene(mut self, shapes: Vec<SharedShape>) -> Self {
        self.scene = (!shapes.is_empty()).then(|| SceneObstacles::new(shapes));
        self
    }

    /// Names of the link pairs checked for self-collision.
    pub fn self_pairs(&self) -> Vec<(String, String)> {
        self.self_pairs
            .iter()
            .map(|(a, b)| (self.names[self.shapes[*a].link].clone(), self.names[self.shapes[*b].link].clone()))
            .collect()
    }

    fn touch(&self, poses: &[Isometry3<f64>], a: usize, b: usize) -> bool {
        let (sa, sb) = (&self.shapes[a], &self.shapes[b]);
        intersection_test(&to_parry_pose(&poses[sa.link]), &*sa.exact, &to_parry_pose(&poses[sb.link]), &*sb.exact)
            .unwrap_or(true)
    }

    /// The first contact of the arm at root-frame link poses `poses`, if any.
    pub fn check_poses(&self, poses: &[Isometry3<f64>]) -> Option<Contact> {
        for s in &self.shapes {
            let world = to_parry_pose(&(self.base * poses[s.link]));
            if !s.on_floor {
                let aabb = s.inflated.compute_aabb(&world);
                // Cheap reject first; the exact test only when the box reaches the floor.
                if aabb.mins.z < 0.0 {
                    let floor = SharedShape::halfspace(PVec::Z);
                    let below = intersection_test(&Pose::from_translation(PVec::ZERO), &*floor, &world, &*s.inflated)
                        .unwrap_or(true);
                    // parry's half-space is the solid below its plane (outward normal +z).
                    if below {
                        return Some(Contact::Floor(self.names[s.link].clone()));
                    }
                }
            }
            if let Some(scene) = &self.scene {
                if scene.touches(&world, &s.inflated) {
                    return Some(Contact::Scene(self.names[s.link].clone()));
                }
            }
        }
        for (a, b) in &self.self_pairs {
            if self.touch(poses, *a, *b) {
                return Some(Contact::SelfCollision(
                    self.names[self.shapes[*a].link].clone(),
                    self.names[self.shapes[*b].link].clone(),
                ));
            }
        }
        None
    }

    /// The first contact of the arm at joints `q`, if any.
    pub fn check(&self, model: &ArmModel, q: &Joints) -> Option<Contact> {
        self.check_poses(&model.link_poses(q))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Nothing carried with the camera (flange, camera body) lies in front of the lens: it would
    /// be in every image and in every collision check at the viewpoint.
    #[test]
    fn no_geometry_in_front_of_the_camera() {
        let m = ArmModel::irb1200();
        let q = [0.3, -0.2, 0.4, 1.0, 0.7, -0.5];
        let poses = m.link_poses(&q);
        let camera = poses[m.camera_link];
        for (i, l) in m.links.iter().enumerate().filter(|(_, l)| ["link_6", "camera_link"].contains(&l.name.as_str())) {
            if let Some(shape) = link_shape(&l.collisions, 0.0) {
                let aabb = shape.compute_aabb(&to_parry_pose(&(camera.inverse() * poses[i])));
                assert!(aabb.maxs.z <= 1e-5, "{} reaches {} m in front of the lens", l.name, aabb.maxs.z);
            }
        }
    }

    #[test]
    fn zero_pose_is_free_and_folded_arm_hits_itself() {
        let m = ArmModel::irb1200();
        let c = ArmCollision::new(&m, Isometry3::identity(), 0.01);
        assert!(!c.self_pairs().is_empty());
        assert_eq!(c.check(&m, &[0.0; 6]), None);
        // Shoulder forward, forearm down: the flange comes back into the base.
        let tucked = [0.0, 1.0, 1.2, 0.0, 0.0, 0.0];
        assert_eq!(c.check(&m, &tucked), Some(Contact::SelfCollision("base_link".into(), "link_6".into())));
        // Arm turned sideways, shoulder far forward, forearm straight down: into the floor.
        let down = [1.5, 2.2, -0.63, 0.0, 0.0, 0.0];
        assert!(matches!(c.check(&m, &down), Some(Contact::Floor(_))), "{:?}", c.check(&m, &down));
    }
}
