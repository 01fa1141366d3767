//! A whole-plant scan's pure parts: the frame log that builds any ROI's fine grid exactly from
//! every frame taken so far, the global sweep over the plant, and the local phase's node queue.
//!
//! # Why a frame log and one fine grid per ROI
//! The region a robot can see from the aisle is about 0.6 × 0.6 m across and 0.9 m high. At the
//! paper's 2 mm that is 40 M voxels, and the semantic channel (class and p_s), which the fine
//! grid keeps only inside its ROI box, would have to cover all of it. Instead the scan keeps a
//! coarse map of the whole region for the global phase and, for each node it visits, builds the
//! paper's grid (0.3 × 0.3 × 0.7 m at 2 mm around a 6 cm ROI) by fusing every logged frame into
//! it in the order they were taken. Fusion is a pure function of the frames and their order, so
//! that grid is bit for bit the one a trial would hold had it had that ROI from the first view:
//! the fusion stays exact and the utility and its gradient are the paper's, unchanged. The cost
//! is one re-fusion of the log per node, and about 2 MB of depth per logged frame.

use nalgebra::{Isometry3, Vector3};

use crate::camera::{CameraIntrinsics, Viewpoint};
use crate::frame::{DepthImage, PixelLabel};
use crate::fusion::fuse_depth;
use crate::grid::VoxelGrid;
use crate::tracker::Track;
use crate::CoreError;

/// One frame as fused: the camera pose, the depth and the node-labelled pixels.
#[derive(Clone, Debug)]
pub struct LoggedFrame {
    /// Camera-to-world pose of the frame.
    pub pose: Isometry3<f64>,
    /// The depth image, metres.
    pub depth: DepthImage,
    /// Pixels with a node label, as (pixel index, label); every other pixel is background.
    pub labels: Vec<(u32, PixelLabel)>,
}

/// Every frame of a scan, in the order it was fused.
#[derive(Clone, Debug)]
pub struct FrameLog {
    intrinsics: CameraIntrinsics,
    frames: Vec<LoggedFrame>,
}

impl FrameLog {
    /// An empty log for frames of a camera with `intrinsics`.
    pub fn new(intrinsics: CameraIntrinsics) -> Self {
        Self { intrinsics, frames: Vec::new() }
    }

    /// Appends a frame; `labels` has one entry per pixel (as [`fuse_depth`] takes them).
    pub fn push(&mut self, pose: Isometry3<f64>, depth: DepthImage, labels: &[PixelLabel]) -> Result<(), CoreError> {
        if depth.width != self.intrinsics.width || depth.height != self.intrinsics.height {
            return Err(CoreError::InvalidInput(format!(
                "logged depth is {}×{} but the camera is {}×{}",
                depth.width, depth.height, self.intrinsics.width, self.intrinsics.height
            )));
        }
        if labels.len() != depth.depth_m.len() {
            return Err(CoreError::InvalidInput("label image size differs from the depth image".into()));
        }
        let labels =
            labels.iter().enumerate().filter(|(_, l)| l.class.is_some()).map(|(i, l)| (i as u32, *l)).collect();
        self.frames.push(LoggedFrame { pose, depth, labels });
        Ok(())
    }

    /// The logged frames, oldest first.
    pub fn frames(&self) -> &[LoggedFrame] {
        &self.frames
    }

    /// Number of frames logged.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// True before the first frame.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Bytes held by the log.
    pub fn bytes(&self) -> usize {
        self.frames
            .iter()
            .map(|f| f.depth.depth_m.len() * 4 + f.labels.len() * std::mem::size_of::<(u32, PixelLabel)>())
            .sum()
    }

    /// Fuses every logged frame, oldest first, into `grid` (with their labels).
    pub fn replay_into(&self, grid: &mut VoxelGrid) -> Result<(), CoreError> {
        let mut labels = vec![PixelLabel::BACKGROUND; self.intrinsics.pixel_count()];
        for f in &self.frames {
            for &(i, l) in &f.labels {
                labels[i as usize] = l;
            }
            fuse_depth(grid, &self.intrinsics, &f.pose, &f.depth, Some(&labels))?;
            for &(i, _) in &f.labels {
                labels[i as usize] = PixelLabel::BACKGROUND;
            }
        }
        Ok(())
    }
}

/// The region a scan maps: an axis-aligned box in front of and around the stem, metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScanRegion {
    /// Lower corner, metres.
    pub min_m: Vector3<f64>,
    /// Upper corner, metres.
    pub max_m: Vector3<f64>,
}

