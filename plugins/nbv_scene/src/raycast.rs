//! The scene's geometry held once: each part's triangle mesh as a parry shape, a tree of the
//! parts' boxes to cast rays through them, and the triangles in f64 for the depth buffer.
//!
//! The sensor renders by depth-buffering [`SceneRaycaster::triangles`], in f64 so that a depth
//! image does not depend on parry's f32. Single rays (node visibility, the reference renderer
//! `sensor::render_frame_by_rays`) descend the tree of part boxes, then the hit parts' own trees,
//! and the part hit gives the instance and class. The same shapes (`SharedShape` is an `Arc`)
//! are the rapier colliders and the arm's obstacles, so no copy of the scene's triangles is kept
//! for casting, for contacts or for motion checks.

use nalgebra::Vector3;
use nbv_core::convert::to_vec3;
use parry3d::bounding_volume::Aabb;
use parry3d::math::{Pose, Vector as PVec};
use parry3d::partitioning::{Bvh, BvhBuildStrategy};
use parry3d::query::Ray;
use parry3d::shape::{SharedShape, TriMesh};

use crate::plant::{MeshData, PartKind};
use crate::SimError;

/// One part as the ray caster knows it.
#[derive(Clone, Debug, PartialEq)]
pub struct PartInfo {
    /// What the part is.
    pub kind: PartKind,
    /// The node it belongs to, if any.
    pub node: Option<u32>,
}

/// What a ray hit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RayHit {
    /// Distance along the unit ray in metres.
    pub distance_m: f64,
    /// Index of the part hit.
    pub part: u32,
    /// Unit surface normal (world).
    pub normal: Vector3<f64>,
}

/// The scene's parts as shapes with a tree of their boxes for ray casts, and their triangles
/// for the depth buffer.
pub struct SceneRaycaster {
    /// Each part's triangle mesh (world coordinates), `None` for a part without triangles.
    shapes: Vec<Option<SharedShape>>,
    /// A tree of the boxes of the parts that have a shape; leaf `i` is part `boxed_parts[i]`.
    part_boxes: Bvh,
    boxed_parts: Vec<u32>,
    /// Every part's triangles in world coordinates (metres), part after part.
    triangles: Vec<[Vector3<f64>; 3]>,
    /// Unit normal of each triangle (zero for a degenerate one).
    triangle_normals: Vec<Vector3<f64>>,
    triangle_part: Vec<u32>,
    parts: Vec<PartInfo>,
    /// Each node's parts that have a shape, by node id (ascending).
    node_parts: Vec<(u32, Vec<u32>)>,
}

/// A part's triangle mesh (world coordinates) as parry's.
fn part_trimesh(mesh: &MeshData) -> Result<TriMesh, SimError> {
    let vertices: Vec<PVec> = mesh.vertices.iter().map(to_vec3).collect();
    TriMesh::new(vertices, mesh.triangles.clone())
        .map_err(|e| SimError::Geometry(format!("cannot build triangle mesh: {e:?}")))
}

