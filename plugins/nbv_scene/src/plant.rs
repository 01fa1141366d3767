//! Procedural tomato plants as grown in greenhouses, with exact ground truth.
//!
//! Pure Rust (no Bevy): the scene plugin turns a [`PlantModel`] into entities and colliders.
//!
//! # Structure and dimensions
//! A plant is a main stem of internodes with, at each node, either a compound leaf (a *leaf node*,
//! where the petiole meets the stem) or a truss (a *fruit node*, where the peduncle meets the
//! stem). The numbers follow greenhouse tomato descriptions:
//! - stem diameter 10–15 mm; internodes 5–10 cm (Heuvelink, *Tomatoes*, CABI 2005, ch. 3:
//!   a new leaf every ~7 cm of stem in high-wire cultivation);
//! - compound leaves 35–50 cm long with 5–9 primary leaflets (pairs plus a terminal one) of about
//!   two fifths of the leaf's length and two intercalary leaflets between the pairs, 0.06–0.08 m² of
//!   leaf per full-grown leaf, the leaf shortening towards the apex (see `LeafShape` for the
//!   sources and the posture: old leaves arch over and hang in front of the nodes below);
//! - a truss after every three leaves once the plant is old enough, 3–6 fruits of 4–7 cm diameter
//!   on a 6–12 cm peduncle (round truss tomato);
//! - spiral phyllotaxis (137.5° between successive leaves), so leaves above and below a node
//!   overlap it from many directions.
//!
//! The node itself (the target of the paper) is modelled as a collar around the stem, 2.4 cm tall
//! and 15 % thicker than the stem, plus the first 2.5 cm of its petiole or peduncle: those
//! triangles belong to the node (its id and class), everything else to the plant part it is.
//!
//! Everything is deterministic from (preset, seed).

use nalgebra::{Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use nbv_core::class::NodeClass;

use crate::config::TargetNode;
use crate::SimError;

/// What a plant part (or scene prop) is. Its written name (`leaf_node`) is the variant's name in
/// snake case; its label (`leaf node`) is the strum message of the kinds whose label differs.
#[derive(
    Clone,
    Copy,
    Debug,
    PartialEq,
    Eq,
    Hash,
    Serialize,
    Deserialize,
    strum::EnumIter,
    strum::IntoStaticStr,
    strum::EnumMessage,
)]
#[strum(serialize_all = "snake_case")]
pub enum PartKind {
    /// The main stem.
    Stem,
    /// A leaf's petiole and rachis.
    Petiole,
    /// A leaflet blade.
    Leaflet,
    /// A truss's peduncle and pedicels.
    Peduncle,
    /// A fruit.
    Fruit,
    /// The junction of a truss with the stem (semantic class 0).
    #[strum(message = "fruit node")]
    FruitNode,
    /// The junction of a leaf with the stem (semantic class 1).
    #[strum(message = "leaf node")]
    LeafNode,
    /// The occlusion experiment's box.
    Occluder,
    /// The occlusion experiment's single target object (treated as a fruit node).
    #[strum(message = "target object")]
    TargetObject,
}

impl PartKind {
    /// True for the parts of a plant (false for the occlusion experiment's props).
    pub fn is_plant_part(self) -> bool {
        !matches!(self, PartKind::Occluder | PartKind::TargetObject)
    }

    /// Segmentation class id: the declaration order from 1 (0 is reserved for "no surface").
    pub fn segmentation_id(self) -> u16 {
        self as u16 + 1
    }

    /// The written name: objects in plant files (`leaf_node.3`) and the recording's entity
    /// paths (`world/scene/leaf_node`).
    pub fn name(self) -> &'static str {
        self.into()
    }

    /// Human-readable label (`leaf node`).
    pub fn label(self) -> &'static str {
        use strum::EnumMessage;
        self.get_message().unwrap_or_else(|| self.name())
    }

    /// Base colour (sRGB).
    pub fn color(self) -> [u8; 3] {
        match self {
            PartKind::Stem => [96, 140, 60],
            PartKind::Petiole => [110, 160, 70],
            PartKind::Leaflet => [50, 130, 45],
            PartKind::Peduncle => [120, 150, 70],
            PartKind::Fruit => [200, 40, 30],
            PartKind::FruitNode => [235, 190, 40],
            PartKind::LeafNode => [80, 200, 220],
            PartKind::Occluder => [150, 150, 160],
            PartKind::TargetObject => [240, 130, 30],
        }
    }

    /// Detector class of a node part; `None` for other parts. The occlusion experiment's target
    /// object counts as a fruit node.
    pub fn node_class(self) -> Option<NodeClass> {
        match self {
            PartKind::FruitNode | PartKind::TargetObject => Some(NodeClass::Fruit),
            PartKind::LeafNode => Some(NodeClass::Leaf),
            _ => None,
        }
    }
}

/// A triangle mesh in metres.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MeshData {
    /// Vertex positions in metres.
    pub vertices: Vec<Vector3<f64>>,
    /// Triangles as vertex indices.
    pub triangles: Vec<[u32; 3]>,
}

