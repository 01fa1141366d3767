//! Node detection: the [`Detector`] trait and the [`SimulatedDetector`] standing in for the
//! paper's Mask R-CNN.
//!
//! A detector returns what a learned instance-segmentation model returns: instance masks with a
//! class and a score. A real model only needs `DetectorInput::frame.color`; the simulated one
//! also reads the ground-truth instance image and the scene to decide what a model would see.

use nalgebra::{Isometry3, Point3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use nbv_core::camera::CameraIntrinsics;
use nbv_core::class::NodeClass;
use nbv_core::detection::InstanceMask;

use crate::raycast::SceneRaycaster;
use crate::sensor::{RgbdFrame, NO_PART};
use crate::{ConfigError, SimError};

/// Everything a detector may look at for one frame.
pub struct DetectorInput<'a> {
    /// The rendered frame.
    pub frame: &'a RgbdFrame,
    /// Camera intrinsics.
    pub intrinsics: &'a CameraIntrinsics,
    /// Scene geometry (ground truth; a learned detector ignores it).
    pub scene: &'a SceneRaycaster,
    /// Every node's true visibility in the frame ([`node_visibility`]; ground truth).
    pub visibility: &'a [NodeVisibility],
    /// Index of the frame in the trial (for seeding).
    pub frame_index: u64,
}

/// A node detector.
pub trait Detector: Send + Sync + 'static {
    /// Short name for logs and recordings.
    fn name(&self) -> &str;
    /// Instance masks of the nodes found in the frame.
    fn detect(&mut self, input: &DetectorInput) -> Result<Vec<InstanceMask>, SimError>;
}

/// Parameters of the simulated detector.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimulatedDetectorParams {
    /// Minimum visible fraction of the node's unoccluded pixel area.
    pub min_visible_fraction: f64,
    /// Minimum number of visible pixels.
    pub min_pixels: usize,
    /// Probability of reporting the other node class.
    pub class_confusion: f64,
    /// Probability that a mask pixel on the mask's border is dropped.
    pub edge_drop_prob: f64,
    /// Probability that a pixel bordering the mask is added to it.
    pub edge_grow_prob: f64,
    /// Standard deviation of the score noise.
    pub score_noise: f64,
}

impl Default for SimulatedDetectorParams {
    fn default() -> Self {
        Self {
            min_visible_fraction: 0.4,
            min_pixels: 80,
            class_confusion: 0.05,
            edge_drop_prob: 0.3,
            edge_grow_prob: 0.3,
            score_noise: 0.03,
        }
    }
}

impl SimulatedDetectorParams {
    /// Checks ranges; the error names the field inside the detector's section.
    pub fn validate(&self) -> Result<(), ConfigError> {
        for (field, p) in [
            ("min_visible_fraction", self.min_visible_fraction),
            ("class_confusion", self.class_confusion),
            ("edge_drop_prob", self.edge_drop_prob),
            ("edge_grow_prob", self.edge_grow_prob),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return Err(ConfigError::new(field, format!("must lie in [0, 1], got {p}")));
            }
        }
        if !(self.score_noise >= 0.0 && self.score_noise.is_finite()) {
            return Err(ConfigError::new(
                "score_noise",
                format!("must be a finite number ≥ 0, got {}", self.score_noise),
            ));
        }
        Ok(())
    }

    /// Whether enough of a node is in sight for the detector to consider it: at least
    /// [`Self::min_pixels`] visible pixels and [`Self::min_visible_fraction`] of its unoccluded
    /// area (the noise it adds then decides the mask, not whether there is one).
    pub fn in_sight(&self, vis: &NodeVisibility) -> bool {
        vis.visible_pixels >= self.min_pixels && vis.fraction() >= self.min_visible_fraction
    }
}

/// A node's visibility in one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NodeVisibility {
    /// Node id.
    pub node: u32,
    /// Pixels showing the node in the frame.
    pub visible_pixels: usize,
    /// Pixels it would cover with nothing in front of it.
    pub unoccluded_pixels: usize,
}

impl NodeVisibility {
    /// visible / unoccluded (0 when it would not be in view at all).
    pub fn fraction(&self) -> f64 {
        if self.unoccluded_pixels == 0 {
            0.0
        } else {
            (self.visible_pixels as f64 / self.unoccluded_pixels as f64).min(1.0)
        }
    }
}

