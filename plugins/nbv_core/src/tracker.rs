//! Tracking nodes over viewpoints with a Kalman filter per node (paper §IV-E).
//!
//! Each track holds a 3D Gaussian position and one vote count per class. The scene is static, so
//! prediction leaves the state unchanged. A detection's measurement covariance is elongated along
//! the viewing direction (see [`Detection3d::covariance`]).
//!
//! # Data association
//! For every (track, detection) pair the squared Mahalanobis distance
//! d² = (z − μ)ᵀ (Σ + R)⁻¹ (z − μ) is computed. Pairs with d² above the gate (default 11.34, the
//! 99 % quantile of χ² with 3 degrees of freedom) are discarded, as are pairs farther apart than
//! `max_distance_m`. The remaining pairs are assigned greedily by increasing d² (ties by track id,
//! then detection index), each track and detection at most once per frame. Unassigned detections
//! start new tracks. The class is not used for gating, because the detector confuses classes now
//! and then; the majority vote over all associated detections decides the label.

use std::borrow::Borrow;

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::class::NodeClass;
use crate::CoreError;

/// A detected node in 3D, as estimated from its mask and the depth image.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Detection3d {
    /// Mean of the masked points in metres (world frame).
    pub position_m: Vector3<f64>,
    /// Variance of the masked points along the viewing direction, in m².
    pub variance_along_view_m2: f64,
    /// Unit viewing direction from the camera to the node.
    pub view_dir: Vector3<f64>,
    /// Detected class.
    pub class: NodeClass,
    /// Detector confidence in [0, 1].
    pub score: f64,
}

impl Detection3d {
    /// Measurement covariance: the measured variance along the viewing direction and
    /// `lateral_sigma_m`² across it (depth noise dominates the error, paper §IV-A).
    pub fn covariance(&self, lateral_sigma_m: f64, min_sigma_m: f64) -> Matrix3<f64> {
        let d = self.view_dir.normalize();
        let along = self.variance_along_view_m2.max(min_sigma_m * min_sigma_m);
        let lateral = lateral_sigma_m * lateral_sigma_m;
        Matrix3::identity() * lateral + d * d.transpose() * (along - lateral)
    }
}

/// Tracker parameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrackerParams {
    /// Squared-Mahalanobis gate (χ²₃ 99 % = 11.34).
    pub gate_mahalanobis2: f64,
    /// Never associate a detection farther than this from a track, metres.
    pub max_distance_m: f64,
    /// Standard deviation across the viewing direction, metres.
    pub lateral_sigma_m: f64,
    /// Lower bound on the standard deviation along the viewing direction, metres.
    pub min_sigma_m: f64,
}

impl Default for TrackerParams {
    fn default() -> Self {
        Self { gate_mahalanobis2: 11.34, max_distance_m: 0.05, lateral_sigma_m: 0.003, min_sigma_m: 0.002 }
    }
}

/// One tracked node.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Track {
    /// Stable id, in creation order.
    pub id: u32,
    /// Mean position μ in metres.
    pub mean_m: Vector3<f64>,
    /// Covariance Σ in m².
    pub covariance: Matrix3<f64>,
    /// Votes per class, indexed by [`NodeClass::index`].
    pub votes: [u32; 2],
    /// Number of associated detections.
    pub updates: u32,
}

impl Track {
    /// Majority-vote class (ties go to the fruit node).
    pub fn class(&self) -> NodeClass {
        if self.votes[NodeClass::Leaf.index()] > self.votes[NodeClass::Fruit.index()] {
            NodeClass::Leaf
        } else {
            NodeClass::Fruit
        }
    }

    /// Positional standard deviation: √(trace Σ / 3), metres.
    pub fn sigma_m(&self) -> f64 {
        (self.covariance.trace() / 3.0).max(0.0).sqrt()
    }
}

/// A Kalman filter bank over all nodes seen so far, holding its tracks itself (for a caller
/// without a world; the simulation keeps each track on an entity and calls [`update_tracks`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct NodeTracker {
    params: TrackerParams,
    tracks: Vec<Track>,
}

impl NodeTracker {
    /// An empty tracker.
    pub fn new(params: TrackerParams) -> Self {
        Self { params, tracks: Vec::new() }
    }

    /// All tracks.
    pub fn tracks(&self) -> &[Track] {
        &self.tracks
    }

    /// Associates and fuses one frame of detections; returns the track id of each detection.
    pub fn update(&mut self, detections: &[Detection3d]) -> Result<Vec<u32>, CoreError> {
        let mut tracks: Vec<&mut Track> = self.tracks.iter_mut().collect();
        let (ids, started) = update_tracks(&self.params, &mut tracks, detections)?;
        self.tracks.extend(started);
        Ok(ids)
    }

    /// The track nearest to `expected_m` within `radius_m` (the target node's track).
    pub fn nearest(&self, expected_m: &Vector3<f64>, radius_m: f64) -> Option<&Track> {
        nearest(&self.tracks, expected_m, radius_m)
    }
}