impl MeshData {
    fn add_vertex(&mut self, v: Vector3<f64>) -> u32 {
        self.vertices.push(v);
        self.vertices.len() as u32 - 1
    }

    /// Appends another mesh.
    pub fn append(&mut self, other: &MeshData) {
        let base = self.vertices.len() as u32;
        self.vertices.extend_from_slice(&other.vertices);
        self.triangles.extend(other.triangles.iter().map(|t| [t[0] + base, t[1] + base, t[2] + base]));
    }

    /// Total surface area in m².
    pub fn area_m2(&self) -> f64 {
        self.triangles.iter().map(|t| triangle_area(&self.vertices, t)).sum()
    }

    /// Applies a rigid transform: rotate about z by `yaw_rad`, then translate.
    pub fn transformed(&self, yaw_rad: f64, offset: &Vector3<f64>) -> MeshData {
        let r = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw_rad);
        MeshData { vertices: self.vertices.iter().map(|v| r * v + offset).collect(), triangles: self.triangles.clone() }
    }

    /// A tube along `path` with per-point radii and `sides` facets (open ends).
    pub fn tube(path: &[Vector3<f64>], radii: &[f64], sides: usize) -> MeshData {
        let mut m = MeshData::default();
        let n = path.len();
        let mut normal_ref = Vector3::x();
        for i in 0..n {
            let tangent = if i + 1 < n { path[i + 1] - path[i] } else { path[i] - path[i - 1] }.normalize();
            if normal_ref.cross(&tangent).norm() < 1e-3 {
                normal_ref = Vector3::y();
            }
            let a = tangent.cross(&normal_ref).normalize();
            let b = tangent.cross(&a);
            normal_ref = a;
            for s in 0..sides {
                let th = std::f64::consts::TAU * s as f64 / sides as f64;
                m.add_vertex(path[i] + (a * th.cos() + b * th.sin()) * radii[i]);
            }
        }
        for i in 0..n - 1 {
            for s in 0..sides {
                let s1 = (s + 1) % sides;
                let (p, q) = ((i * sides) as u32, ((i + 1) * sides) as u32);
                m.triangles.push([p + s as u32, q + s as u32, q + s1 as u32]);
                m.triangles.push([p + s as u32, q + s1 as u32, p + s1 as u32]);
            }
        }
        m
    }

    /// A UV sphere.
    pub fn sphere(centre: &Vector3<f64>, radius: f64, rings: usize, sectors: usize) -> MeshData {
        let mut m = MeshData::default();
        for r in 0..=rings {
            let phi = std::f64::consts::PI * r as f64 / rings as f64;
            for s in 0..sectors {
                let th = std::f64::consts::TAU * s as f64 / sectors as f64;
                m.add_vertex(centre + Vector3::new(phi.sin() * th.cos(), phi.sin() * th.sin(), phi.cos()) * radius);
            }
        }
        for r in 0..rings {
            for s in 0..sectors {
                let s1 = (s + 1) % sectors;
                let (a, b) = ((r * sectors) as u32, ((r + 1) * sectors) as u32);
                if r > 0 {
                    m.triangles.push([a + s as u32, b + s as u32, a + s1 as u32]);
                }
                if r + 1 < rings {
                    m.triangles.push([a + s1 as u32, b + s as u32, b + s1 as u32]);
                }
            }
        }
        m
    }

    /// An axis-aligned box.
    pub fn cuboid(centre: &Vector3<f64>, size: &Vector3<f64>) -> MeshData {
        let mut m = MeshData::default();
        let h = size / 2.0;
        for corner in nbv_core::geometry::box_corners(&(centre - h), &(centre + h)) {
            m.add_vertex(corner);
        }
        let faces = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
        for f in faces {
            m.triangles.push([f[0], f[1], f[2]]);
            m.triangles.push([f[0], f[2], f[3]]);
        }
        m
    }

    /// A curved elliptic blade: `length` along `axis` from `base`, `width` across, cupped.
    fn leaflet(base: &Vector3<f64>, axis: &Vector3<f64>, across: &Vector3<f64>, length: f64, width: f64) -> MeshData {
        let mut m = MeshData::default();
        let (nu, nv) = (6usize, 4usize);
        let up = axis.cross(across).normalize();
        for i in 0..=nu {
            let s = i as f64 / nu as f64;
            let half = 0.5 * width * (std::f64::consts::PI * s).sin().max(0.02);
            for j in 0..=nv {
                let t = j as f64 / nv as f64 * 2.0 - 1.0;
                let cup = 0.15 * width * t * t - 0.08 * length * s * s;
                m.add_vertex(base + axis * (length * s) + across * (half * t) + up * cup);
            }
        }
        for i in 0..nu {
            for j in 0..nv {
                let a = (i * (nv + 1) + j) as u32;
                let b = a + (nv + 1) as u32;
                m.triangles.push([a, b, b + 1]);
                m.triangles.push([a, b + 1, a + 1]);
            }
        }
        m
    }
}