/// Counts, for every node, its visible and unoccluded pixels in `frame`.
pub fn node_visibility(
    frame: &RgbdFrame,
    intrinsics: &CameraIntrinsics,
    scene: &SceneRaycaster,
) -> Vec<NodeVisibility> {
    let pose: &Isometry3<f64> = &frame.pose;
    let mut visible = std::collections::HashMap::<u32, usize>::new();
    for &p in &frame.part {
        if p != NO_PART {
            if let Some(n) = scene.parts()[p as usize].node {
                *visible.entry(n).or_default() += 1;
            }
        }
    }
    scene
        .node_ids()
        .map(|node| NodeVisibility {
            node,
            visible_pixels: visible.get(&node).copied().unwrap_or(0),
            unoccluded_pixels: footprint(node, intrinsics, pose, scene)
                .map_or(0, |f| f.rays().filter(|ray| ray.unoccluded(scene, node, intrinsics)).count()),
        })
        .collect()
}

/// One node's visibility from `pose` without rendering a frame: a ray through every pixel of its
/// image footprint (the pixels [`node_visibility`] casts), the node seen at a pixel when the
/// scene's first surface there is the node's. It agrees with [`node_visibility`] on a rendered
/// frame but where the depth buffer and a ray disagree on a grazed edge (`sensor`'s test), and
/// costs the footprint's casts rather than a frame.
pub fn node_visibility_by_rays(
    node: u32,
    intrinsics: &CameraIntrinsics,
    pose: &Isometry3<f64>,
    scene: &SceneRaycaster,
) -> NodeVisibility {
    let (mut visible_pixels, mut unoccluded_pixels) = (0, 0);
    if let Some(f) = footprint(node, intrinsics, pose, scene) {
        let max_m = intrinsics.max_depth_m * 2.0;
        for ray in f.rays() {
            unoccluded_pixels += usize::from(ray.unoccluded(scene, node, intrinsics));
            let first = scene.cast(&ray.origin_m, &ray.dir, max_m);
            visible_pixels += usize::from(first.is_some_and(|hit| scene.parts()[hit.part as usize].node == Some(node)));
        }
    }
    NodeVisibility { node, visible_pixels, unoccluded_pixels }
}

/// The pixel box a node's projected vertices span, clamped to the image, and the camera whose
/// rays go through it.
struct Footprint {
    us: std::ops::RangeInclusive<usize>,
    vs: std::ops::RangeInclusive<usize>,
    intrinsics: CameraIntrinsics,
    rot: nalgebra::Matrix3<f64>,
    origin_m: nalgebra::Vector3<f64>,
}

/// A pixel's ray: from the camera's centre along the unit direction `dir` (world), `norm` the
/// length of K⁻¹(u, v, 1), so that a distance along it divided by `norm` is the pixel's depth.
struct PixelRay {
    origin_m: nalgebra::Vector3<f64>,
    dir: nalgebra::Vector3<f64>,
    norm: f64,
}

impl PixelRay {
    /// Whether the node alone, nothing in front, shows at this pixel within the depth range.
    fn unoccluded(&self, scene: &SceneRaycaster, node: u32, intrinsics: &CameraIntrinsics) -> bool {
        scene.cast_node(node, &self.origin_m, &self.dir, intrinsics.max_depth_m * 2.0).is_some_and(|t| {
            let z = t / self.norm;
            z >= intrinsics.min_depth_m && z <= intrinsics.max_depth_m
        })
    }
}

impl Footprint {
    /// The ray of every pixel of the box, row by row.
    fn rays(&self) -> impl Iterator<Item = PixelRay> + '_ {
        self.vs.clone().flat_map(move |v| {
            self.us.clone().map(move |u| {
                let ray = self.intrinsics.pixel_ray(u as f64, v as f64);
                let norm = ray.norm();
                PixelRay { origin_m: self.origin_m, dir: self.rot * (ray / norm), norm }
            })
        })
    }
}