/// Associates one frame of detections with `tracks` (ids 0..n, in id order) and fuses them
/// in place; returns the track id of each detection and the tracks the unassigned detections
/// start (ids n, n + 1, …), for the caller to keep. Nothing changes when a detection is not
/// finite.
pub fn update_tracks(
    params: &TrackerParams,
    tracks: &mut [&mut Track],
    detections: &[Detection3d],
) -> Result<(Vec<u32>, Vec<Track>), CoreError> {
    for d in detections {
        if !d.position_m.iter().all(|v| v.is_finite()) || !d.variance_along_view_m2.is_finite() {
            return Err(CoreError::InvalidInput(format!("detection is not finite: {d:?}")));
        }
    }
    let p = *params;
    let covs: Vec<Matrix3<f64>> = detections.iter().map(|d| d.covariance(p.lateral_sigma_m, p.min_sigma_m)).collect();
    let mut pairs = Vec::new();
    for (ti, t) in tracks.iter().enumerate() {
        for (di, d) in detections.iter().enumerate() {
            let r = d.position_m - t.mean_m;
            if r.norm() > p.max_distance_m {
                continue;
            }
            let Some(s_inv) = (t.covariance + covs[di]).try_inverse() else { continue };
            let m2 = (r.transpose() * s_inv * r)[0];
            if m2 <= p.gate_mahalanobis2 {
                pairs.push((m2, ti, di));
            }
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    let mut track_used = vec![false; tracks.len()];
    let mut assigned: Vec<Option<usize>> = vec![None; detections.len()];
    for (_, ti, di) in pairs {
        if !track_used[ti] && assigned[di].is_none() {
            track_used[ti] = true;
            assigned[di] = Some(ti);
        }
    }
    let mut ids = Vec::with_capacity(detections.len());
    let mut started = Vec::new();
    for (di, d) in detections.iter().enumerate() {
        let vote = d.class.index();
        match assigned[di] {
            Some(ti) => {
                let t = &mut *tracks[ti];
                // Kalman update with H = I: K = Σ (Σ + R)⁻¹.
                let s = t.covariance + covs[di];
                let k = t.covariance * s.try_inverse().unwrap_or_else(Matrix3::zeros);
                t.mean_m += k * (d.position_m - t.mean_m);
                let ik = Matrix3::identity() - k;
                // Joseph form keeps Σ symmetric positive definite.
                t.covariance = ik * t.covariance * ik.transpose() + k * covs[di] * k.transpose();
                t.votes[vote] += 1;
                t.updates += 1;
                ids.push(t.id);
            }
            None => {
                let id = (tracks.len() + started.len()) as u32;
                let mut votes = [0; 2];
                votes[vote] = 1;
                started.push(Track { id, mean_m: d.position_m, covariance: covs[di], votes, updates: 1 });
                ids.push(id);
            }
        }
    }
    Ok((ids, started))
}

/// Of `tracks`, the one nearest to `expected_m` within `radius_m` (ties to the older track).
pub fn nearest<'a, T: Borrow<Track>>(tracks: &'a [T], expected_m: &Vector3<f64>, radius_m: f64) -> Option<&'a Track> {
    tracks
        .iter()
        .map(|t| t.borrow())
        .map(|t| ((t.mean_m - expected_m).norm(), t))
        .filter(|(d, _)| *d <= radius_m)
        .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.id.cmp(&b.1.id)))
        .map(|(_, t)| t)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(p: [f64; 3], class: NodeClass) -> Detection3d {
        Detection3d {
            position_m: Vector3::from(p),
            variance_along_view_m2: 1e-4,
            view_dir: Vector3::x(),
            class,
            score: 0.9,
        }
    }

    #[test]
    fn repeated_detections_shrink_sigma_and_vote_the_label() {
        let mut t = NodeTracker::new(TrackerParams::default());
        t.update(&[det([0.0, 0.0, 0.0], NodeClass::Fruit)]).unwrap();
        let s0 = t.tracks()[0].sigma_m();
        t.update(&[det([0.002, 0.0, 0.0], NodeClass::Leaf)]).unwrap();
        t.update(&[det([0.001, 0.0, 0.0], NodeClass::Leaf)]).unwrap();
        assert_eq!(t.tracks().len(), 1);
        assert!(t.tracks()[0].sigma_m() < s0);
        assert_eq!(t.tracks()[0].class(), NodeClass::Leaf);
        assert!((t.tracks()[0].mean_m.x - 0.001).abs() < 1e-3);
    }

    #[test]
    fn distant_detections_start_new_tracks() {
        let mut t = NodeTracker::new(TrackerParams::default());
        t.update(&[det([0.0, 0.0, 0.0], NodeClass::Fruit), det([0.0, 0.1, 0.0], NodeClass::Leaf)]).unwrap();
        t.update(&[det([0.0, 0.0, 0.04], NodeClass::Fruit)]).unwrap();
        assert_eq!(t.tracks().len(), 3);
        assert_eq!(t.nearest(&Vector3::new(0.0, 0.09, 0.0), 0.02).unwrap().id, 1);
        assert!(t.nearest(&Vector3::new(0.5, 0.0, 0.0), 0.02).is_none());
    }

    #[test]
    fn one_detection_per_track_per_frame() {
        let mut t = NodeTracker::new(TrackerParams::default());
        t.update(&[det([0.0, 0.0, 0.0], NodeClass::Fruit)]).unwrap();
        let ids =
            t.update(&[det([0.001, 0.0, 0.0], NodeClass::Fruit), det([0.0015, 0.0, 0.0], NodeClass::Fruit)]).unwrap();
        assert_eq!(ids, vec![0, 1]);
    }
}