fn triangle_area(v: &[Vector3<f64>], t: &[u32; 3]) -> f64 {
    0.5 * (v[t[1] as usize] - v[t[0] as usize]).cross(&(v[t[2] as usize] - v[t[0] as usize])).norm()
}

/// One plant part or scene prop with its mesh (world coordinates).
#[derive(Clone, Debug, PartialEq)]
pub struct PlantPart {
    /// Index of this part in the model.
    pub id: u32,
    /// What the part is.
    pub kind: PartKind,
    /// The node this part belongs to, for node parts.
    pub node: Option<u32>,
    /// Geometry in metres.
    pub mesh: MeshData,
}

/// Ground truth of one node.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NodeTruth {
    /// Node id (index in the model's node list, bottom to top).
    pub id: u32,
    /// Its class.
    pub class: NodeClass,
    /// Junction point on the stem axis, metres.
    pub position_m: Vector3<f64>,
    /// Start of the petiole/peduncle (equals `position_m`: the junction).
    pub branch_start_m: Vector3<f64>,
    /// Parts whose triangles belong to this node.
    pub part_ids: Vec<u32>,
}

/// A named growth stage.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlantPreset {
    /// Its name.
    pub name: PresetName,
    /// Growth stage 1–8.
    pub stage: u32,
    /// One-line description.
    pub description: &'static str,
}

/// The eight presets of increasing growth stage and complexity (like the paper's eight models).
pub const PRESETS: [PlantPreset; 8] = [
    PlantPreset { name: PresetName::Stage1, stage: 1, description: "young plant, 8 leaves, no truss" },
    PlantPreset { name: PresetName::Stage2, stage: 2, description: "10 nodes, first truss" },
    PlantPreset { name: PresetName::Stage3, stage: 3, description: "12 nodes, 2 trusses" },
    PlantPreset { name: PresetName::Stage4, stage: 4, description: "14 nodes, 3 trusses, full-size leaves" },
    PlantPreset { name: PresetName::Stage5, stage: 5, description: "16 nodes, 3 trusses, more fruits" },
    PlantPreset { name: PresetName::Stage6, stage: 6, description: "18 nodes, 4 trusses" },
    PlantPreset { name: PresetName::Stage7, stage: 7, description: "20 nodes, 5 trusses, 9-leaflet leaves" },
    PlantPreset { name: PresetName::Stage8, stage: 8, description: "22 nodes, 5 trusses, dense canopy" },
];

/// Which preset: the typed name that configurations, the CLI and the experiments use, written
/// `stage1` … `stage8`.
#[derive(
    Clone,
    Copy,
    Debug,
    PartialEq,
    Eq,
    Hash,
    PartialOrd,
    Ord,
    Serialize,
    Deserialize,
    strum::EnumIter,
    strum::IntoStaticStr,
)]
#[serde(rename_all = "lowercase")]
#[strum(serialize_all = "lowercase")]
pub enum PresetName {
    /// Growth stage 1, the youngest plant.
    Stage1,
    /// Growth stage 2.
    Stage2,
    /// Growth stage 3.
    Stage3,
    /// Growth stage 4.
    Stage4,
    /// Growth stage 5.
    Stage5,
    /// Growth stage 6.
    Stage6,
    /// Growth stage 7.
    Stage7,
    /// Growth stage 8, the densest canopy.
    Stage8,
}

impl PresetName {
    /// The preset this names.
    pub fn preset(self) -> PlantPreset {
        // Declared in the order of PRESETS.
        PRESETS[self as usize]
    }

    /// The name as written (`stage4`).
    pub fn name(self) -> &'static str {
        self.into()
    }
}

impl std::fmt::Display for PresetName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for PresetName {
    type Err = SimError;
    fn from_str(name: &str) -> Result<Self, SimError> {
        use strum::IntoEnumIterator;
        Self::iter().find(|p| p.name() == name).ok_or_else(|| {
            SimError::UnknownPreset(format!(
                "{name:?} (known: {})",
                Self::iter().map(Self::name).collect::<Vec<_>>().join(", ")
            ))
        })
    }
}

/// Looks a preset up by its written name.
pub fn preset(name: &str) -> Result<PlantPreset, SimError> {
    name.parse::<PresetName>().map(PresetName::preset)
}

/// A generated plant with its ground truth.
#[derive(Clone, Debug, PartialEq)]
pub struct PlantModel {
    /// Parts with world-coordinate meshes.
    pub parts: Vec<PlantPart>,
    /// Nodes bottom to top.
    pub nodes: Vec<NodeTruth>,
    /// Stem axis polyline (one point per node plus base and apex), metres.
    pub stem_axis: Vec<Vector3<f64>>,
    /// Stem radius at the base in metres (0 for a plant read from a mesh file).
    pub stem_radius_m: f64,
}

