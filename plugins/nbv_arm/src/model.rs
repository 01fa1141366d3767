//! The arm as a kinematic tree, loaded from URDF and validated.
//!
//! Only what the simulation needs is kept: link frames, primitive geometry, revolute and fixed
//! joints with their limits. Anything else (meshes, prismatic or floating joints, a camera
//! frame that is not on the arm) is rejected with an error naming the element, so a broken
//! URDF fails at load time instead of producing a silently wrong arm.

use std::collections::HashMap;
use std::path::Path;

use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};

use crate::RobotError;

/// The URDF shipped with the project: ABB IRB 1200-5/0.9 with a RealSense L515 on its flange.
pub const IRB1200_URDF: &str = include_str!("../../../assets/abb_irb1200_5_09.urdf");
/// Name of the frame the camera images are rendered from.
pub const CAMERA_FRAME: &str = "camera_optical_frame";
/// Number of actuated joints the arm must have.
pub const DOF: usize = 6;

/// A joint vector, radians, in chain order (joint 1 first).
pub type Joints = [f64; DOF];

/// Primitive geometry of a link, metres (URDF conventions: cylinders and capsules along z).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Geometry {
    /// A box with full edge lengths.
    Box {
        /// Edge lengths along x, y, z.
        size_m: [f64; 3],
    },
    /// A cylinder along z.
    Cylinder {
        /// Radius.
        radius_m: f64,
        /// Full length.
        length_m: f64,
    },
    /// A capsule along z (length of the straight part).
    Capsule {
        /// Radius.
        radius_m: f64,
        /// Length between the two hemisphere centres.
        length_m: f64,
    },
    /// A sphere.
    Sphere {
        /// Radius.
        radius_m: f64,
    },
}

/// A piece of geometry placed in its link's frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlacedGeometry {
    /// Pose in the link frame.
    pub origin: Isometry3<f64>,
    /// The shape.
    pub geometry: Geometry,
}

/// One link: a frame, its visual and collision geometry.
#[derive(Clone, Debug, PartialEq)]
pub struct Link {
    /// URDF name.
    pub name: String,
    /// Visual geometry.
    pub visuals: Vec<PlacedGeometry>,
    /// Collision geometry.
    pub collisions: Vec<PlacedGeometry>,
}

/// How a joint moves.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum JointMotion {
    /// Rigid connection.
    Fixed,
    /// Rotation about `axis` (unit, in the joint frame), index into the joint vector.
    Revolute {
        /// Rotation axis in the joint frame.
        axis: Unit<Vector3<f64>>,
        /// Position in the joint vector.
        index: usize,
    },
}

/// Limits of one actuated joint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointLimits {
    /// Lower position limit, radians.
    pub lower_rad: f64,
    /// Upper position limit, radians.
    pub upper_rad: f64,
    /// Velocity limit, radians per second.
    pub velocity_rad_s: f64,
}

/// One joint of the tree.
#[derive(Clone, Debug, PartialEq)]
pub struct Joint {
    /// URDF name.
    pub name: String,
    /// Parent link index.
    pub parent: usize,
    /// Child link index.
    pub child: usize,
    /// Pose of the joint frame in the parent link frame.
    pub origin: Isometry3<f64>,
    /// How it moves.
    pub motion: JointMotion,
}

/// A validated arm: links, joints in parent-before-child order, and the six actuated joints on
/// the path from the root to the camera frame.
#[derive(Clone, Debug, PartialEq)]
pub struct ArmModel {
    /// Robot name from the URDF.
    pub name: String,
    /// All links; index 0 is the root.
    pub links: Vec<Link>,
    /// All joints, each after the joint of its parent link.
    pub joints: Vec<Joint>,
    /// Names of the actuated joints, chain order.
    pub joint_names: Vec<String>,
    /// Limits of the actuated joints, chain order.
    pub limits: [JointLimits; DOF],
    /// Index of the camera's optical frame link.
    pub camera_link: usize,
    /// Child link of each actuated joint, chain order.
    pub actuated_links: [usize; DOF],
}

fn finite3(v: &[f64; 3]) -> bool {
    v.iter().all(|x| x.is_finite())
}

fn pose(p: &urdf_rs::Pose, element: &str) -> Result<Isometry3<f64>, RobotError> {
    if !finite3(&p.xyz.0) || !finite3(&p.rpy.0) {
        return Err(RobotError::urdf(element, "origin has a non-finite xyz or rpy"));
    }
    let [r, pi, y] = p.rpy.0;
    Ok(Isometry3::from_parts(Translation3::from(Vector3::from(p.xyz.0)), UnitQuaternion::from_euler_angles(r, pi, y)))
}