impl ScanRegion {
    /// True when `p` lies inside the box (faces included).
    pub fn contains(&self, p: &Vector3<f64>) -> bool {
        (0..3).all(|k| p[k] >= self.min_m[k] && p[k] <= self.max_m[k])
    }

    /// Centre of the box.
    pub fn centre_m(&self) -> Vector3<f64> {
        (self.min_m + self.max_m) / 2.0
    }

    /// Edge lengths, metres.
    pub fn size_m(&self) -> Vector3<f64> {
        self.max_m - self.min_m
    }
}

/// `count` views of the region's y–z face from `standoff_m` in front of the plane x =
/// `plane_x_m`, each looking straight along +x, on a boustrophedon from the bottom row up.
///
/// Rows are spaced so that the views' footprints keep the camera's aspect: with `r` rows of
/// about `count / r` views, r = round(√(count · H / (W · a))), where W × H is the region's y–z
/// face and a the image's height-to-width field-of-view ratio. Rows hold ⌊count / r⌋ or one
/// more view, evenly spaced across the face.
pub fn sweep_views(
    region: &ScanRegion,
    plane_x_m: f64,
    standoff_m: f64,
    count: usize,
    intrinsics: &CameraIntrinsics,
) -> Vec<Viewpoint> {
    if count == 0 {
        return Vec::new();
    }
    let size = region.size_m();
    let aspect = (intrinsics.height as f64 / intrinsics.fy) / (intrinsics.width as f64 / intrinsics.fx);
    let rows = ((count as f64 * size.z / (size.y * aspect)).sqrt().round() as usize).clamp(1, count);
    let mut views = Vec::with_capacity(count);
    for r in 0..rows {
        // The first `count % rows` rows take one extra view.
        let in_row = count / rows + usize::from(r < count % rows);
        let z = region.min_m.z + (r as f64 + 0.5) * size.z / rows as f64;
        for c in 0..in_row {
            let c = if r % 2 == 0 { c } else { in_row - 1 - c };
            let y = region.min_m.y + (c as f64 + 0.5) * size.y / in_row as f64;
            let target = Vector3::new(plane_x_m, y, z);
            views.push(Viewpoint::new(target - Vector3::new(standoff_m, 0.0, 0.0), target));
        }
    }
    views
}

/// The candidate views of a global next-best-view step: for each of the `targets` points of
/// [`sweep_views`]'s lattice on the plane x = `plane_x_m`, the camera `standoff_m` from the point
/// looking at it straight along +x and turned about the vertical through the point by ±`yaw_deg`
/// (so a node behind a leaf can be seen past its edge), in the lattice's order, straight view
/// first. With `yaw_deg` = 0 only the straight views are returned.
pub fn global_candidates(
    region: &ScanRegion,
    plane_x_m: f64,
    standoff_m: f64,
    targets: usize,
    yaw_deg: f64,
    intrinsics: &CameraIntrinsics,
) -> Vec<Viewpoint> {
    let yaws: Vec<f64> = if yaw_deg == 0.0 { vec![0.0] } else { vec![0.0, yaw_deg, -yaw_deg] };
    sweep_views(region, plane_x_m, standoff_m, targets, intrinsics)
        .into_iter()
        .flat_map(|straight| {
            yaws.iter().map(move |yaw| {
                let (s, c) = yaw.to_radians().sin_cos();
                let target = straight.target_m;
                Viewpoint::new(target - Vector3::new(c * standoff_m, s * standoff_m, 0.0), target)
            })
        })
        .collect()
}

/// Views that look at `point` from each of `standoffs_m` (metres) along each direction turned from
/// +x (the aisle's view of the stem) by each of `yaws_deg` about the vertical and then each of
/// `pitches_deg` up (a positive pitch puts the camera below the point, looking up), in that
/// nesting order: the poses a whole-plant scan tries when it asks whether the arm can view a node
/// at all.
pub fn viewing_probes(
    point: &Vector3<f64>,
    standoffs_m: &[f64],
    yaws_deg: &[f64],
    pitches_deg: &[f64],
) -> Vec<Viewpoint> {
    let mut views = Vec::with_capacity(standoffs_m.len() * yaws_deg.len() * pitches_deg.len());
    for &standoff in standoffs_m {
        for yaw in yaws_deg {
            let (sy, cy) = yaw.to_radians().sin_cos();
            for pitch in pitches_deg {
                let (sp, cp) = pitch.to_radians().sin_cos();
                let along = Vector3::new(cp * cy, cp * sy, sp);
                views.push(Viewpoint::new(point - along * standoff, *point));
            }
        }
    }
    views
}

