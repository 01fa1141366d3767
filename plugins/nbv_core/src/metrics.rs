//! Evaluation metrics of paper §VI-B.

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

/// A uniform grid of cells over points for radius queries: the points' indices sorted by cell,
/// and where each cell's run of them starts, over the box of cells the points occupy (a node's
/// 6 cm cube at 2 mm cells: 31³ cells). A query reads the cells around it by index, with no
/// hashing: the F1 metric runs it for every point of both sets at every view.
struct PointIndex<'a> {
    /// Cell edge, metres (at least the query radius).
    cell: f64,
    /// The lowest cell of the box, per axis.
    lo: [i64; 3],
    /// Cells of the box per axis.
    dims: [i64; 3],
    /// Per cell (x fastest), the first slot of `order` holding one of its points; one more slot
    /// at the end, so cell c's points are `order[start[c]..start[c + 1]]`.
    start: Vec<u32>,
    /// Point indices grouped by cell.
    order: Vec<u32>,
    points: &'a [Vector3<f64>],
}

/// At most this many cells per point (or 2¹⁸ in all, whichever is more) in a [`PointIndex`]: a
/// sparser set gets coarser cells (still at least the radius, so still exact), so the box never
/// costs far more than the points.
const CELLS_PER_POINT: usize = 8;

impl<'a> PointIndex<'a> {
    /// Indexes `points` (fewer than 2³² of them) in cells of edge `cell`, or coarser when their
    /// box of cells would be far larger than the set.
    fn new(points: &'a [Vector3<f64>], cell: f64) -> Self {
        if points.is_empty() {
            return Self { cell, lo: [0; 3], dims: [1; 3], start: vec![0; 2], order: Vec::new(), points };
        }
        let max_cells = (CELLS_PER_POINT * points.len()).max(1 << 18) as i64;
        let mut cell = cell;
        let (lo, dims) = loop {
            let (mut lo, mut hi) = ([i64::MAX; 3], [i64::MIN; 3]);
            for p in points {
                let k = Self::key(p, cell);
                for a in 0..3 {
                    lo[a] = lo[a].min(k[a]);
                    hi[a] = hi[a].max(k[a]);
                }
            }
            let dims: [i64; 3] = std::array::from_fn(|a| hi[a].saturating_sub(lo[a]).saturating_add(1));
            let cells = dims.iter().try_fold(1i64, |n, &d| n.checked_mul(d));
            if cells.is_some_and(|n| n <= max_cells) || !cell.is_finite() {
                break (lo, dims);
            }
            cell *= 2.0;
        };
        let cells = (dims[0] * dims[1] * dims[2]) as usize;
        let local = |p: &Vector3<f64>| {
            let k = Self::key(p, cell);
            ((k[0] - lo[0]) + dims[0] * ((k[1] - lo[1]) + dims[1] * (k[2] - lo[2]))) as usize
        };
        // A counting sort by cell: counts, their prefix sums, then each point into its slot.
        let mut start = vec![0u32; cells + 1];
        let slots: Vec<usize> = points.iter().map(local).collect();
        for &c in &slots {
            start[c + 1] += 1;
        }
        for c in 0..cells {
            start[c + 1] += start[c];
        }
        let mut next = start.clone();
        let mut order = vec![0u32; points.len()];
        for (i, &c) in slots.iter().enumerate() {
            order[next[c] as usize] = i as u32;
            next[c] += 1;
        }
        Self { cell, lo, dims, start, order, points }
    }

    fn key(p: &Vector3<f64>, cell: f64) -> [i64; 3] {
        [0, 1, 2].map(|k| (p[k] / cell).floor() as i64)
    }

    /// True when some indexed point lies within `radius` of `q`.
    fn any_within(&self, q: &Vector3<f64>, radius: f64) -> bool {
        let r2 = radius * radius;
        // The cells that q ± radius spans per axis (two per axis at most when the radius is the
        // cell edge), clipped to the box. The radius is widened far beyond any rounding, so every
        // point that passes the distance test below lies in one of them.
        let reach = radius * (1.0 + 1e-9);
        let span = |a: usize| {
            let from = ((q[a] - reach) / self.cell).floor() as i64 - self.lo[a];
            let to = ((q[a] + reach) / self.cell).floor() as i64 - self.lo[a];
            from.max(0)..=to.min(self.dims[a] - 1)
        };
        for z in span(2) {
            for y in span(1) {
                let row = self.dims[0] * (y + self.dims[1] * z);
                for x in span(0) {
                    let cell = (row + x) as usize;
                    let run = &self.order[self.start[cell] as usize..self.start[cell + 1] as usize];
                    if run.iter().any(|&i| (self.points[i as usize] - q).norm_squared() <= r2) {
                        return true;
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
pub fn match_nodes<T: std::borrow::Borrow<crate::tracker::Track>>(
    nodes: &[(Vector3<f64>, crate::class::NodeClass)],
    tracks: &[T],
    radius_m: f64,
) -> Vec<NodeMatch> {
    nodes
        .iter()
        .map(|(p, class)| {
            let error_m = tracks
                .iter()
                .map(|t| t.borrow())
                .filter(|t| t.class() == *class)
                .map(|t| (t.mean_m - p).norm())
                .min_by(f64::total_cmp);
            NodeMatch { error_m, found: error_m.is_some_and(|e| e <= radius_m) }
        })
        .collect()
}

/// Tracks that are no node of the plant: no node of the track's class lies within `radius_m`.
pub fn false_tracks<T: std::borrow::Borrow<crate::tracker::Track>>(
    nodes: &[(Vector3<f64>, crate::class::NodeClass)],
    tracks: &[T],
    radius_m: f64,
) -> usize {
    tracks
        .iter()
        .map(|t| t.borrow())
        .filter(|t| !nodes.iter().any(|(p, c)| node_detected(&t.mean_m, t.class(), p, *c, radius_m)))
        .count()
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

    /// The cell index answers every radius query as a search of all points does: on a node's
    /// cube of clustered points, on a sparse set spread over metres (whose box of cells is
    /// coarsened), and with no points at all.
    #[test]
    fn the_point_index_finds_what_a_search_of_every_point_finds() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut cloud = |n: usize, extent_m: f64| -> Vec<Vector3<f64>> {
            (0..n).map(|_| Vector3::from_fn(|_, _| rng.random_range(-extent_m..extent_m))).collect()
        };
        let radius = 0.002;
        for (points, queries) in [(cloud(3000, 0.03), cloud(4000, 0.035)), (cloud(50, 5.0), cloud(2000, 5.0))] {
            let index = PointIndex::new(&points, radius);
            let mut found = 0;
            for q in &queries {
                let brute = points.iter().any(|p| (p - q).norm_squared() <= radius * radius);
                assert_eq!(index.any_within(q, radius), brute, "query {q:?}");
                found += brute as usize;
            }
            // Every indexed point finds itself, including those a coarse cell holds with others.
            assert!(points.iter().all(|p| index.any_within(p, radius)));
            if points.len() > 1000 {
                assert!(found > 500 && found < 3500, "the clustered queries both hit and miss ({found} of 4000)");
            }
        }
        let cells = |points: &[Vector3<f64>]| PointIndex::new(points, radius).start.len() - 1;
        assert!(cells(&cloud(50, 5.0)) <= 1 << 18, "a sparse set's box is coarsened");
        assert!(!PointIndex::new(&[], radius).any_within(&Vector3::zeros(), radius));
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
        assert!(match_nodes::<crate::tracker::Track>(&nodes, &[], 0.02)
            .iter()
            .all(|m| m.error_m.is_none() && !m.found));
    }
}