fn geometry(g: &urdf_rs::Geometry, element: &str) -> Result<Geometry, RobotError> {
    let positive = |x: f64| x.is_finite() && x > 0.0;
    let out = match g {
        urdf_rs::Geometry::Box { size } => Geometry::Box { size_m: size.0 },
        urdf_rs::Geometry::Cylinder { radius, length } => Geometry::Cylinder { radius_m: *radius, length_m: *length },
        urdf_rs::Geometry::Capsule { radius, length } => Geometry::Capsule { radius_m: *radius, length_m: *length },
        urdf_rs::Geometry::Sphere { radius } => Geometry::Sphere { radius_m: *radius },
        urdf_rs::Geometry::Mesh { filename, .. } => {
            return Err(RobotError::urdf(
                element,
                format!("mesh geometry ({filename}) is not supported; use box, cylinder, capsule or sphere"),
            ))
        }
    };
    let ok = match out {
        Geometry::Box { size_m } => size_m.iter().all(|s| positive(*s)),
        Geometry::Cylinder { radius_m, length_m } => positive(radius_m) && positive(length_m),
        Geometry::Capsule { radius_m, length_m } => positive(radius_m) && length_m.is_finite() && length_m >= 0.0,
        Geometry::Sphere { radius_m } => positive(radius_m),
    };
    if !ok {
        return Err(RobotError::urdf(element, "geometry dimensions must be positive and finite"));
    }
    Ok(out)
}

impl ArmModel {
    /// The project's IRB 1200 with its camera.
    pub fn irb1200() -> Self {
        Self::from_urdf_str(IRB1200_URDF).expect("the embedded URDF is valid (tested)")
    }