/// A node's [`Footprint`] from `pose`; `None` when no vertex projects or the box lies wholly
/// outside the image.
fn footprint(
    node: u32,
    intrinsics: &CameraIntrinsics,
    pose: &Isometry3<f64>,
    scene: &SceneRaycaster,
) -> Option<Footprint> {
    let inv = pose.inverse();
    let (mut u0, mut v0, mut u1, mut v1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    let mut any = false;
    for v in scene.node_vertices(node) {
        let pc = (inv * Point3::from(v)).coords;
        if let Some((u, vv)) = intrinsics.project(&pc) {
            any = true;
            u0 = u0.min(u);
            v0 = v0.min(vv);
            u1 = u1.max(u);
            v1 = v1.max(vv);
        }
    }
    if !any || u1 < 0.0 || v1 < 0.0 || u0 >= intrinsics.width as f64 || v0 >= intrinsics.height as f64 {
        return None;
    }
    let clamp_u = |x: f64| x.clamp(0.0, intrinsics.width as f64 - 1.0) as usize;
    let clamp_v = |x: f64| x.clamp(0.0, intrinsics.height as f64 - 1.0) as usize;
    Some(Footprint {
        us: clamp_u(u0.floor())..=clamp_u(u1.ceil()),
        vs: clamp_v(v0.floor())..=clamp_v(v1.ceil()),
        intrinsics: *intrinsics,
        rot: pose.rotation.to_rotation_matrix().into_inner(),
        origin_m: pose.translation.vector,
    })
}

/// Simulated Mask R-CNN: detects a node when enough of it is visible, with a noisy score, a small
/// class-confusion probability and noisy mask edges, all seeded.
#[derive(Clone, Debug)]
pub struct SimulatedDetector {
    params: SimulatedDetectorParams,
    seed: u64,
}

impl SimulatedDetector {
    /// A detector with `params`, seeded by `seed`.
    pub fn new(params: SimulatedDetectorParams, seed: u64) -> Result<Self, SimError> {
        params.validate().map_err(|e| e.within("detector"))?;
        Ok(Self { params, seed })
    }
}

impl Detector for SimulatedDetector {
    fn name(&self) -> &str {
        "simulated-mask-rcnn"
    }

    fn detect(&mut self, input: &DetectorInput) -> Result<Vec<InstanceMask>, SimError> {
        let p = self.params;
        let frame = input.frame;
        let k = input.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        let mut rng = ChaCha8Rng::seed_from_u64(nbv_core::seed::detector_frame(self.seed, input.frame_index));
        let mut out = Vec::new();
        for vis in input.visibility {
            if !p.in_sight(vis) {
                continue;
            }
            let node_of = |px: usize| {
                let part = frame.part[px];
                part != NO_PART && input.scene.parts()[part as usize].node == Some(vis.node)
            };
            let class = input
                .scene
                .parts()
                .iter()
                .find(|pi| pi.node == Some(vis.node))
                .and_then(|pi| pi.kind.node_class())
                .unwrap_or(NodeClass::Fruit);
            // Only pixels of the node and their neighbours can be kept or sit on its border: scan
            // the node's bounding box grown by one pixel (row-major, as over the whole image, so
            // the random draws are the same).
            let (mut u0, mut u1, mut v0, mut v1) = (usize::MAX, 0, usize::MAX, 0);
            for px in (0..w * h).filter(|&px| node_of(px)) {
                let (u, v) = (px % w, px / w);
                (u0, u1, v0, v1) = (u0.min(u), u1.max(u), v0.min(v), v1.max(v));
            }
            let mut pixels = Vec::with_capacity(vis.visible_pixels);
            let box_pixels = (v0.saturating_sub(1)..=(v1 + 1).min(h - 1))
                .flat_map(|v| (u0.saturating_sub(1)..=(u1 + 1).min(w - 1)).map(move |u| v * w + u));
            for px in box_pixels {
                let inside = node_of(px);
                let (u, v) = (px % w, px / w);
                let neighbours = [(u.wrapping_sub(1), v), (u + 1, v), (u, v.wrapping_sub(1)), (u, v + 1)];
                let border = neighbours.iter().any(|&(a, b)| a < w && b < h && node_of(b * w + a) != inside);
                let keep = if !border {
                    inside
                } else if inside {
                    !rng.random_bool(p.edge_drop_prob)
                } else {
                    rng.random_bool(p.edge_grow_prob)
                };
                if keep {
                    pixels.push(px as u32);
                }
            }
            let confused = rng.random_bool(p.class_confusion);
            let noise: f64 = rng.random_range(-1.0..1.0) * p.score_noise * 1.7;
            let score = (0.6 + 0.35 * vis.fraction() + noise).clamp(0.05, 0.99);
            out.push(InstanceMask { class: if confused { class.other() } else { class }, score: score as f32, pixels });
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::*;
    use crate::plant::{MeshData, PartKind};

    /// Image size of the test frames.
    const W: usize = 40;
    const H: usize = 30;

    /// A scene of one leaf node (part 0) and one fruit node (part 1), and a frame in which the
    /// leaf node covers a `side` × `side` square of pixels at (5, 5).
    fn leaf_node_in_view(side: usize) -> (SceneRaycaster, RgbdFrame, CameraIntrinsics) {
        let cube = MeshData::cuboid(&Vector3::zeros(), &Vector3::repeat(0.01));
        let scene =
            SceneRaycaster::new([(PartKind::LeafNode, Some(0), &cube), (PartKind::FruitNode, Some(1), &cube)]).unwrap();
        let mut part = vec![NO_PART; W * H];
        for v in 5..5 + side {
            for u in 5..5 + side {
                part[v * W + u] = 0;
            }
        }
        let frame = RgbdFrame {
            color: vec![[0; 3]; W * H],
            depth: nbv_core::frame::DepthImage { width: W as u32, height: H as u32, depth_m: vec![0.5; W * H] },
            segmentation: vec![0; W * H],
            part,
            pose: Isometry3::identity(),
        };
        let intrinsics = CameraIntrinsics { width: W as u32, height: H as u32, ..CameraIntrinsics::default() };
        (scene, frame, intrinsics)
    }

    /// What the detector reports of node 0 seen with `visible` of its `unoccluded` pixels.
    fn detect(params: SimulatedDetectorParams, side: usize, unoccluded: usize, frame_index: u64) -> Vec<InstanceMask> {
        let (scene, frame, intrinsics) = leaf_node_in_view(side);
        let visibility = [NodeVisibility { node: 0, visible_pixels: side * side, unoccluded_pixels: unoccluded }];
        let input = DetectorInput {
            frame: &frame,
            intrinsics: &intrinsics,
            scene: &scene,
            visibility: &visibility,
            frame_index,
        };
        SimulatedDetector::new(params, 7).unwrap().detect(&input).unwrap()
    }

    /// A 4 cm leaf node 0.35 m in front of the camera, and an occluder plate in front of it
    /// covering it from `cover_from_m` (world y) on, rendered and counted both ways.
    fn half_hidden_node(cover_from_m: f64) -> (NodeVisibility, NodeVisibility) {
        let node = MeshData::cuboid(&Vector3::new(0.35, 0.0, 0.0), &Vector3::repeat(0.04));
        let plate = MeshData::cuboid(&Vector3::new(0.25, cover_from_m + 0.1, 0.0), &Vector3::new(0.002, 0.2, 0.2));
        let scene =
            SceneRaycaster::new([(PartKind::LeafNode, Some(0), &node), (PartKind::Occluder, None, &plate)]).unwrap();
        let k = CameraIntrinsics::realsense_l515();
        let pose = nbv_core::camera::Viewpoint::new(Vector3::zeros(), Vector3::new(1.0, 0.0, 0.0)).pose();
        let frame = crate::sensor::render_frame(&scene, &k, &pose, &crate::sensor::DepthNoise::NONE, 0);
        let rendered = node_visibility(&frame, &k, &scene)[0];
        (rendered, node_visibility_by_rays(0, &k, &pose, &scene))
    }

    /// Counting by rays gives a rendered frame's counts: the same unoccluded pixels, and the
    /// visible ones to the few where the depth buffer and a ray disagree on a grazed edge.
    #[test]
    fn a_nodes_visibility_by_rays_is_that_of_its_rendered_frame() {
        for (cover_from_m, visible) in [(1.0, 1.0), (0.0, 0.5), (-0.03, 0.0)] {
            let (rendered, rays) = half_hidden_node(cover_from_m);
            assert_eq!(rays.unoccluded_pixels, rendered.unoccluded_pixels, "plate from y = {cover_from_m}");
            assert!(rendered.unoccluded_pixels > 5000, "{rendered:?}");
            let edge = rendered.visible_pixels.abs_diff(rays.visible_pixels);
            assert!(edge <= 2 * 80, "{rendered:?} against {rays:?}: more than two edges' pixels apart");
            // The plate at y ≥ 0 leaves the half at y < 0 in sight (the camera's x points to −y).
            assert!((rays.fraction() - visible).abs() < 0.05, "plate from y = {cover_from_m}: {rays:?}");
        }
        let p = SimulatedDetectorParams::default();
        assert!(p.in_sight(&half_hidden_node(0.0).1) && !p.in_sight(&half_hidden_node(-0.03).1));
    }

    #[test]
    fn a_node_is_detected_only_when_enough_of_it_is_visible() {
        let p = SimulatedDetectorParams::default();
        // 100 visible pixels: 40 % of 250 is the threshold.
        assert_eq!(detect(p, 10, 250, 0).len(), 1, "exactly the minimum fraction");
        assert!(detect(p, 10, 251, 0).is_empty(), "just below it");
        assert_eq!(detect(p, 10, 100, 0).len(), 1, "wholly visible");
    }

    #[test]
    fn a_node_needs_the_minimum_number_of_pixels() {
        let p = SimulatedDetectorParams { min_pixels: 81, ..Default::default() };
        assert!(detect(p, 9, 81, 0).len() == 1, "81 pixels, wholly visible");
        assert!(detect(SimulatedDetectorParams { min_pixels: 82, ..p }, 9, 81, 0).is_empty(), "81 < 82");
    }

    #[test]
    fn masks_keep_the_interior_and_only_blur_the_border() {
        let p = SimulatedDetectorParams { edge_drop_prob: 1.0, edge_grow_prob: 0.0, ..Default::default() };
        let masks = detect(p, 10, 100, 0);
        // Every border pixel dropped, every interior one kept: the inner 8 × 8.
        assert_eq!(masks[0].pixels.len(), 64);
        assert!(masks[0]
            .pixels
            .iter()
            .all(|&px| (6..14).contains(&(px as usize % W)) && (6..14).contains(&(px as usize / W))));
        let grow = SimulatedDetectorParams { edge_drop_prob: 0.0, edge_grow_prob: 1.0, ..Default::default() };
        assert_eq!(detect(grow, 10, 100, 0)[0].pixels.len(), 100 + 4 * 10, "the ring of 4-neighbours added");
    }

    #[test]
    fn the_class_is_confused_at_the_configured_rate() {
        let p = SimulatedDetectorParams { class_confusion: 0.05, ..Default::default() };
        let n = 4000;
        let confused = (0..n).filter(|&f| detect(p, 10, 100, f)[0].class != NodeClass::Leaf).count() as f64 / n as f64;
        // Binomial standard error sqrt(0.05 · 0.95 / 4000) = 0.0034: within 3.5 of them.
        assert!((confused - 0.05).abs() < 0.012, "confusion rate {confused}");
        let never = SimulatedDetectorParams { class_confusion: 0.0, ..p };
        assert!((0..200).all(|f| detect(never, 10, 100, f)[0].class == NodeClass::Leaf));
    }

    #[test]
    fn the_score_rises_with_visibility_and_its_noise_has_the_configured_spread() {
        let p = SimulatedDetectorParams::default();
        let scores = |unoccluded: usize| -> Vec<f64> {
            (0..2000).map(|f| detect(p, 10, unoccluded, f)[0].score as f64).collect()
        };
        let stats = |s: &[f64]| {
            let mean = s.iter().sum::<f64>() / s.len() as f64;
            (mean, (s.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (s.len() - 1) as f64).sqrt())
        };
        let (full, half) = (scores(100), scores(200));
        let ((m_full, sd_full), (m_half, _)) = (stats(&full), stats(&half));
        // Mean 0.6 + 0.35 · visible fraction; standard errors of these means are below 0.001.
        assert!((m_full - 0.95).abs() < 0.003, "{m_full}");
        assert!((m_half - 0.775).abs() < 0.003, "{m_half}");
        // The noise is uniform on ±1.7 score_noise, so its standard deviation is 1.7 / √3 ≈ 0.98
        // score_noise (within 5 %).
        assert!((sd_full / p.score_noise - 1.7 / 3f64.sqrt()).abs() < 0.05, "sd {sd_full}");
        assert!(full.iter().all(|s| (s - 0.95).abs() <= 1.7 * p.score_noise + 1e-6));
        let quiet = SimulatedDetectorParams { score_noise: 0.0, ..p };
        assert!((0..50).all(|f| (detect(quiet, 10, 100, f)[0].score - 0.95).abs() < 1e-6));
    }
}