/// Stem base height above the floor (the lowest leaves were removed, as in de-leafed crops), m.
const FIRST_NODE_HEIGHT_M: f64 = 0.45;
/// Divergence between successive leaves of a spiral phyllotaxis, radians (137.5°).
const GOLDEN_ANGLE_RAD: f64 = 2.399_963_229_728_653;

/// The shape of one compound leaf, drawn per leaf.
///
/// Dimensions: a full-grown leaf of a high-wire crop is 35–50 cm long (Heuvelink, *Tomatoes*,
/// CABI 2005, ch. 3) and carries 5–9 primary leaflets (pairs and a terminal one) with smaller
/// intercalary leaflets between the pairs; the distal leaflets are the largest. The leaf area
/// follows from the canopy: a crop kept at a leaf area index of about 3 at 2.5 stems m⁻² with
/// 15–18 leaves per stem carries 0.06–0.08 m² per leaf (Heuvelink 2005, ch. 4), which primary
/// leaflets of 0.39–0.47 of the leaf's length give (a test checks the area). Posture: the
/// petiole leaves the stem steeply (55° on old leaves to 80° near the apex), the rachis arches
/// over so that the distal half of an old leaf hangs below its node, in front of the nodes
/// beneath it, and the leaflets stand at right angles to the rachis, pendant and turned about
/// their midrib (leaf epinasty), as in digitised greenhouse canopies (Sarlikioti et al. 2011,
/// Ann. Bot. 107:875). The first pair sits 8 % of the way along the rachis, after a short
/// bare petiole.
///
/// These shapes, not the sensor or the detector, set how much of a node's ROI view 0 sees
/// (`nbv scenes nodes` measures it: 49.5 % over the node protocol's 288 start views; paper 45 %).
struct LeafShape {
    /// Rachis length, metres.
    length_m: f64,
    /// Angle of the petiole above the horizontal where it leaves the stem, radians.
    elevation_rad: f64,
    /// How far the rachis arches down (tip height = length · (sin elevation − droop)).
    droop: f64,
    /// Pairs of primary leaflets.
    pairs: usize,
    /// Length of a mid-leaf primary leaflet, metres.
    leaflet_m: f64,
}

impl LeafShape {
    /// Draws the leaf at relative stem position `rel` (0 bottom, 1 apex) of a plant at `stage`.
    fn sample(rng: &mut ChaCha8Rng, stage: f64, rel: f64, leaflet_max: usize) -> Self {
        let length_m = rng.random_range(0.35..0.50) * (1.0 - 0.35 * rel.powi(2)) * (0.8 + 0.2 * stage.min(4.0) / 4.0);
        let elevation_rad = (55.0 + 25.0 * rel + rng.random_range(-8.0..8.0f64)).to_radians();
        let droop = 1.0 + 0.7 * (1.0 - rel) + rng.random_range(-0.15..0.15);
        let count = rng.random_range(5..=leaflet_max) | 1;
        let leaflet_m = length_m * rng.random_range(0.39..0.47);
        Self { length_m, elevation_rad, droop, pairs: (count - 1) / 2, leaflet_m }
    }

    /// The leaflet blades along the rachis `path` (from the node to the tip).
    fn blades(&self, rng: &mut ChaCha8Rng, path: &[Vector3<f64>]) -> Vec<MeshData> {
        let mut blades = Vec::new();
        let pairs = self.pairs.max(1);
        for k in 0..self.pairs {
            let s = 0.08 + 0.7 * k as f64 / pairs as f64;
            let at = point_along(path, s);
            let tangent = (point_along(path, (s + 0.02).min(1.0)) - at).normalize();
            let lateral = tangent.cross(&Vector3::z()).normalize();
            // Basal leaflets are smaller than distal ones.
            let size = self.leaflet_m * (0.75 + 0.4 * s);
            for side in [-1.0, 1.0] {
                // At right angles to the rachis and pendant: the blade points sideways and down.
                let out = (lateral * side + Vector3::z() * rng.random_range(-0.9..-0.2)).normalize();
                // Blades hang tilted about their midrib (44–94°), not flat.
                let across = tilt(
                    &out,
                    &out.cross(&Vector3::z()).normalize(),
                    rng.random_range(44f64..94.0).to_radians() * side,
                );
                let l = size * rng.random_range(0.85..1.1);
                blades.push(MeshData::leaflet(&at, &out, &across, l, 0.55 * l));
                // Two small intercalary leaflets between this pair and the next.
                for j in 1..=2 {
                    let mid = point_along(path, (s + j as f64 * 0.7 / (3.0 * pairs as f64)).min(0.95));
                    let small =
                        (lateral * side + tangent * 0.2 + Vector3::z() * rng.random_range(-0.5..0.1)).normalize();
                    let l2 = rng.random_range(0.3..0.4) * l;
                    let small_across = tilt(&small, &small.cross(&Vector3::z()).normalize(), 0.9 * side);
                    blades.push(MeshData::leaflet(&mid, &small, &small_across, l2, 0.55 * l2));
                }
            }
        }
        let tip = *path.last().expect("a rachis has points");
        let tangent = (tip - point_along(path, 0.97)).normalize();
        let across = tilt(&tangent, &tangent.cross(&Vector3::z()).normalize(), rng.random_range(-0.8..0.8));
        let l = self.leaflet_m * 1.15;
        blades.push(MeshData::leaflet(&tip, &tangent, &across, l, 0.5 * l));
        blades
    }
}

