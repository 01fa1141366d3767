//! The track stage: the node tracker over the [`TrackedNode`] entities.

use bevy::prelude::*;

use nbv_core::tracker::{update_tracks, Track, TrackerParams};

use crate::{DetectionsThisView, NbvSet, TrialWarning};

/// The track stage: joins each view's 3D detections to the tracked nodes, spawning a
/// [`TrackedNode`] for each track that starts, in [`NbvSet::Track`].
#[derive(Clone, Copy, Debug, Default)]
pub struct TrackPlugin {
    /// The tracker's gate, distance cap and measurement noise.
    pub params: TrackerParams,
}

impl Plugin for TrackPlugin {
    fn build(&self, app: &mut App) {
        app.insert_resource(TrackerSettings(self.params)).add_systems(Update, track.in_set(NbvSet::Track));
    }
}

/// The node tracker's settings: its gate, distance cap and measurement noise.
#[derive(Resource, Debug, Clone, Copy, Default)]
pub struct TrackerSettings(pub TrackerParams);

/// The tracked nodes, read as the tracker's tracks: what planners, the scan, the evaluation and
/// the recorder read ([`TrackedNode`] entities, the one copy of each track).
#[derive(bevy::ecs::system::SystemParam)]
pub struct TrackedNodes<'w, 's> {
    nodes: Query<'w, 's, &'static TrackedNode>,
}

impl TrackedNodes<'_, '_> {
    /// Every track, in id order (the order they started).
    pub fn tracks(&self) -> Vec<&Track> {
        sorted_tracks(self.nodes.iter())
    }
}

/// The tracks of a world's [`TrackedNode`] entities, in id order (for code holding the world,
/// such as a scan's report once the app has run).
pub fn tracks_in(world: &World) -> Vec<&Track> {
    match world.try_query::<&TrackedNode>() {
        Some(mut query) => sorted_tracks(query.iter(world)),
        None => Vec::new(),
    }
}

fn sorted_tracks<'a>(nodes: impl Iterator<Item = &'a TrackedNode>) -> Vec<&'a Track> {
    let mut tracks: Vec<&Track> = nodes.map(|n| &n.0).collect();
    tracks.sort_by_key(|t| t.id);
    tracks
}

/// Runs the node tracker on this view's detections over the [`TrackedNode`] entities: fuses
/// the detections into the tracks they join and spawns an entity for each track that starts.
/// This system owns the entities; the tracker never ends a track, so none is despawned.
pub(crate) fn track(
    settings: Res<TrackerSettings>,
    mut detections: ResMut<DetectionsThisView>,
    mut nodes: Query<&mut TrackedNode>,
    mut commands: Commands,
    mut warnings: MessageWriter<TrialWarning>,
) {
    let mut tracks: Vec<&mut Track> = nodes.iter_mut().map(|n| &mut n.into_inner().0).collect();
    tracks.sort_by_key(|t| t.id);
    match update_tracks(&settings.0, &mut tracks, &detections.localized) {
        Ok((ids, started)) => {
            detections.track_ids = ids;
            for track in started {
                commands.spawn((Name::new(format!("track {}", track.id)), TrackedNode(track)));
            }
        }
        Err(e) => {
            warnings.write(TrialWarning::Tracker(e));
        }
    }
}

/// A tracked node: the one copy of a track of the node tracker, owned by the track stage,
/// which spawns it when the track starts and fuses every detection that joins it.
#[derive(Component, Debug, Clone)]
pub struct TrackedNode(pub nbv_core::tracker::Track);
