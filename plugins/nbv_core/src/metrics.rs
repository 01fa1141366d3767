//! Evaluation metrics of paper §VI-B.

use std::collections::HashMap;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::grid::VoxelGrid;

/// Precision, recall and F1 of a reconstruction, each in [0, 1].
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct F1Score {
    /// Fraction of reconstructed points within the threshold of a ground-truth point.
    pub precision: f64,
    /// Fraction of ground-truth points within the threshold of a reconstructed point.
    pub recall: f64,
    /// Harmonic mean of precision and recall.
    pub f1: f64,
}

/// A uniform hash grid over points for radius queries.
struct PointIndex<'a> {
    cell: f64,
    buckets: HashMap<[i64; 3], Vec<usize>>,
    points: &'a [Vector3<f64>],
}

impl<'a> PointIndex<'a> {
    fn new(points: &'a [Vector3<f64>], cell: f64) -> Self {
        let mut buckets: HashMap<[i64; 3], Vec<usize>> = HashMap::new();
        for (i, p) in points.iter().enumerate() {
            buckets.entry(Self::key(p, cell)).or_default().push(i);
        }
        Self { cell, buckets, points }
    }

    fn key(p: &Vector3<f64>, cell: f64) -> [i64; 3] {
        [0, 1, 2].map(|k| (p[k] / cell).floor() as i64)
    }

    /// True when some indexed point lies within `radius` (≤ cell) of `q`.
    fn any_within(&self, q: &Vector3<f64>, radius: f64) -> bool {
        let c = Self::key(q, self.cell);
        let r2 = radius * radius;
        for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    if let Some(b) = self.buckets.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) {
                        if b.iter().any(|&i| (self.points[i] - q).norm_squared() <= r2) {
                            return true;
                        }
                    }
                }
            }
        }
        false
    }
}

/// Precision/recall/F1 between two point sets with a distance threshold in metres.
pub fn point_set_f1(reconstructed: &[Vector3<f64>], ground_truth: &[Vector3<f64>], threshold_m: f64) -> F1Score {
    if reconstructed.is_empty() || ground_truth.is_empty() {
        return F1Score::default();
    }
    let gt = PointIndex::new(ground_truth, threshold_m);
    let rec = PointIndex::new(reconstructed, threshold_m);
    let tp_rec = reconstructed.iter().filter(|p| gt.any_within(p, threshold_m)).count();
    let tp_gt = ground_truth.iter().filter(|p| rec.any_within(p, threshold_m)).count();
    let precision = tp_rec as f64 / reconstructed.len() as f64;
    let recall = tp_gt as f64 / ground_truth.len() as f64;
    let f1 = if precision + recall > 0.0 { 2.0 * precision * recall / (precision + recall) } else { 0.0 };
    F1Score { precision, recall, f1 }
}

/// F1 of the 3D node reconstruction (paper §VI-B2): occupied voxel centres (p_o > 0.5) inside the
/// cube of `edge_m` around the true node position against the ground-truth surface points in the
/// same cube, with a `threshold_m` match distance (paper: 6 cm cube, 2 mm).
pub fn reconstruction_f1(
    grid: &VoxelGrid,
    node_m: &Vector3<f64>,
    ground_truth_points: &[Vector3<f64>],
    edge_m: f64,
    threshold_m: f64,
) -> F1Score {
    let h = Vector3::repeat(edge_m / 2.0);
    let (lo, hi) = (node_m - h, node_m + h);
    let rec = grid.occupied_centres_in(&lo, &hi, 0.5);
    let gt: Vec<Vector3<f64>> =
        ground_truth_points.iter().filter(|p| (0..3).all(|k| p[k] >= lo[k] && p[k] <= hi[k])).copied().collect();
    point_set_f1(&rec, &gt, threshold_m)
}