impl PlantModel {
    /// Grows the plant of `preset` from `seed`, its stem base at `base_m`, turned by `yaw_rad`.
    pub fn generate(preset: &PlantPreset, seed: u64, base_m: &Vector3<f64>, yaw_rad: f64) -> PlantModel {
        let mut rng = ChaCha8Rng::seed_from_u64(nbv_core::seed::plant(seed, preset.stage as u64));
        let stage = preset.stage as f64;
        let node_count = 6 + 2 * preset.stage as usize;
        let stem_radius = 0.005 + 0.0025 * (stage - 1.0) / 7.0;
        let first_truss = if preset.stage >= 2 { 5 } else { usize::MAX };
        let leaflet_max = if preset.stage >= 7 {
            9
        } else if preset.stage >= 4 {
            7
        } else {
            5
        };
        let mut parts: Vec<PlantPart> = Vec::new();
        let mut nodes = Vec::new();

        // Stem axis with a slight lateral wobble.
        let mut axis = vec![Vector3::new(0.0, 0.0, 0.0)];
        let mut z = FIRST_NODE_HEIGHT_M;
        let mut node_points = Vec::new();
        for _ in 0..node_count {
            let p = Vector3::new(rng.random_range(-0.006..0.006), rng.random_range(-0.006..0.006), z);
            node_points.push(p);
            axis.push(p);
            z += rng.random_range(0.05..0.10);
        }
        let apex = Vector3::new(0.0, 0.0, z - 0.02);
        axis.push(apex);
        let phase = rng.random_range(0.0..std::f64::consts::TAU);

        let push = |parts: &mut Vec<PlantPart>, kind, node, mesh: MeshData| {
            let id = parts.len() as u32;
            parts.push(PlantPart { id, kind, node, mesh });
            id
        };
        // Dense resampling so the tube bends smoothly through the wobble.
        let stem_path = resample(&axis, 0.02);
        let radii: Vec<f64> = stem_path.iter().map(|p| stem_radius * (1.0 - 0.4 * p.z / z.max(1e-3))).collect();
        push(&mut parts, PartKind::Stem, None, MeshData::tube(&stem_path, &radii, 10));

        for (i, &p) in node_points.iter().enumerate() {
            // Spiral phyllotaxis: each leaf turns ~137.5° from the one below (tomato's shoot
            // apex, Reinhardt et al. 2000, Plant Cell 12:507), with some scatter from training
            // the stem along its string.
            let azimuth = phase + i as f64 * GOLDEN_ANGLE_RAD + rng.random_range(-20f64..20.0).to_radians();
            let is_truss = i >= first_truss && (i - first_truss) % 3 == 0;
            let node_id = nodes.len() as u32;
            let (kind, class) =
                if is_truss { (PartKind::FruitNode, NodeClass::Fruit) } else { (PartKind::LeafNode, NodeClass::Leaf) };
            let horiz = Vector3::new(azimuth.cos(), azimuth.sin(), 0.0);
            let local_r = stem_radius * (1.0 - 0.4 * p.z / z.max(1e-3));
            // The node collar.
            let collar = MeshData::tube(
                &[p - Vector3::z() * 0.012, p, p + Vector3::z() * 0.012],
                &[local_r * 1.15, local_r * 1.3, local_r * 1.15],
                10,
            );
            let mut node_mesh = collar;
            let mut node_part_ids = Vec::new();
            // Relative position along the stem: leaves near the apex are younger, shorter and
            // more upright; older ones lower down spread and hang.
            let rel = i as f64 / (node_count.max(2) - 1) as f64;
            if is_truss {
                let len = rng.random_range(0.06..0.12);
                let dir = (horiz + Vector3::new(0.0, 0.0, rng.random_range(-0.45..-0.15))).normalize();
                let path: Vec<Vector3<f64>> = (0..=8)
                    .map(|k| {
                        let s = k as f64 / 8.0 * len;
                        p + dir * s - Vector3::z() * (0.4 * s * s / len)
                    })
                    .collect();
                let (base_path, rest_path) = split_path(&path, 0.025);
                node_mesh.append(&MeshData::tube(&base_path, &vec![0.0035; base_path.len()], 6));
                let mut ped = MeshData::tube(&rest_path, &vec![0.003; rest_path.len()], 6);
                let fruits = (3 + (stage as usize) / 2).min(6);
                let fruit_parts: Vec<MeshData> = (0..fruits)
                    .map(|f| {
                        let s = 0.35 + 0.65 * f as f64 / fruits as f64;
                        let at = point_along(&path, s);
                        let radius = rng.random_range(0.02..0.035);
                        let side =
                            Rotation3::from_axis_angle(&Vector3::z_axis(), if f % 2 == 0 { 0.9 } else { -0.9 }) * horiz;
                        let hang = at + side * (radius * 0.6) - Vector3::z() * (radius + 0.012);
                        ped.append(&MeshData::tube(&[at, hang + Vector3::z() * radius], &[0.0015, 0.0015], 4));
                        MeshData::sphere(&hang, radius, 8, 12)
                    })
                    .collect();
                push(&mut parts, PartKind::Peduncle, None, ped);
                for f in fruit_parts {
                    push(&mut parts, PartKind::Fruit, None, f);
                }
            } else {
                let leaf = LeafShape::sample(&mut rng, stage, rel, leaflet_max);
                let path: Vec<Vector3<f64>> = (0..=16)
                    .map(|k| {
                        let s = k as f64 / 16.0;
                        p + horiz * (leaf.length_m * s * leaf.elevation_rad.cos())
                            + Vector3::z() * (leaf.length_m * (s * leaf.elevation_rad.sin() - leaf.droop * s * s))
                    })
                    .collect();
                let (base_path, rest_path) = split_path(&path, 0.025);
                node_mesh.append(&MeshData::tube(&base_path, &vec![0.0035; base_path.len()], 6));
                let radii: Vec<f64> =
                    (0..rest_path.len()).map(|k| 0.0032 - 0.0015 * k as f64 / rest_path.len() as f64).collect();
                push(&mut parts, PartKind::Petiole, None, MeshData::tube(&rest_path, &radii, 6));
                for blade in leaf.blades(&mut rng, &path) {
                    push(&mut parts, PartKind::Leaflet, None, blade);
                }
            }
            node_part_ids.push(push(&mut parts, kind, Some(node_id), node_mesh));
            nodes.push(NodeTruth { id: node_id, class, position_m: p, branch_start_m: p, part_ids: node_part_ids });
        }

        // Vertices as `f32` values, as a mesh file stores them: a preset written to glTF and read
        // back is then the same plant to the last bit.
        for part in &mut parts {
            part.mesh.vertices.iter_mut().for_each(|v| *v = v.map(|x| x as f32 as f64));
        }
        let mut model = PlantModel { parts, nodes, stem_axis: axis, stem_radius_m: stem_radius };
        model.place(base_m, yaw_rad);
        model
    }

