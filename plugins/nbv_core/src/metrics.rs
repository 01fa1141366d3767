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
}
