//! A whole-plant scan's own entities in its recording: the active node's ROI, the tracks
//! queued for a visit and the ROI centres visited ([`paths`]), beside what every run records.

use bevy::prelude::*;
use nalgebra::Vector3;

use nbv_scan::ScanState;
use nbv_sim::{Perception, TrackedNodes, Trial, TrialLog};

use crate::Recorder;

/// Entity paths a scan adds to its recording.
pub mod paths {
    /// The active node's ROI cube (cleared during the sweep).
    pub const ROI: &str = "world/scan/roi";
    /// Tracks still queued for a visit (in the region, unvisited, σ above the settled bound).
    pub const QUEUE: &str = "world/scan/queue";
    /// ROI centres already visited.
    pub const VISITED: &str = "world/scan/visited";
}

/// Logs the active ROI, the queue and the visited nodes at each view.
pub(crate) fn record_scan(
    rec: Res<Recorder>,
    trial: Res<Trial>,
    state: Res<ScanState>,
    perception: Res<Perception>,
    tracked: TrackedNodes,
    log: Res<TrialLog>,
) {
    let s = &rec.stream;
    s.set_time_sequence("view", log.records.len().saturating_sub(1) as i64);
    let warn = |what: &str, r: rerun::RecordingStreamResult<()>| {
        if let Err(e) = r {
            warn!("scan recording: {what}: {e}");
        }
    };
    let f = |v: &Vector3<f64>| nbv_core::convert::to_vec3(v).to_array();
    match state.current() {
        Some(_) => {
            let roi = perception.grid.roi();
            let h = roi.edge_m as f32 / 2.0;
            warn(
                "roi",
                s.log(
                    paths::ROI,
                    &rerun::Boxes3D::from_centers_and_half_sizes([f(&roi.centre_m)], [[h, h, h]])
                        .with_colors([rerun::Color::from_rgb(255, 120, 0)]),
                ),
            );
        }
        None => warn("roi", s.log(paths::ROI, &rerun::Clear::flat())),
    }
    // The supervisor's rule: a track within half an ROI edge of a visited centre is covered.
    let queued = state.queued(&tracked.tracks(), trial.0.roi_edge_m / 2.0);
    warn(
        "queue",
        s.log(
            paths::QUEUE,
            &rerun::Points3D::new(queued.iter().map(|t| f(&t.mean_m)))
                .with_labels(queued.iter().map(|t| format!("queued: track {}", t.id)))
                .with_colors([rerun::Color::from_rgb(255, 255, 255)])
                .with_radii([0.008f32]),
        ),
    );
    warn(
        "visited",
        s.log(
            paths::VISITED,
            &rerun::Points3D::new(state.visited_m().iter().map(f))
                .with_colors([rerun::Color::from_rgb(255, 120, 0)])
                .with_radii([0.006f32]),
        ),
    );
}