    /// A plant from its parts and nodes (read from a mesh file), stem base at the origin: the
    /// stem axis is taken through the node junctions and the stem radius is unknown (0).
    pub fn from_parts(parts: Vec<PlantPart>, nodes: Vec<NodeTruth>) -> PlantModel {
        let mut axis: Vec<Vector3<f64>> = nodes.iter().map(|n| n.position_m).collect();
        axis.sort_by(|a, b| a.z.total_cmp(&b.z));
        PlantModel { parts, nodes, stem_axis: axis, stem_radius_m: 0.0 }
    }

    /// Moves the whole plant: rotate about the stem base's vertical axis, then translate.
    pub fn place(&mut self, base_m: &Vector3<f64>, yaw_rad: f64) {
        let r = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw_rad);
        let tf = |v: &Vector3<f64>| r * v + base_m;
        for part in &mut self.parts {
            part.mesh = part.mesh.transformed(yaw_rad, base_m);
        }
        for n in &mut self.nodes {
            n.position_m = tf(&n.position_m);
            n.branch_start_m = tf(&n.branch_start_m);
        }
        self.stem_axis = self.stem_axis.iter().map(tf).collect();
    }

    /// Total triangle count.
    pub fn triangle_count(&self) -> usize {
        self.parts.iter().map(|p| p.mesh.triangles.len()).sum()
    }

    /// The node at the bottom, middle or top of the plant among those with `min_height_m` ≤ z ≤
    /// `max_height_m`, or by index.
    pub fn select_node(&self, which: TargetNode, min_height_m: f64, max_height_m: f64) -> Result<&NodeTruth, SimError> {
        // The `pick`-th of the band's `n` nodes, counted bottom to top.
        let from_band = |pick: fn(usize) -> usize| {
            let mut eligible: Vec<&NodeTruth> = self
                .nodes
                .iter()
                .filter(|n| n.position_m.z >= min_height_m && n.position_m.z <= max_height_m)
                .collect();
            // Bottom to top (a preset's nodes already are; a mesh file's are in id order).
            eligible.sort_by(|a, b| a.position_m.z.total_cmp(&b.position_m.z));
            if eligible.is_empty() {
                return Err(SimError::InvalidTarget(format!(
                    "no node lies within the reachable height band {min_height_m}–{max_height_m} m (for a \
                     mesh file: are --mesh-units and --mesh-up right?)"
                )));
            }
            Ok(eligible[pick(eligible.len())])
        };
        match which {
            TargetNode::Index(i) => self.nodes.get(i).ok_or_else(|| {
                SimError::InvalidTarget(format!("node {i} does not exist (plant has {} nodes)", self.nodes.len()))
            }),
            TargetNode::Bottom => from_band(|_| 0),
            TargetNode::Middle => from_band(|n| n / 2),
            TargetNode::Top => from_band(|n| n - 1),
        }
    }
}

