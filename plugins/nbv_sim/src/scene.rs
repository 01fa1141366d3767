//! The trial's scene in the Bevy world: the shared [`Scene`] resource and one entity per part
//! (with a rapier collider) and per node. The scene itself is built by [`nbv_scene::scene`],
//! re-exported here.

use bevy::prelude::*;
use bevy_rapier3d::prelude::Collider;

use nbv_core::class::NodeClass;

pub use nbv_scene::scene::*;

use crate::convert::to_vec3;
use crate::plant::PartKind;

/// The trial's scene, shared by every system that needs its truth or geometry (a resource;
/// field access reaches through to [`SceneTruth`]).
#[derive(Resource, Clone, Deref)]
pub struct Scene(pub std::sync::Arc<SceneTruth>);

/// A plant part or prop entity. Its geometry stays in the shared, immutable [`Scene`] (which the
/// ray caster and sensor read without Bevy), and the entity refers to it by index, as a
/// `Handle<Mesh>` refers into `Assets<Mesh>`: one copy of each mesh, and the entity carries what
/// the world's systems query (its kind, node and collider).
#[derive(Component, Debug, Clone, Copy)]
pub struct ScenePart {
    /// Index into [`SceneTruth::parts`].
    pub index: u32,
    /// What it is.
    pub kind: PartKind,
    /// The node it belongs to.
    pub node: Option<u32>,
}

/// A ground-truth node entity.
#[derive(Component, Debug, Clone, Copy)]
pub struct NodeMarker {
    /// Node id.
    pub id: u32,
    /// Its class.
    pub class: NodeClass,
    /// True for the trial's target node.
    pub is_target: bool,
}

/// Spawns one entity per part (with a trimesh collider when its mesh makes one) and per node.
pub fn spawn_scene(mut commands: Commands, truth: Res<Scene>) {
    for (index, part) in truth.parts.iter().enumerate() {
        let mut e = commands.spawn((
            Name::new(format!("{} {}", part.kind.label(), part.id)),
            ScenePart { index: index as u32, kind: part.kind, node: part.node },
            Transform::IDENTITY,
        ));
        let vertices: Vec<Vec3> = part.mesh.vertices.iter().map(to_vec3).collect();
        match Collider::trimesh(vertices, part.mesh.triangles.clone()) {
            Ok(c) => {
                e.insert(c);
            }
            Err(err) => warn!("part {} ({}) has no valid collider: {err:?}", part.id, part.kind.label()),
        }
    }
    for n in &truth.nodes {
        commands.spawn((
            Name::new(format!("node {}", n.id)),
            NodeMarker { id: n.id, class: n.class, is_target: n.id == truth.target.id },
            Transform::from_translation(to_vec3(&n.position_m)),
        ));
    }
}