impl SceneRaycaster {
    /// Builds the caster from parts given as (kind, node, mesh in world coordinates).
    pub fn new<'a>(parts: impl IntoIterator<Item = (PartKind, Option<u32>, &'a MeshData)>) -> Result<Self, SimError> {
        let parts: Vec<(PartKind, Option<u32>, &MeshData)> = parts.into_iter().collect();
        if parts.iter().all(|p| p.2.triangles.is_empty()) {
            return Err(SimError::Geometry("the scene has no triangles".into()));
        }
        let mut triangle_part = Vec::new();
        for (i, p) in parts.iter().enumerate() {
            triangle_part.extend(std::iter::repeat_n(i as u32, p.2.triangles.len()));
        }
        let shapes: Vec<Option<SharedShape>> = parts
            .iter()
            .map(|p| (!p.2.triangles.is_empty()).then(|| part_trimesh(p.2).map(SharedShape::new)).transpose())
            .collect::<Result<_, _>>()?;
        let boxed_parts: Vec<u32> = (0..parts.len() as u32).filter(|&i| shapes[i as usize].is_some()).collect();
        let boxes: Vec<Aabb> = boxed_parts
            .iter()
            .filter_map(|&i| shapes[i as usize].as_ref().map(|s| s.compute_aabb(&Pose::IDENTITY)))
            .collect();
        let triangles: Vec<[Vector3<f64>; 3]> =
            parts.iter().flat_map(|p| p.2.triangles.iter().map(|t| t.map(|i| p.2.vertices[i as usize]))).collect();
        let triangle_normals = triangles
            .iter()
            .map(|t| (t[1] - t[0]).cross(&(t[2] - t[0])).try_normalize(0.0).unwrap_or_default())
            .collect();
        let mut node_ids: Vec<u32> = parts.iter().filter_map(|p| p.1).collect();
        node_ids.sort();
        node_ids.dedup();
        let node_parts = node_ids
            .into_iter()
            .map(|n| (n, boxed_parts.iter().copied().filter(|&i| parts[i as usize].1 == Some(n)).collect()))
            .filter(|(_, own): &(u32, Vec<u32>)| !own.is_empty())
            .collect();
        Ok(Self {
            part_boxes: Bvh::from_leaves(BvhBuildStrategy::default(), &boxes),
            shapes,
            boxed_parts,
            triangles,
            triangle_normals,
            triangle_part,
            parts: parts.iter().map(|p| PartInfo { kind: p.0, node: p.1 }).collect(),
            node_parts,
        })
    }

    /// Each part's triangle mesh as a parry shape, index for index with [`Self::parts`] (`None`
    /// for a part without triangles): the scene's one copy of its geometry for ray casts,
    /// contacts and motion checks.
    pub fn shapes(&self) -> &[Option<SharedShape>] {
        &self.shapes
    }

    /// The shape of a part that has one.
    fn shape(&self, part: u32) -> &SharedShape {
        self.shapes[part as usize].as_ref().expect("a boxed or node part has a shape")
    }

    /// Metadata of every part, by part index.
    pub fn parts(&self) -> &[PartInfo] {
        &self.parts
    }

    /// Every triangle in world coordinates (metres), indexed like [`Self::triangle_part`].
    pub fn triangles(&self) -> &[[Vector3<f64>; 3]] {
        &self.triangles
    }

    /// Part index of triangle `triangle`.
    #[inline]
    pub fn triangle_part(&self, triangle: u32) -> u32 {
        self.triangle_part[triangle as usize]
    }

    /// Unit normal (world) of triangle `triangle`.
    #[inline]
    pub fn triangle_normal(&self, triangle: u32) -> Vector3<f64> {
        self.triangle_normals[triangle as usize]
    }

    /// Number of triangles in the scene.
    pub fn triangle_count(&self) -> usize {
        self.triangle_part.len()
    }

    /// First surface along a unit ray within `max_m`.
    #[inline]
    pub fn cast(&self, origin: &Vector3<f64>, dir: &Vector3<f64>, max_m: f64) -> Option<RayHit> {
        let ray = Ray::new(to_vec3(origin), to_vec3(dir));
        // Best first through the part boxes, each part's own tree searched within the best hit
        // so far: the nearest triangle of any part, as one tree of every triangle would find.
        let (leaf, hit) = self.part_boxes.find_best(
            max_m as f32,
            |node, best_so_far| node.cast_ray(&ray, best_so_far),
            |leaf, best_so_far| {
                self.shape(self.boxed_parts[leaf as usize]).cast_local_ray_and_get_normal(&ray, best_so_far, true)
            },
        )?;
        let n = hit.normal;
        Some(RayHit {
            distance_m: hit.time_of_impact as f64,
            part: self.boxed_parts[leaf as usize],
            normal: Vector3::new(n.x as f64, n.y as f64, n.z as f64),
        })
    }

    /// The parts of node `node` that have a shape.
    fn node_parts(&self, node: u32) -> &[u32] {
        self.node_parts.iter().find(|(n, _)| *n == node).map_or(&[], |(_, parts)| parts)
    }

    /// First hit on node `node`'s own triangles, ignoring everything else.
    pub fn cast_node(&self, node: u32, origin: &Vector3<f64>, dir: &Vector3<f64>, max_m: f64) -> Option<f64> {
        let ray = Ray::new(to_vec3(origin), to_vec3(dir));
        self.node_parts(node)
            .iter()
            .filter_map(|&p| self.shape(p).cast_local_ray(&ray, max_m as f32, true))
            .min_by(f32::total_cmp)
            .map(|t| t as f64)
    }

    /// Vertices of node `node`'s parts (for projecting its extent).
    pub fn node_vertices(&self, node: u32) -> Vec<Vector3<f64>> {
        self.node_parts(node)
            .iter()
            .filter_map(|&p| self.shape(p).as_trimesh())
            .flat_map(|m| m.vertices().iter().map(|v| Vector3::new(v.x as f64, v.y as f64, v.z as f64)))
            .collect()
    }

    /// Ids of all nodes with geometry.
    pub fn node_ids(&self) -> impl Iterator<Item = u32> + '_ {
        self.node_parts.iter().map(|(n, _)| *n)
    }
}