/// Area-weighted random points on the given meshes inside an axis-aligned box, about
/// `density_per_m2` of them per square metre of surface (deterministic from `seed`).
pub fn sample_surface_points<'a>(
    meshes: impl IntoIterator<Item = &'a MeshData>,
    min_m: &Vector3<f64>,
    max_m: &Vector3<f64>,
    density_per_m2: f64,
    seed: u64,
) -> Vec<Vector3<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::new();
    let inside = |p: &Vector3<f64>| (0..3).all(|k| p[k] >= min_m[k] && p[k] <= max_m[k]);
    for mesh in meshes {
        for t in &mesh.triangles {
            let [a, b, c] = t.map(|i| mesh.vertices[i as usize]);
            // Skip triangles whose bounding box misses the query box.
            let lo = a.inf(&b).inf(&c);
            let hi = a.sup(&b).sup(&c);
            if (0..3).any(|k| hi[k] < min_m[k] || lo[k] > max_m[k]) {
                continue;
            }
            let area = 0.5 * (b - a).cross(&(c - a)).norm();
            let expected = area * density_per_m2;
            let mut n = expected.floor() as usize;
            if rng.random::<f64>() < expected - n as f64 {
                n += 1;
            }
            for _ in 0..n {
                let (mut u, mut v) = (rng.random::<f64>(), rng.random::<f64>());
                if u + v > 1.0 {
                    u = 1.0 - u;
                    v = 1.0 - v;
                }
                let p = a + (b - a) * u + (c - a) * v;
                if inside(&p) {
                    out.push(p);
                }
            }
        }
    }
    out
}

/// Rotates `v` (perpendicular to the unit `axis`) about `axis` by `angle_rad`.
fn tilt(axis: &Vector3<f64>, v: &Vector3<f64>, angle_rad: f64) -> Vector3<f64> {
    (v * angle_rad.cos() + axis.cross(v) * angle_rad.sin()).normalize()
}

/// Point at arc-length fraction `s` ∈ [0, 1] of a polyline.
fn point_along(path: &[Vector3<f64>], s: f64) -> Vector3<f64> {
    let total: f64 = path.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
    let mut target = s.clamp(0.0, 1.0) * total;
    for w in path.windows(2) {
        let l = (w[1] - w[0]).norm();
        if target <= l {
            return w[0] + (w[1] - w[0]) * (target / l.max(1e-12));
        }
        target -= l;
    }
    *path.last().unwrap()
}

/// Splits a polyline at arc length `at_m`: (first piece, rest), sharing the split point.
fn split_path(path: &[Vector3<f64>], at_m: f64) -> (Vec<Vector3<f64>>, Vec<Vector3<f64>>) {
    let total: f64 = path.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
    let s = (at_m / total.max(1e-9)).min(0.5);
    let split = point_along(path, s);
    let mut acc = 0.0;
    let mut first = vec![path[0]];
    let mut rest = vec![split];
    for w in path.windows(2) {
        acc += (w[1] - w[0]).norm();
        if acc < s * total {
            first.push(w[1]);
        } else {
            rest.push(w[1]);
        }
    }
    first.push(split);
    (first, rest)
}

