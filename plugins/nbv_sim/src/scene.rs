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

/// Spawns one entity per part (with its shape as a collider when it has triangles) and per node.
pub fn spawn_scene(mut commands: Commands, truth: Res<Scene>) {
    for (index, part) in truth.parts.iter().enumerate() {
        let mut e = commands.spawn((
            Name::new(format!("{} {}", part.kind.label(), part.id)),
            ScenePart { index: index as u32, kind: part.kind, node: part.node },
            Transform::IDENTITY,
        ));
        // The scene's own shape (an `Arc`), which the arm's obstacles share too. Every part with
        // triangles has one: the scene is not built otherwise.
        if let Some(shape) = &truth.shapes()[index] {
            e.insert(Collider::from(shape.clone()));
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{OccluderSide, TrialConfig};

    #[test]
    fn a_parts_collider_is_the_scenes_own_shape_not_a_copy() {
        let truth = SceneTruth::build(&TrialConfig::occlusion(Some(OccluderSide::Left))).unwrap();
        let scene = Scene(std::sync::Arc::new(truth));
        let mut app = App::new();
        app.insert_resource(scene.clone()).add_systems(Update, spawn_scene);
        app.update();
        let mut colliders = app.world_mut().query::<(&ScenePart, &Collider)>();
        let mut seen = 0;
        for (part, collider) in colliders.iter(app.world()) {
            let own = scene.shapes()[part.index as usize].as_ref().expect("a part with a collider has a shape");
            assert!(std::sync::Arc::ptr_eq(&collider.raw.0, &own.0), "part {} holds a copy", part.index);
            seen += 1;
        }
        // The target sphere and the occluder plate.
        assert_eq!(seen, scene.parts.len());
        assert_eq!(seen, 2);
        // The arm's obstacles are the same shapes again.
        let obstacles = scene.shapes_of(|_| true);
        assert!(obstacles.iter().zip(scene.shapes().iter().flatten()).all(|(a, b)| std::sync::Arc::ptr_eq(&a.0, &b.0)));
    }
}