/// A node counts as detected when a track lies within `radius_m` of it with the right class
/// (paper: 2 cm).
pub fn node_detected(
    track_mean_m: &Vector3<f64>,
    track_class: crate::class::NodeClass,
    true_m: &Vector3<f64>,
    true_class: crate::class::NodeClass,
    radius_m: f64,
) -> bool {
    (track_mean_m - true_m).norm() <= radius_m && track_class == true_class
}

/// How well one true node was found by a scan's tracks.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NodeMatch {
    /// Distance from the node to the nearest track of its class, metres (`None`: no such track).
    pub error_m: Option<f64>,
    /// A track of its class lies within the detection radius ([`node_detected`]).
    pub found: bool,
}

/// Matches `nodes` (true position and class) against `tracks`: for each node, its nearest track
/// of the same class and whether that one lies within `radius_m`.
pub fn match_nodes(
    nodes: &[(Vector3<f64>, crate::class::NodeClass)],
    tracks: &[crate::tracker::Track],
    radius_m: f64,
) -> Vec<NodeMatch> {
    nodes
        .iter()
        .map(|(p, class)| {
            let error_m =
                tracks.iter().filter(|t| t.class() == *class).map(|t| (t.mean_m - p).norm()).min_by(f64::total_cmp);
            NodeMatch { error_m, found: error_m.is_some_and(|e| e <= radius_m) }
        })
        .collect()
}

/// Tracks that are no node of the plant: no node of the track's class lies within `radius_m`.
pub fn false_tracks(
    nodes: &[(Vector3<f64>, crate::class::NodeClass)],
    tracks: &[crate::tracker::Track],
    radius_m: f64,
) -> usize {
    tracks.iter().filter(|t| !nodes.iter().any(|(p, c)| node_detected(&t.mean_m, t.class(), p, *c, radius_m))).count()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f1_of_identical_and_shifted_sets() {
        let a: Vec<Vector3<f64>> = (0..100).map(|i| Vector3::new(i as f64 * 0.001, 0.0, 0.0)).collect();
        let s = point_set_f1(&a, &a, 0.002);
        assert_eq!(s.f1, 1.0);
        let far: Vec<Vector3<f64>> = a.iter().map(|p| p + Vector3::new(0.0, 0.01, 0.0)).collect();
        assert_eq!(point_set_f1(&a, &far, 0.002).f1, 0.0);
        let half: Vec<Vector3<f64>> = a[..50].to_vec();
        let s = point_set_f1(&half, &a, 0.0015);
        assert_eq!(s.precision, 1.0);
        assert!((s.recall - 51.0 / 100.0).abs() < 1e-12);
    }

    #[test]
    fn nodes_match_the_nearest_track_of_their_class() {
        use crate::class::NodeClass::{Fruit, Leaf};
        let track = |id: u32, x: f64, leaf: bool| crate::tracker::Track {
            id,
            mean_m: Vector3::new(x, 0.0, 0.0),
            covariance: nalgebra::Matrix3::identity() * 1e-6,
            votes: if leaf { [0, 3] } else { [3, 0] },
            updates: 3,
        };
        let nodes =
            [(Vector3::zeros(), Leaf), (Vector3::new(0.5, 0.0, 0.0), Fruit), (Vector3::new(1.0, 0.0, 0.0), Leaf)];
        // A leaf track 1 cm from node 0, a fruit track 3 cm from node 1, a leaf track far away.
        let tracks = [track(0, 0.01, true), track(1, 0.53, false), track(2, 3.0, true)];
        assert_eq!(Leaf.index(), 1, "votes are indexed by class");
        let m = match_nodes(&nodes, &tracks, 0.02);
        assert!(m[0].found && (m[0].error_m.unwrap() - 0.01).abs() < 1e-12);
        assert!(!m[1].found && (m[1].error_m.unwrap() - 0.03).abs() < 1e-12);
        assert!(!m[2].found && (m[2].error_m.unwrap() - 0.99).abs() < 1e-12);
        assert_eq!(false_tracks(&nodes, &tracks, 0.02), 2);
        assert!(match_nodes(&nodes, &[], 0.02).iter().all(|m| m.error_m.is_none() && !m.found));
    }
}