/// Resamples a polyline so that no segment exceeds `max_step_m`.
fn resample(path: &[Vector3<f64>], max_step_m: f64) -> Vec<Vector3<f64>> {
    let mut out = vec![path[0]];
    for w in path.windows(2) {
        let n = ((w[1] - w[0]).norm() / max_step_m).ceil().max(1.0) as usize;
        for k in 1..=n {
            out.push(w[0] + (w[1] - w[0]) * (k as f64 / n as f64));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generation_is_deterministic() {
        let p = preset("stage5").unwrap();
        let a = PlantModel::generate(&p, 3, &Vector3::new(0.5, 0.0, 0.0), 0.3);
        let b = PlantModel::generate(&p, 3, &Vector3::new(0.5, 0.0, 0.0), 0.3);
        assert_eq!(a, b);
        // Another seed grows another plant of the same preset: most nodes sit elsewhere (by more
        // than a millimetre) and the leaves differ, while the preset's structure stays.
        let c = PlantModel::generate(&p, 4, &Vector3::new(0.5, 0.0, 0.0), 0.3);
        let moved = a.nodes.iter().zip(&c.nodes).filter(|(x, y)| (x.position_m - y.position_m).norm() > 1e-3).count();
        assert!(moved * 2 > a.nodes.len().min(c.nodes.len()), "{moved} of {} nodes moved", a.nodes.len());
        let leaflets = |m: &PlantModel| -> Vec<Vector3<f64>> {
            m.parts.iter().filter(|p| p.kind == PartKind::Leaflet).flat_map(|p| p.mesh.vertices.clone()).collect()
        };
        assert_ne!(leaflets(&a), leaflets(&c), "the leaves differ");
        assert!(c.nodes.len().abs_diff(a.nodes.len()) <= 2, "{} against {} nodes", c.nodes.len(), a.nodes.len());
    }

    #[test]
    fn preset_names_index_the_presets_in_order() {
        use strum::IntoEnumIterator;
        for (i, name) in PresetName::iter().enumerate() {
            assert_eq!(name as usize, i);
            assert_eq!(name, PRESETS[i].name);
            assert_eq!(name.name().parse::<PresetName>().unwrap(), name);
        }
    }

    #[test]
    fn presets_grow_in_complexity() {
        let counts: Vec<(usize, usize)> = PRESETS
            .iter()
            .map(|p| {
                let m = PlantModel::generate(p, 1, &Vector3::zeros(), 0.0);
                (m.nodes.len(), m.triangle_count())
            })
            .collect();
        for w in counts.windows(2) {
            assert!(w[1].0 > w[0].0 && w[1].1 > w[0].1, "{counts:?}");
        }
        assert!(preset("stage9").is_err());
    }

    #[test]
    fn nodes_sit_on_the_stem_where_their_branch_starts() {
        for p in PRESETS {
            let m = PlantModel::generate(&p, 11, &Vector3::new(0.6, -0.1, 0.0), 1.0);
            for n in &m.nodes {
                // On the stem axis.
                let on_axis = m.stem_axis.iter().any(|a| (a - n.position_m).norm() < 1e-9);
                assert!(on_axis, "node {} is not on the stem axis", n.id);
                assert_eq!(n.branch_start_m, n.position_m);
                // The node's own part is of the node's class and encloses the junction.
                let part = &m.parts[n.part_ids[0] as usize];
                assert_eq!(part.node, Some(n.id));
                assert_eq!(part.kind.node_class(), Some(n.class));
                let nearest =
                    part.mesh.vertices.iter().map(|v| (v - n.position_m).norm()).fold(f64::INFINITY, f64::min);
                assert!(nearest < 0.02, "node {} collar is {nearest} m away", n.id);
            }
            let truss = m.nodes.iter().filter(|n| n.class == NodeClass::Fruit).count();
            assert_eq!(truss > 0, p.stage >= 2, "{}", p.name);
        }
    }

    #[test]
    fn dimensions_are_realistic() {
        let m = PlantModel::generate(&preset("stage4").unwrap(), 2, &Vector3::zeros(), 0.0);
        assert!((0.005..=0.0075).contains(&m.stem_radius_m));
        for w in m.nodes.windows(2) {
            let d = w[1].position_m.z - w[0].position_m.z;
            assert!((0.05..=0.10).contains(&d), "internode {d}");
        }
        for f in m.parts.iter().filter(|p| p.kind == PartKind::Fruit) {
            let lo = f.mesh.vertices.iter().fold(f64::INFINITY, |a, v| a.min(v.z));
            let hi = f.mesh.vertices.iter().fold(f64::NEG_INFINITY, |a, v| a.max(v.z));
            assert!((0.04..=0.07).contains(&(hi - lo)), "fruit diameter {}", hi - lo);
        }
    }

    /// Full-grown leaves carry what a greenhouse canopy at LAI ≈ 3 and 2.5 stems m⁻² does:
    /// 0.06–0.08 m² per leaf (one side), averaged over the leaves of mature presets.
    #[test]
    fn leaf_area_matches_a_greenhouse_canopy() {
        for name in ["stage4", "stage6", "stage8"] {
            let p = preset(name).unwrap();
            let (mut area, mut leaves) = (0.0, 0);
            for seed in 0..4 {
                let m = PlantModel::generate(&p, seed, &Vector3::zeros(), 0.0);
                area += m.parts.iter().filter(|p| p.kind == PartKind::Leaflet).map(|p| p.mesh.area_m2()).sum::<f64>();
                leaves += m.nodes.iter().filter(|n| n.class == NodeClass::Leaf).count();
            }
            let per_leaf = area / leaves as f64;
            assert!((0.055..=0.09).contains(&per_leaf), "{name}: {per_leaf:.4} m² per leaf");
        }
    }

    #[test]
    fn surface_sampler_respects_box_and_density() {
        let cube = MeshData::cuboid(&Vector3::zeros(), &Vector3::repeat(0.1));
        let all = sample_surface_points([&cube], &Vector3::repeat(-1.0), &Vector3::repeat(1.0), 1e6, 1);
        let expected = 0.06 * 1e6;
        assert!((all.len() as f64 - expected).abs() < 0.05 * expected);
        let half = sample_surface_points([&cube], &Vector3::new(0.0, -1.0, -1.0), &Vector3::repeat(1.0), 1e6, 1);
        assert!(half.iter().all(|p| p.x >= 0.0));
    }
}