    /// Loads and validates a URDF file.
    pub fn from_urdf_file(path: &Path) -> Result<Self, RobotError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| RobotError::Io { path: path.display().to_string(), message: e.to_string() })?;
        Self::from_urdf_str(&text)
    }

    /// Parses and validates URDF text.
    pub fn from_urdf_str(text: &str) -> Result<Self, RobotError> {
        let robot =
            urdf_rs::read_from_string(text).map_err(|e| RobotError::urdf("robot", format!("unreadable: {e}")))?;
        Self::from_robot(&robot)
    }

    fn from_robot(robot: &urdf_rs::Robot) -> Result<Self, RobotError> {
        if robot.links.is_empty() {
            return Err(RobotError::urdf("robot", "has no <link>"));
        }
        let mut index: HashMap<&str, usize> = HashMap::new();
        let mut links = Vec::new();
        for l in &robot.links {
            if index.insert(&l.name, links.len()).is_some() {
                return Err(RobotError::urdf(&format!("link {}", l.name), "is defined twice"));
            }
            let el = format!("link {}", l.name);
            let visuals = l
                .visual
                .iter()
                .map(|v| Ok(PlacedGeometry { origin: pose(&v.origin, &el)?, geometry: geometry(&v.geometry, &el)? }))
                .collect::<Result<Vec<_>, RobotError>>()?;
            let collisions = l
                .collision
                .iter()
                .map(|c| Ok(PlacedGeometry { origin: pose(&c.origin, &el)?, geometry: geometry(&c.geometry, &el)? }))
                .collect::<Result<Vec<_>, RobotError>>()?;
            links.push(Link { name: l.name.clone(), visuals, collisions });
        }
        let mut parent_joint: Vec<Option<usize>> = vec![None; links.len()];
        let mut raw_joints = Vec::new();
        let mut names = std::collections::HashSet::new();
        for (ji, j) in robot.joints.iter().enumerate() {
            let el = format!("joint {}", j.name);
            if !names.insert(j.name.as_str()) {
                return Err(RobotError::urdf(&el, "is defined twice"));
            }
            let parent = *index
                .get(j.parent.link.as_str())
                .ok_or_else(|| RobotError::urdf(&el, format!("parent link {:?} does not exist", j.parent.link)))?;
            let child = *index
                .get(j.child.link.as_str())
                .ok_or_else(|| RobotError::urdf(&el, format!("child link {:?} does not exist", j.child.link)))?;
            if let Some(other) = parent_joint[child] {
                return Err(RobotError::urdf(
                    &el,
                    format!("link {:?} already has parent joint {}", j.child.link, robot.joints[other].name),
                ));
            }
            parent_joint[child] = Some(ji);
            let origin = pose(&j.origin, &el)?;
            let revolute = match j.joint_type {
                urdf_rs::JointType::Fixed => false,
                urdf_rs::JointType::Revolute => true,
                ref other => {
                    return Err(RobotError::urdf(
                        &el,
                        format!("type {other:?} is not supported (revolute or fixed only)"),
                    ))
                }
            };
            raw_joints.push((j, parent, child, origin, revolute));
        }
        let roots: Vec<usize> = (0..links.len()).filter(|l| parent_joint[*l].is_none()).collect();
        if roots.len() != 1 {
            let names: Vec<&str> = roots.iter().map(|r| links[*r].name.as_str()).collect();
            return Err(RobotError::urdf("robot", format!("needs exactly one root link, found {names:?}")));
        }
        let root = roots[0];
        // Order joints parent-before-child by walking down from the root (also finds cycles:
        // a link on a cycle is never reached).
        let mut order = Vec::new();
        let mut stack = vec![root];
        while let Some(l) = stack.pop() {
            for (ji, rj) in raw_joints.iter().enumerate() {
                if rj.1 == l {
                    order.push(ji);
                    stack.push(rj.2);
                }
            }
        }
        if order.len() != raw_joints.len() {
            return Err(RobotError::urdf("robot", "the joints form a cycle or a disconnected part"));
        }
        let camera_link = *index
            .get(CAMERA_FRAME)
            .ok_or_else(|| RobotError::urdf("robot", format!("has no link named {CAMERA_FRAME:?}")))?;
        // The path root → camera decides the actuated joints.
        let mut path = Vec::new();
        let mut l = camera_link;
        while let Some(ji) = parent_joint[l] {
            path.push(ji);
            l = raw_joints[ji].1;
        }
        path.reverse();
        let actuated_raw: Vec<usize> = path.iter().copied().filter(|ji| raw_joints[*ji].4).collect();
        if actuated_raw.len() != DOF {
            return Err(RobotError::urdf(
                "robot",
                format!(
                    "needs {DOF} revolute joints between the root and {CAMERA_FRAME}, found {}",
                    actuated_raw.len()
                ),
            ));
        }
        for (ji, rj) in raw_joints.iter().enumerate() {
            if rj.4 && !actuated_raw.contains(&ji) {
                return Err(RobotError::urdf(
                    &format!("joint {}", rj.0.name),
                    format!("is revolute but not on the path to {CAMERA_FRAME}"),
                ));
            }
        }
        let mut limits = [JointLimits { lower_rad: 0.0, upper_rad: 0.0, velocity_rad_s: 0.0 }; DOF];
        let mut joint_names = Vec::new();
        let mut actuated_links = [0; DOF];
        for (k, ji) in actuated_raw.iter().enumerate() {
            let j = raw_joints[*ji].0;
            let el = format!("joint {}", j.name);
            let lim = &j.limit;
            if !(lim.lower.is_finite() && lim.upper.is_finite() && lim.lower < lim.upper) {
                return Err(RobotError::urdf(&el, "<limit> needs finite lower < upper"));
            }
            if !(lim.velocity.is_finite() && lim.velocity > 0.0) {
                return Err(RobotError::urdf(&el, "<limit velocity> must be positive"));
            }
            limits[k] = JointLimits { lower_rad: lim.lower, upper_rad: lim.upper, velocity_rad_s: lim.velocity };
            joint_names.push(j.name.clone());
            actuated_links[k] = raw_joints[*ji].2;
        }
        // Remap link indices so the root is 0 and every link comes after its parent.
        let mut new_index = vec![usize::MAX; links.len()];
        new_index[root] = 0;
        for (next, ji) in (1..).zip(&order) {
            new_index[raw_joints[*ji].2] = next;
        }
        let mut new_links = vec![links[root].clone(); links.len()];
        for (old, l) in links.iter().enumerate() {
            new_links[new_index[old]] = l.clone();
        }
        let mut joints = Vec::new();
        for ji in &order {
            let (j, parent, child, origin, revolute) = &raw_joints[*ji];
            let motion = if *revolute {
                let el = format!("joint {}", j.name);
                let axis = Vector3::from(j.axis.xyz.0);
                if !finite3(&j.axis.xyz.0) || axis.norm() < 1e-9 {
                    return Err(RobotError::urdf(&el, "<axis xyz> must be a non-zero finite vector"));
                }
                let index = actuated_raw.iter().position(|a| a == ji).expect("revolute joints are actuated");
                JointMotion::Revolute { axis: Unit::new_normalize(axis), index }
            } else {
                JointMotion::Fixed
            };
            joints.push(Joint {
                name: j.name.clone(),
                parent: new_index[*parent],
                child: new_index[*child],
                origin: *origin,
                motion,
            });
        }
        Ok(Self {
            name: robot.name.clone(),
            links: new_links,
            joints,
            joint_names,
            limits,
            camera_link: new_index[camera_link],
            actuated_links: actuated_links.map(|l| new_index[l]),
        })
    }

    /// Index of a link by name.
    pub fn link_index(&self, name: &str) -> Option<usize> {
        self.links.iter().position(|l| l.name == name)
    }

    /// True when every joint is within its limits (1e-9 rad tolerance).
    pub fn within_limits(&self, q: &Joints) -> bool {
        q.iter().zip(&self.limits).all(|(x, l)| *x >= l.lower_rad - 1e-9 && *x <= l.upper_rad + 1e-9)
    }

    /// Pose of every link in the root frame for joint vector `q` (forward kinematics).
    pub fn link_poses(&self, q: &Joints) -> Vec<Isometry3<f64>> {
        let mut poses = vec![Isometry3::identity(); self.links.len()];
        for j in &self.joints {
            let mut p = poses[j.parent] * j.origin;
            if let JointMotion::Revolute { axis, index } = j.motion {
                p *= UnitQuaternion::from_axis_angle(&axis, q[index]);
            }
            poses[j.child] = p;
        }
        poses
    }

    /// Parent link of every link (model order; `None` for the root).
    pub fn parents(&self) -> Vec<Option<usize>> {
        let mut parents = vec![None; self.links.len()];
        for j in &self.joints {
            parents[j.child] = Some(j.parent);
        }
        parents
    }

    /// Pose of every link in its parent link's frame at joints `q` (the root's is the identity):
    /// the link-to-link transforms of the kinematic tree.
    pub fn local_poses(&self, q: &Joints) -> Vec<Isometry3<f64>> {
        let mut poses = vec![Isometry3::identity(); self.links.len()];
        for j in &self.joints {
            let mut p = j.origin;
            if let JointMotion::Revolute { axis, index } = j.motion {
                p *= UnitQuaternion::from_axis_angle(&axis, q[index]);
            }
            poses[j.child] = p;
        }
        poses
    }

    /// Pose of the camera's optical frame in the root frame.
    pub fn camera_pose(&self, q: &Joints) -> Isometry3<f64> {
        self.link_poses(q)[self.camera_link]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn local_poses_compose_to_the_world_poses() {
        let m = ArmModel::irb1200();
        let q = [0.3, -0.4, 0.5, 1.0, -0.7, 2.0];
        let (local, world, parents) = (m.local_poses(&q), m.link_poses(&q), m.parents());
        assert_eq!(parents.iter().filter(|p| p.is_none()).count(), 1, "one root");
        for l in 0..m.links.len() {
            let mut p = local[l];
            let mut at = parents[l];
            while let Some(up) = at {
                p = local[up] * p;
                at = parents[up];
            }
            assert!((p.translation.vector - world[l].translation.vector).norm() < 1e-12, "{}", m.links[l].name);
            assert!(p.rotation.angle_to(&world[l].rotation) < 1e-12);
        }
    }

    #[test]
    fn embedded_urdf_loads_with_six_joints_and_a_camera() {
        let m = ArmModel::irb1200();
        assert_eq!(m.joint_names, ["joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6"]);
        assert_eq!(m.links[0].name, "pedestal");
        assert_eq!(m.links[m.camera_link].name, CAMERA_FRAME);
        assert!((m.limits[2].lower_rad + 3.491).abs() < 1e-12);
        assert!((m.limits[5].velocity_rad_s - 10.472).abs() < 1e-12);
    }

    fn broken(from: &str, to: &str) -> String {
        let s = IRB1200_URDF.replacen(from, to, 1);
        assert_ne!(s, IRB1200_URDF, "the replacement must apply");
        ArmModel::from_urdf_str(&s).unwrap_err().to_string()
    }

    #[test]
    fn malformed_urdf_errors_name_the_element() {
        let e = broken(r#"<child link="link_3"/>"#, r#"<child link="link_33"/>"#);
        assert!(e.contains("joint joint_3") && e.contains("link_33"), "{e}");
        let e = broken(r#"<box size="0.13 0.12 0.11"/>"#, r#"<mesh filename="package://elbow.stl"/>"#);
        assert!(e.contains("link link_3") && e.contains("mesh"), "{e}");
        let e = broken(r#"velocity="4.189""#, r#"velocity="0""#);
        assert!(e.contains("joint joint_2") && e.contains("velocity"), "{e}");
        let e = broken(r#"lower="-2.269" upper="2.269""#, r#"lower="2.269" upper="-2.269""#);
        assert!(e.contains("joint joint_5"), "{e}");
        let e = broken(r#"name="joint_4" type="revolute""#, r#"name="joint_4" type="prismatic""#);
        assert!(e.contains("joint joint_4") && e.contains("not supported"), "{e}");
        let e = broken("camera_optical_frame\"/>\n\n", "camera_frame\"/>\n\n");
        assert!(e.contains("camera_optical_frame"), "{e}");
        let e = broken("<robot name", "<robt name");
        assert!(e.contains("unreadable"), "{e}");
        let e = broken(r#"<axis xyz="1 0 0"/>"#, r#"<axis xyz="0 0 0"/>"#);
        assert!(e.contains("joint joint_4") && e.contains("axis"), "{e}");
    }
}
