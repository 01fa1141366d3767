//! The scene's geometry as one ray-castable BVH (parry), and its triangles
//! for the depth buffer.
//!
//! The sensor renders by depth-buffering [`SceneRaycaster::triangles`]; the BVH answers the
//! single rays (node visibility, the reference renderer `sensor::render_frame_by_rays`). One
//! triangle mesh holding every static part is far cheaper per ray than the collider broad phase,
//! and gives the triangle index, from which the part (and so the instance and class) follows.

use nalgebra::Vector3;
use nbv_core::convert::to_vec3;
use parry3d::math::Vector as PVec;
use parry3d::query::{Ray, RayCast};
use parry3d::shape::{FeatureId, TriMesh};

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

/// All static geometry merged into one BVH, plus per-node meshes for visibility tests.
pub struct SceneRaycaster {
    mesh: TriMesh,
    /// The BVH's triangles in world coordinates (metres), in the BVH's index order.
    triangles: Vec<[Vector3<f64>; 3]>,
    /// Unit normal of each triangle (zero for a degenerate one).
    triangle_normals: Vec<Vector3<f64>>,
    triangle_part: Vec<u32>,
    parts: Vec<PartInfo>,
    node_meshes: Vec<(u32, TriMesh)>,
}

/// One triangle mesh from several meshes (world coordinates).
pub(crate) fn build_trimesh(meshes: &[&MeshData]) -> Result<TriMesh, SimError> {
    let mut vertices: Vec<PVec> = Vec::new();
    let mut indices = Vec::new();
    for m in meshes {
        let base = vertices.len() as u32;
        vertices.extend(m.vertices.iter().map(to_vec3));
        indices.extend(m.triangles.iter().map(|t| [t[0] + base, t[1] + base, t[2] + base]));
    }
    TriMesh::new(vertices, indices).map_err(|e| SimError::Geometry(format!("cannot build triangle mesh: {e:?}")))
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
        let meshes: Vec<&MeshData> = parts.iter().map(|p| p.2).collect();
        let mesh = build_trimesh(&meshes)?;
        let triangles: Vec<[Vector3<f64>; 3]> =
            meshes.iter().flat_map(|m| m.triangles.iter().map(|t| t.map(|i| m.vertices[i as usize]))).collect();
        let triangle_normals = triangles
            .iter()
            .map(|t| (t[1] - t[0]).cross(&(t[2] - t[0])).try_normalize(0.0).unwrap_or_default())
            .collect();
        let mut node_ids: Vec<u32> = parts.iter().filter_map(|p| p.1).collect();
        node_ids.sort();
        node_ids.dedup();
        let mut node_meshes = Vec::new();
        for n in node_ids {
            let own: Vec<&MeshData> = parts.iter().filter(|p| p.1 == Some(n)).map(|p| p.2).collect();
            node_meshes.push((n, build_trimesh(&own)?));
        }
        Ok(Self {
            mesh,
            triangles,
            triangle_normals,
            triangle_part,
            parts: parts.iter().map(|p| PartInfo { kind: p.0, node: p.1 }).collect(),
            node_meshes,
        })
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

    /// Number of triangles in the BVH.
    pub fn triangle_count(&self) -> usize {
        self.triangle_part.len()
    }

    /// First surface along a unit ray within `max_m`.
    #[inline]
    pub fn cast(&self, origin: &Vector3<f64>, dir: &Vector3<f64>, max_m: f64) -> Option<RayHit> {
        let ray = Ray::new(to_vec3(origin), to_vec3(dir));
        let hit = self.mesh.cast_local_ray_and_get_normal(&ray, max_m as f32, true)?;
        let tri = match hit.feature {
            FeatureId::Face(i) => i as usize % self.triangle_part.len(),
            _ => 0,
        };
        let n = hit.normal;
        Some(RayHit {
            distance_m: hit.time_of_impact as f64,
            part: self.triangle_part[tri],
            normal: Vector3::new(n.x as f64, n.y as f64, n.z as f64),
        })
    }

    /// First hit on node `node`'s own triangles, ignoring everything else.
    pub fn cast_node(&self, node: u32, origin: &Vector3<f64>, dir: &Vector3<f64>, max_m: f64) -> Option<f64> {
        let mesh = &self.node_meshes.iter().find(|(n, _)| *n == node)?.1;
        let ray = Ray::new(to_vec3(origin), to_vec3(dir));
        mesh.cast_local_ray(&ray, max_m as f32, true).map(|t| t as f64)
    }

    /// Vertices of node `node`'s mesh (for projecting its extent).
    pub fn node_vertices(&self, node: u32) -> Vec<Vector3<f64>> {
        self.node_meshes
            .iter()
            .find(|(n, _)| *n == node)
            .map(|(_, m)| m.vertices().iter().map(|v| Vector3::new(v.x as f64, v.y as f64, v.z as f64)).collect())
            .unwrap_or_default()
    }

    /// Ids of all nodes with geometry.
    pub fn node_ids(&self) -> impl Iterator<Item = u32> + '_ {
        self.node_meshes.iter().map(|(n, _)| *n)
    }
}