/// The next node of the local phase: of the tracks inside `region` that lie farther than
/// `visited_radius_m` from every ROI already visited, the one whose start camera (its mean plus
/// `start_offset_m`) is nearest the camera at `camera_m` (nearest neighbour keeps the arm's path
/// short); ties go to the older track.
pub fn next_node<'a, T: std::borrow::Borrow<Track>>(
    tracks: &'a [T],
    visited_m: &[Vector3<f64>],
    visited_radius_m: f64,
    region: &ScanRegion,
    camera_m: &Vector3<f64>,
    start_offset_m: &Vector3<f64>,
) -> Option<&'a Track> {
    tracks
        .iter()
        .map(|t| t.borrow())
        .filter(|t| region.contains(&t.mean_m))
        .filter(|t| visited_m.iter().all(|v| (v - t.mean_m).norm() > visited_radius_m))
        .min_by(|a, b| {
            let d = |t: &Track| (t.mean_m + start_offset_m - camera_m).norm();
            d(a).total_cmp(&d(b)).then(a.id.cmp(&b.id))
        })
}

/// Where untracked nodes may hide: points on the stem in the gaps between tracked nodes.
///
/// A tomato plant grows a node every internode along its stem, and every node's junction lies
/// on the stem axis. `nodes_m` are the tracked nodes (inside the band); their median spacing in
/// height (the lower median), clamped to `spacing_bounds_m`, is the internode length s. A gap of height g between
/// two neighbours holds round(g / s) − 1 evenly spaced points, and below the lowest and above
/// the highest node the points go on at s apart while they stay in `band_m`. Each point's x and
/// y are interpolated between its two neighbours (the nearest one's beyond the ends), so a
/// leaning stem is followed. No nodes, no points: without a track the stem is not known.
pub fn stem_gaps(nodes_m: &[Vector3<f64>], band_m: (f64, f64), spacing_bounds_m: (f64, f64)) -> Vec<Vector3<f64>> {
    let mut sorted: Vec<Vector3<f64>> = nodes_m.to_vec();
    sorted.sort_by(|a, b| a.z.total_cmp(&b.z));
    let (Some(lowest), Some(highest)) = (sorted.first().copied(), sorted.last().copied()) else {
        return Vec::new();
    };
    let mut steps: Vec<f64> = sorted.windows(2).map(|w| w[1].z - w[0].z).filter(|d| *d > 1e-9).collect();
    steps.sort_by(f64::total_cmp);
    let spacing = steps.get(steps.len().saturating_sub(1) / 2).copied().unwrap_or(spacing_bounds_m.1);
    let spacing = spacing.clamp(spacing_bounds_m.0, spacing_bounds_m.1);
    let mut points = Vec::new();
    let mut z = lowest.z - spacing;
    while z >= band_m.0 {
        points.push(Vector3::new(lowest.x, lowest.y, z));
        z -= spacing;
    }
    for w in sorted.windows(2) {
        let gap = w[1].z - w[0].z;
        let n = (gap / spacing).round() as usize;
        for i in 1..n {
            points.push(w[0] + (w[1] - w[0]) * (i as f64 / n as f64));
        }
    }
    let mut z = highest.z + spacing;
    while z <= band_m.1 {
        points.push(Vector3::new(highest.x, highest.y, z));
        z += spacing;
    }
    points
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn global_candidates_turn_each_lattice_view_about_its_point() {
        let region = ScanRegion { min_m: Vector3::new(0.35, -0.3, 0.55), max_m: Vector3::new(0.95, 0.3, 1.45) };
        let camera = CameraIntrinsics::realsense_l515();
        let straight = sweep_views(&region, 0.65, 0.45, 6, &camera);
        assert_eq!(global_candidates(&region, 0.65, 0.45, 6, 0.0, &camera), straight);
        let turned = global_candidates(&region, 0.65, 0.45, 6, 30.0, &camera);
        assert_eq!(turned.len(), 18);
        for (k, v) in turned.iter().enumerate() {
            let s = &straight[k / 3];
            assert_eq!(v.target_m, s.target_m, "every candidate looks at its lattice point");
            assert!(((v.camera_m - v.target_m).norm() - 0.45).abs() < 1e-12, "at the standoff");
            let along = (v.target_m - v.camera_m).normalize();
            let yaw = along.y.atan2(along.x).to_degrees();
            assert!((yaw - [0.0, 30.0, -30.0][k % 3]).abs() < 1e-9, "{k}: {yaw}");
            assert_eq!(v.camera_m.z, s.camera_m.z, "turned about the vertical");
        }
    }
    #[test]
    fn viewing_probes_look_at_the_point_from_each_standoff_and_turn() {
        let p = Vector3::new(0.65, 0.05, 1.2);
        let probes = viewing_probes(&p, &[0.35, 0.45], &[0.0, 40.0], &[0.0, 20.0, -20.0]);
        assert_eq!(probes.len(), 12);
        let straight = &probes[0];
        assert!((straight.camera_m - Vector3::new(0.30, 0.05, 1.2)).norm() < 1e-12, "{straight:?}");
        for (k, v) in probes.iter().enumerate() {
            assert_eq!(v.target_m, p);
            let standoff = [0.35, 0.45][k / 6];
            assert!(((v.camera_m - p).norm() - standoff).abs() < 1e-12);
            let along = (p - v.camera_m) / standoff;
            let yaw = along.y.atan2(along.x).to_degrees();
            let pitch = along.z.asin().to_degrees();
            assert!((yaw - [0.0, 40.0][k / 3 % 2]).abs() < 1e-9, "{k}: yaw {yaw}");
            assert!((pitch - [0.0, 20.0, -20.0][k % 3]).abs() < 1e-9, "{k}: pitch {pitch}");
        }
        // A positive pitch looks up at the point from below.
        assert!(probes[1].camera_m.z < p.z && probes[2].camera_m.z > p.z);
    }

    use crate::grid::{FusionParams, GridSpec, Roi};
    use nalgebra::Matrix3;

    fn region() -> ScanRegion {
        ScanRegion { min_m: Vector3::new(0.35, -0.3, 0.55), max_m: Vector3::new(0.95, 0.3, 1.45) }
    }

    #[test]
    fn sweeps_have_the_count_asked_and_cover_the_face() {
        let k = CameraIntrinsics::realsense_l515();
        for count in [1, 2, 5, 8, 9, 13, 24] {
            let v = sweep_views(&region(), 0.65, 0.45, count, &k);
            assert_eq!(v.len(), count);
            for view in &v {
                assert!((view.target_m.x - 0.65).abs() < 1e-12 && (view.camera_m.x - 0.20).abs() < 1e-12);
                assert!(region().contains(&Vector3::new(0.65, view.target_m.y, view.target_m.z)));
            }
        }
        // More views spread over more rows; the face's middle is the lone view's target.
        let one = sweep_views(&region(), 0.65, 0.45, 1, &k);
        assert!((one[0].target_m.y).abs() < 1e-12 && (one[0].target_m.z - 1.0).abs() < 1e-12);
        let rows = |n: usize| {
            let mut z: Vec<i64> =
                sweep_views(&region(), 0.65, 0.45, n, &k).iter().map(|v| (v.target_m.z * 1e6) as i64).collect();
            z.dedup();
            z.len()
        };
        assert!(rows(24) > rows(8) && rows(8) >= rows(2));
    }

    #[test]
    fn gaps_fall_between_nodes_an_internode_apart() {
        let at = |z: f64| Vector3::new(0.65, 0.01, z);
        // Nodes every 7 cm with the one at 0.84 missing, in a band from 0.55 to 1.0.
        let nodes = [at(0.63), at(0.70), at(0.77), at(0.91), at(0.98)];
        let gaps = stem_gaps(&nodes, (0.58, 1.0), (0.04, 0.15));
        assert_eq!(gaps.len(), 1, "{gaps:?}");
        assert!((gaps[0].z - 0.84).abs() < 1e-9 && (gaps[0].y - 0.01).abs() < 1e-12);
        // The band below the lowest node holds one more internode; above the highest, none.
        let gaps = stem_gaps(&nodes, (0.55, 1.0), (0.04, 0.15));
        assert_eq!(gaps.len(), 2);
        assert!(gaps.iter().any(|g| (g.z - 0.56).abs() < 1e-9));
        // A leaning stem: the gap's point lies on the line between its neighbours.
        let lean = [Vector3::new(0.60, 0.0, 0.6), Vector3::new(0.66, 0.0, 0.8), Vector3::new(0.69, 0.0, 0.9)];
        let gaps = stem_gaps(&lean, (0.6, 0.9), (0.04, 0.15));
        assert_eq!(gaps.len(), 1);
        assert!((gaps[0].x - 0.63).abs() < 1e-9 && (gaps[0].z - 0.7).abs() < 1e-9);
        assert!(stem_gaps(&[], (0.5, 1.5), (0.04, 0.15)).is_empty());
    }

    fn track(id: u32, at: Vector3<f64>) -> Track {
        Track { id, mean_m: at, covariance: Matrix3::identity() * 1e-6, votes: [1, 0], updates: 1 }
    }

    #[test]
    fn the_queue_takes_the_nearest_unvisited_node_in_the_region() {
        let tracks = [
            track(0, Vector3::new(0.65, 0.0, 1.0)),
            track(1, Vector3::new(0.65, 0.1, 0.8)),
            track(2, Vector3::new(0.65, 0.0, 2.0)), // above the region
            track(3, Vector3::new(0.65, 0.1, 0.81)),
        ];
        let offset = Vector3::new(-0.35, 0.0, 0.0);
        let cam = Vector3::new(0.3, 0.1, 0.8);
        let next = next_node(&tracks, &[], 0.03, &region(), &cam, &offset).unwrap();
        assert_eq!(next.id, 1);
        // Visiting node 1 also covers track 3, 1 cm away.
        let next = next_node(&tracks, &[tracks[1].mean_m], 0.03, &region(), &cam, &offset).unwrap();
        assert_eq!(next.id, 0);
        let visited = [tracks[1].mean_m, tracks[0].mean_m];
        assert!(next_node(&tracks, &visited, 0.03, &region(), &cam, &offset).is_none());
        // A node found late, during the visits, joins the queue and is visited next.
        let mut later = tracks.to_vec();
        later.push(track(4, Vector3::new(0.65, -0.05, 1.3)));
        assert_eq!(next_node(&later, &visited, 0.03, &region(), &cam, &offset).unwrap().id, 4);
    }

    #[test]
    fn replaying_the_log_gives_the_grid_fused_frame_by_frame() {
        let k = CameraIntrinsics::realsense_l515().downscaled(16);
        let roi = Roi { centre_m: Vector3::new(0.0, 0.0, 1.0), edge_m: 0.04 };
        let spec = GridSpec::centred(roi.centre_m, Vector3::new(0.1, 0.1, 0.1), 0.004).unwrap();
        let mut live = VoxelGrid::new(spec, roi, FusionParams::default()).unwrap();
        let mut log = FrameLog::new(k);
        for (i, y) in [-0.05, 0.0, 0.04].into_iter().enumerate() {
            let view = Viewpoint::new(Vector3::new(-0.3, y, 1.0), roi.centre_m);
            let mut depth = DepthImage::new(k.width, k.height);
            depth.depth_m.iter_mut().enumerate().for_each(|(p, d)| *d = 0.29 + 0.0001 * (p % 7) as f32);
            let labels: Vec<PixelLabel> = (0..k.pixel_count())
                .map(|p| {
                    if (p + i) % 5 == 0 {
                        PixelLabel { class: Some(crate::class::NodeClass::Leaf), score: 0.8 }
                    } else {
                        PixelLabel::BACKGROUND
                    }
                })
                .collect();
            fuse_depth(&mut live, &k, &view.pose(), &depth, Some(&labels)).unwrap();
            log.push(view.pose(), depth, &labels).unwrap();
        }
        let mut replayed = VoxelGrid::new(spec, roi, FusionParams::default()).unwrap();
        log.replay_into(&mut replayed).unwrap();
        assert_eq!(replayed.occupancy_raw(), live.occupancy_raw());
        for v in roi_voxels(&live) {
            let (a, b) = (live.semantic(v), replayed.semantic(v));
            assert_eq!((a.0, a.1.to_bits()), (b.0, b.1.to_bits()));
        }
        assert!(live.roi_coverage() > 0.0);
        assert_eq!(log.len(), 3);
        assert!(log.bytes() >= 3 * k.pixel_count() * 4);
    }

    fn roi_voxels(g: &VoxelGrid) -> Vec<[usize; 3]> {
        g.roi_box().iter().collect()
    }
}
