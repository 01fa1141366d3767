//! The full, serialisable configuration of one trial, validated at load time.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use nbv_core::camera::CameraIntrinsics;
use nbv_core::grid::FusionParams;
use nbv_core::utility::UtilityConfig;

use crate::detector::SimulatedDetectorParams;
pub use crate::planner_spec::PlannerSpec;
use crate::plant::PresetName;
use crate::sensor::DepthNoise;
use crate::{ConfigError, SimError};

/// Which side of the target the occlusion experiment's box covers, as seen from the robot
/// (looking along +x: left is +y, top is +z).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, strum::EnumIter, strum::IntoStaticStr)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum OccluderSide {
    /// Covers the target's +y half.
    Left,
    /// Covers the target's −y half.
    Right,
    /// Covers the target's upper half.
    Top,
    /// Covers the target's lower half.
    Bottom,
}

impl std::str::FromStr for OccluderSide {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        use strum::IntoEnumIterator;
        Self::iter().find(|side| <&str>::from(side) == s).ok_or_else(|| {
            let known: Vec<&str> = Self::iter().map(<&str>::from).collect();
            SimError::InvalidConfig(ConfigError::new(
                "scene.occluder",
                format!("{s:?} is not one of {}", known.join(", ")),
            ))
        })
    }
}

/// Which node of a plant is the target: the lowest, middle or highest of the nodes inside the
/// arm's height band, or a node by index. Written as `"bottom"`, `"middle"`, `"top"` or the
/// index as a string (`"7"`), in configuration files and on the command line alike.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum TargetNode {
    /// The lowest node in the height band.
    Bottom,
    /// The middle one (of an even count, the upper of the two middle nodes).
    Middle,
    /// The highest node in the height band.
    Top,
    /// Node `i` of the plant, wherever it is.
    Index(usize),
}

impl std::str::FromStr for TargetNode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "bottom" => Ok(Self::Bottom),
            "middle" => Ok(Self::Middle),
            "top" => Ok(Self::Top),
            other => other
                .parse::<usize>()
                .map(Self::Index)
                .map_err(|_| format!("target node {other:?} is not bottom, middle, top or a node index")),
        }
    }
}

impl std::fmt::Display for TargetNode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Bottom => f.write_str("bottom"),
            Self::Middle => f.write_str("middle"),
            Self::Top => f.write_str("top"),
            Self::Index(i) => write!(f, "{i}"),
        }
    }
}

impl TryFrom<String> for TargetNode {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        s.parse()
    }
}

impl From<TargetNode> for String {
    fn from(t: TargetNode) -> String {
        t.to_string()
    }
}

/// What the scene holds. Written with its `kind` as a field (`{"kind": "plant", …}`); read by
/// [`scene_spec_serde`], so that an error inside names its field (`scene.base_m`).
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SceneSpec {
    /// A procedural tomato plant.
    Plant {
        /// The preset (`stage1` … `stage8`).
        preset: PresetName,
        /// Seed of the plant's growth.
        plant_seed: u64,
        /// Stem base position in metres.
        base_m: Vector3<f64>,
        /// Rotation of the plant about its stem, radians.
        yaw_rad: f64,
        /// The target node.
        target_node: TargetNode,
    },
    /// A plant read from a mesh file (see [`crate::plant_file`] for the naming convention).
    PlantMesh {
        /// The file (`.glb`, `.gltf`, `.obj` or `.ply`).
        path: String,
        /// Units and up axis of its coordinates.
        #[serde(default)]
        frame: crate::plant_file::MeshFrame,
        /// Where its origin (the stem base) is put, metres.
        base_m: Vector3<f64>,
        /// Rotation of the plant about its stem, radians.
        yaw_rad: f64,
        /// The target node.
        target_node: TargetNode,
    },
    /// The occlusion experiment: a single target object and an optional box occluder.
    Occlusion {
        /// Centre of the target object in metres.
        target_m: Vector3<f64>,
        /// Radius of the target sphere in metres: 0.015 by default (half the ROI's edge); from
        /// about 0.035 on it fills the 6 cm ROI as an object larger than the ROI does.
        #[serde(default = "default_occlusion_target_radius_m")]
        target_radius_m: f64,
        /// Side the box covers; `None` for no box.
        occluder: Option<OccluderSide>,
    },
}

/// The occlusion target's default radius, metres.
pub const DEFAULT_OCCLUSION_TARGET_RADIUS_M: f64 = 0.015;

/// The largest occlusion target radius, metres: the box's front face is 0.10 m in front of the
/// target's centre and 0.03 m thick, so a larger sphere would reach into it.
pub const MAX_OCCLUSION_TARGET_RADIUS_M: f64 = 0.085;

fn default_occlusion_target_radius_m() -> f64 {
    DEFAULT_OCCLUSION_TARGET_RADIUS_M
}

/// Reading a [`SceneSpec`] without buffering it, so that errors keep their field path.
///
/// Serde's derive for an internally tagged enum reads the whole object into a buffer before it
/// knows the variant, and an error inside the buffer is reported at the enum (`scene`). Here,
/// when `kind` is the object's first key (as this crate writes it), the rest of the object is
/// read straight into the variant's fields from the same map, so a tracking deserializer
/// (`serde_path_to_error`) names `scene.base_m`. With `kind` elsewhere the object is buffered
/// and the field's path is put into the message instead. The field structs below repeat the
/// variants' fields (with their serde defaults); `Kind::read` moves each whole into its variant,
/// so a field added to one and not the other does not compile.
mod scene_spec_serde {
    use nalgebra::Vector3;
    use serde::de::{self, Deserializer, MapAccess, Visitor};
    use serde::Deserialize;

    use super::{default_occlusion_target_radius_m, OccluderSide, SceneSpec, TargetNode};
    use crate::plant::PresetName;

    /// A scene's `kind`.
    #[derive(Deserialize)]
    #[serde(rename_all = "snake_case")]
    enum Kind {
        Plant,
        PlantMesh,
        Occlusion,
    }

    /// The fields of [`SceneSpec::Plant`].
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Plant {
        preset: PresetName,
        plant_seed: u64,
        base_m: Vector3<f64>,
        yaw_rad: f64,
        target_node: TargetNode,
    }

    /// The fields of [`SceneSpec::PlantMesh`].
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct PlantMesh {
        path: String,
        #[serde(default)]
        frame: crate::plant_file::MeshFrame,
        base_m: Vector3<f64>,
        yaw_rad: f64,
        target_node: TargetNode,
    }

    /// The fields of [`SceneSpec::Occlusion`].
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Occlusion {
        target_m: Vector3<f64>,
        #[serde(default = "default_occlusion_target_radius_m")]
        target_radius_m: f64,
        occluder: Option<OccluderSide>,
    }

    impl Kind {
        /// Reads the variant's fields from `fields` (the object without its `kind`).
        fn read<'de, D: Deserializer<'de>>(self, fields: D) -> Result<SceneSpec, D::Error> {
            Ok(match self {
                Kind::Plant => {
                    let Plant { preset, plant_seed, base_m, yaw_rad, target_node } = Plant::deserialize(fields)?;
                    SceneSpec::Plant { preset, plant_seed, base_m, yaw_rad, target_node }
                }
                Kind::PlantMesh => {
                    let PlantMesh { path, frame, base_m, yaw_rad, target_node } = PlantMesh::deserialize(fields)?;
                    SceneSpec::PlantMesh { path, frame, base_m, yaw_rad, target_node }
                }
                Kind::Occlusion => {
                    let Occlusion { target_m, target_radius_m, occluder } = Occlusion::deserialize(fields)?;
                    SceneSpec::Occlusion { target_m, target_radius_m, occluder }
                }
            })
        }
    }

    struct SceneVisitor;

    impl<'de> Visitor<'de> for SceneVisitor {
        type Value = SceneSpec;

        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("a scene: an object with a `kind` (plant, plant_mesh or occlusion) and its fields")
        }

        fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<SceneSpec, A::Error> {
            let Some(first) = map.next_key::<String>()? else {
                return Err(de::Error::missing_field("kind"));
            };
            if first == "kind" {
                let kind: Kind = map.next_value()?;
                return kind.read(de::value::MapAccessDeserializer::new(map));
            }
            // `kind` comes later: buffer the object, then read it as above.
            let mut object = serde_json::Map::new();
            object.insert(first, map.next_value()?);
            while let Some(key) = map.next_key::<String>()? {
                if object.contains_key(&key) {
                    return Err(de::Error::custom(format_args!("duplicate field `{key}`")));
                }
                let value = map.next_value()?;
                object.insert(key, value);
            }
            let kind = object.remove("kind").ok_or_else(|| de::Error::missing_field("kind"))?;
            let kind = Kind::deserialize(kind).map_err(|e| de::Error::custom(format_args!("kind: {e}")))?;
            let mut track = serde_path_to_error::Track::new();
            let fields = serde_path_to_error::Deserializer::new(serde_json::Value::Object(object), &mut track);
            kind.read(fields).map_err(|e| de::Error::custom(format_args!("{}: {e}", track.path())))
        }
    }

    pub(super) fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<SceneSpec, D::Error> {
        d.deserialize_map(SceneVisitor)
    }
}

impl<'de> Deserialize<'de> for SceneSpec {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        scene_spec_serde::deserialize(d)
    }
}

impl SceneSpec {
    /// Short name used in file names (`stage4`, `occlusion-left`).
    pub fn short_name(&self) -> String {
        match self {
            SceneSpec::Plant { preset, .. } => preset.to_string(),
            SceneSpec::PlantMesh { path, .. } => std::path::Path::new(path)
                .file_stem()
                .map_or_else(|| "plant".to_string(), |s| s.to_string_lossy().into_owned()),
            SceneSpec::Occlusion { occluder: Some(side), .. } => {
                format!("occlusion-{}", format!("{side:?}").to_lowercase())
            }
            SceneSpec::Occlusion { occluder: None, .. } => "occlusion".into(),
        }
    }
}

/// What carries the camera: the simulated arm (the paper's ABB IRB 1200) or nothing.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotConfig {
    /// Carry the camera on the arm (`true`) or move it freely from viewpoint to viewpoint.
    pub enabled: bool,
    /// URDF file of the arm; `None` = the embedded ABB IRB 1200-5/0.9 with a RealSense L515
    /// (`assets/abb_irb1200_5_09.urdf`).
    pub urdf: Option<String>,
    /// Position of the arm's root frame (the pedestal's foot) in the world, metres. The
    /// default, 0.25 m behind the origin (0.9 m from the plant's stem), is where every start
    /// view of both experiments is reachable and ~90 % of the camera regions' corners are
    /// (measured over all 304 start views; nearer bases lose low views to the joint limits,
    /// farther ones lose high views to the reach).
    pub base_m: Vector3<f64>,
    /// Rotation of the root frame about z, radians (0: the arm faces +x, towards the plant).
    pub base_yaw_rad: f64,
    /// Fraction of the joint velocity limits used for moves, in (0, 1].
    pub speed_fraction: f64,
    /// Simulated time per tick while the arm moves, seconds.
    pub tick_s: f64,
    /// Distance kept between the arm (camera included) and the scene and the floor, metres.
    pub clearance_m: f64,
    /// Treat leaves (leaflets and petioles) as obstacles. Off (the default), the arm may brush
    /// through leaves — as a real arm pushes them aside in a greenhouse — but never the stem,
    /// trusses, fruits or the experiment's props. On, many views in dense canopies are refused
    /// and GradientNBV, which can only shorten its step, often stays stuck behind a leaf.
    pub leaves_are_obstacles: bool,
}

impl Default for RobotConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            urdf: None,
            base_m: Vector3::new(-0.25, 0.0, 0.0),
            base_yaw_rad: 0.0,
            speed_fraction: 0.5,
            tick_s: 0.05,
            clearance_m: 0.005,
            leaves_are_obstacles: false,
        }
    }
}

impl RobotConfig {
    /// The free camera (no arm).
    pub fn free_camera() -> Self {
        Self { enabled: false, ..Self::default() }
    }

    /// Checks every value; the error names the offending field inside the robot's section.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |field: &str, problem: &str| Err(ConfigError::new(field, problem));
        if !self.base_m.iter().all(|x| x.is_finite()) {
            return bad("base_m", "must be finite");
        }
        if !self.base_yaw_rad.is_finite() {
            return bad("base_yaw_rad", "must be finite");
        }
        if !(self.speed_fraction > 0.0 && self.speed_fraction <= 1.0) {
            return bad("speed_fraction", "must be in (0, 1]");
        }
        if !(self.tick_s > 0.0 && self.tick_s.is_finite()) {
            return bad("tick_s", "must be a positive finite number");
        }
        if !(self.clearance_m >= 0.0 && self.clearance_m.is_finite()) {
            return bad("clearance_m", "must be a finite number ≥ 0");
        }
        Ok(())
    }
}

/// How finely a trial senses and maps: the paper's camera and voxels, or a coarser setting for
/// learning, where episodes must be fast (its fidelity is measured in docs/gymnasium.md). The
/// learning preset's smaller map changes no score: the ROI coverage, the F1 and every viewpoint
/// are the same bits as with the full grid at its camera and voxels, and the utility differs
/// only in its sums' rounding (tests/suite/fidelity.rs).
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    Hash,
    Serialize,
    Deserialize,
    strum::IntoStaticStr,
    strum::EnumIter,
    strum::EnumString,
)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum Fidelity {
    /// The paper's: the L515's 960 × 540 image and 2 mm voxels.
    #[default]
    Paper,
    /// A sixteenth of the image's pixels (240 × 135, intrinsics scaled), 4 mm voxels, and the
    /// map cut to the part a trial's scores and utility depend on
    /// ([`crate::region::covering_grid_size_m`]).
    Learning,
}

/// The learning preset's voxel edge, metres.
pub const LEARNING_VOXEL_M: f64 = 0.004;
/// The learning preset's image: the paper's camera's pixels binned by this factor per side.
pub const LEARNING_IMAGE_BINNING: u32 = 4;

impl Fidelity {
    /// The name configuration files and results use (`paper`, `learning`).
    pub fn name(self) -> &'static str {
        self.into()
    }

    /// Every fidelity's name, in declaration order (`paper`, `learning`).
    pub fn names() -> Vec<&'static str> {
        <Self as strum::IntoEnumIterator>::iter().map(Self::name).collect()
    }

    /// Sets `config`'s camera and voxel size to this fidelity's (from the paper's: a
    /// configuration with its own camera is scaled from that camera).
    pub fn apply(self, config: &mut TrialConfig) {
        match self {
            Fidelity::Paper => {}
            Fidelity::Learning => {
                config.camera = config.camera.downscaled(LEARNING_IMAGE_BINNING);
                config.grid_resolution_m = LEARNING_VOXEL_M;
                // The F1 cube lies around the target, which lies inside the ROI.
                let keep_half_m = config.roi_edge_m / 2.0 + crate::scene::F1_CUBE_EDGE_M / 2.0;
                config.grid_size_m = crate::region::covering_grid_size_m(
                    config.grid_size_m,
                    LEARNING_VOXEL_M,
                    config.roi_edge_m,
                    keep_half_m,
                    &config.start_camera_offset_m,
                );
            }
        }
    }
}

/// Everything that defines one trial. Serialised verbatim into `--metrics` files; reading one
/// rejects unknown fields, so a misspelt key is an error rather than a silent default.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrialConfig {
    /// Master seed of every random choice in the trial.
    pub seed: u64,
    /// Planned views after the predefined view 0 (the trial records views 0 ..= views).
    pub views: usize,
    /// The planner and its parameters: `"sampling"`, or `{"gradient": {…}}` (see
    /// [`PlannerSpec`]; the app's planner registry checks them at load).
    pub planner: PlannerSpec,
    /// The scene.
    pub scene: SceneSpec,
    /// Camera intrinsics and depth range.
    pub camera: CameraIntrinsics,
    /// Depth noise model.
    pub depth_noise: DepthNoise,
    /// Simulated detector parameters.
    pub detector: SimulatedDetectorParams,
    /// Occupancy/semantic fusion parameters.
    pub fusion: FusionParams,
    /// Grid extent in metres (paper: 0.3 × 0.3 × 0.7).
    pub grid_size_m: [f64; 3],
    /// Voxel edge in metres (paper: 0.002).
    pub grid_resolution_m: f64,
    /// ROI cube edge in metres (paper: 0.06).
    pub roi_edge_m: f64,
    /// Offset of the ROI centre from the true target position, metres (paper: up to ±0.03).
    pub roi_offset_m: Vector3<f64>,
    /// Utility evaluation settings.
    pub utility: UtilityConfig,
    /// Camera start position relative to the ROI centre, metres.
    pub start_camera_offset_m: Vector3<f64>,
    /// Start target p_t relative to the ROI centre, metres (clamped into the ROI).
    #[serde(default)]
    pub start_target_offset_m: Vector3<f64>,
    /// What carries the camera.
    #[serde(default)]
    pub robot: RobotConfig,
}

impl TrialConfig {
    /// Where the default trial stands a plant's stem base, metres.
    pub fn default_plant_base_m() -> Vector3<f64> {
        Vector3::new(0.65, 0.0, 0.0)
    }

    /// The embedded default: preset `stage4`, its middle node, 5 views, scripted planner.
    pub fn default_plant() -> Self {
        Self {
            seed: 0,
            views: 5,
            planner: PlannerSpec::named("scripted"),
            scene: SceneSpec::Plant {
                preset: PresetName::Stage4,
                plant_seed: 0,
                base_m: Self::default_plant_base_m(),
                yaw_rad: 0.0,
                target_node: TargetNode::Middle,
            },
            camera: CameraIntrinsics::realsense_l515(),
            depth_noise: DepthNoise::default(),
            detector: SimulatedDetectorParams::default(),
            fusion: FusionParams::default(),
            grid_size_m: [0.3, 0.3, 0.7],
            grid_resolution_m: 0.002,
            roi_edge_m: 0.06,
            roi_offset_m: Vector3::zeros(),
            utility: UtilityConfig::default(),
            start_camera_offset_m: Vector3::new(-0.35, 0.0, 0.0),
            start_target_offset_m: Vector3::zeros(),
            robot: RobotConfig::default(),
        }
    }

    /// The occlusion scene with the box on `side`.
    pub fn occlusion(side: Option<OccluderSide>) -> Self {
        Self {
            scene: SceneSpec::Occlusion {
                target_m: Vector3::new(0.65, 0.0, 1.0),
                target_radius_m: DEFAULT_OCCLUSION_TARGET_RADIUS_M,
                occluder: side,
            },
            ..Self::default_plant()
        }
    }

    /// Checks every value; the error names the offending field's path.
    pub fn validate(&self) -> Result<(), SimError> {
        self.check().map_err(SimError::InvalidConfig)
    }

    fn check(&self) -> Result<(), ConfigError> {
        let bad = |field: &str, problem: &str| Err(ConfigError::new(field, problem));
        if self.views == 0 {
            return bad("views", "must be at least 1");
        }
        let core = |field: &str, r: Result<(), nbv_core::CoreError>| {
            r.map_err(|e| match e {
                nbv_core::CoreError::InvalidConfig(c) => c.within(field),
                other => ConfigError::new(field, other.to_string()),
            })
        };
        core("camera", self.camera.validate())?;
        core("fusion", self.fusion.validate())?;
        core("utility", self.utility.validate())?;
        self.detector.validate().map_err(|e| e.within("detector"))?;
        self.robot.validate().map_err(|e| e.within("robot"))?;
        for (field, x) in
            [("sigma_at_zero_m", self.depth_noise.sigma_at_zero_m), ("sigma_per_m2", self.depth_noise.sigma_per_m2)]
        {
            if !(x >= 0.0 && x.is_finite()) {
                return Err(ConfigError::new(
                    format!("depth_noise.{field}"),
                    format!("must be a finite number ≥ 0, got {x}"),
                ));
            }
        }
        if !(self.grid_resolution_m > 0.0 && self.grid_resolution_m.is_finite()) {
            return bad("grid_resolution_m", "must be a positive finite number");
        }
        if !self.grid_size_m.iter().all(|s| *s > 0.0 && s.is_finite()) {
            return bad("grid_size_m", "every edge must be a positive finite number");
        }
        if !(self.roi_edge_m > 0.0 && self.roi_edge_m.is_finite()) {
            return bad("roi_edge_m", "must be a positive finite number");
        }
        let finite = |v: &Vector3<f64>| v.iter().all(|x| x.is_finite());
        for (field, v) in [
            ("roi_offset_m", &self.roi_offset_m),
            ("start_camera_offset_m", &self.start_camera_offset_m),
            ("start_target_offset_m", &self.start_target_offset_m),
        ] {
            if !finite(v) {
                return bad(field, "must be finite");
            }
        }
        let placement = |base_m: &Vector3<f64>, yaw_rad: f64| {
            if !finite(base_m) {
                bad("scene.base_m", "must be finite")
            } else if !yaw_rad.is_finite() {
                bad("scene.yaw_rad", "must be finite")
            } else {
                Ok(())
            }
        };
        match &self.scene {
            SceneSpec::Plant { base_m, yaw_rad, .. } | SceneSpec::PlantMesh { base_m, yaw_rad, .. } => {
                placement(base_m, *yaw_rad)?
            }
            SceneSpec::Occlusion { target_m, target_radius_m, .. } => {
                if !finite(target_m) {
                    return bad("scene.target_m", "must be finite");
                }
                if !(*target_radius_m > 0.0 && *target_radius_m <= MAX_OCCLUSION_TARGET_RADIUS_M) {
                    return Err(ConfigError::new(
                        "scene.target_radius_m",
                        format!("must be in (0, {MAX_OCCLUSION_TARGET_RADIUS_M}] m, got {target_radius_m}"),
                    ));
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn occlusion_target_radius_defaults_and_is_checked() {
        // Files written before the radius existed read with the default.
        let spec: SceneSpec =
            serde_json::from_str(r#"{"kind": "occlusion", "target_m": [0.65, 0.0, 1.0], "occluder": "left"}"#).unwrap();
        assert!(
            matches!(spec, SceneSpec::Occlusion { target_radius_m, .. } if target_radius_m == DEFAULT_OCCLUSION_TARGET_RADIUS_M)
        );
        let with_radius = |r: f64| {
            let mut c = TrialConfig::occlusion(Some(OccluderSide::Left));
            if let SceneSpec::Occlusion { target_radius_m, .. } = &mut c.scene {
                *target_radius_m = r;
            }
            c.validate()
        };
        assert!(with_radius(0.035).is_ok());
        assert!(with_radius(MAX_OCCLUSION_TARGET_RADIUS_M).is_ok());
        for bad in [0.0, -0.01, f64::NAN, f64::INFINITY, MAX_OCCLUSION_TARGET_RADIUS_M + 1e-3] {
            let err = with_radius(bad).unwrap_err().to_string();
            assert!(err.contains("scene.target_radius_m"), "{bad}: {err}");
        }
    }

    /// Reads the default plant trial with `scene` (JSON text, in its key order) as its scene the
    /// way `--config` reads a file, with the error's path.
    fn read_with_scene(scene: &str) -> Result<TrialConfig, String> {
        let mut config = serde_json::to_value(TrialConfig::default_plant()).unwrap();
        config.as_object_mut().unwrap().remove("scene");
        let mut text = config.to_string();
        text.insert_str(1, &format!("\"scene\": {scene}, "));
        serde_path_to_error::deserialize(&mut serde_json::Deserializer::from_str(&text))
            .map_err(|e| format!("at {}: {}", e.path(), e.inner()))
    }

    /// A scene object's text with `kind` first (as this crate writes it) or last.
    fn scene_text(scene: &serde_json::Value, kind_first: bool) -> String {
        let map = scene.as_object().unwrap();
        let mut fields: Vec<String> =
            map.iter().filter(|(k, _)| *k != "kind").map(|(k, v)| format!("{k:?}: {v}")).collect();
        let kind = map.get("kind").map(|k| format!("\"kind\": {k}"));
        match kind {
            Some(k) if kind_first => fields.insert(0, k),
            Some(k) => fields.push(k),
            None => {}
        }
        format!("{{{}}}", fields.join(", "))
    }

    #[test]
    fn an_error_inside_the_scene_names_its_field() {
        let written = serde_json::to_string(&TrialConfig::default_plant()).unwrap();
        assert!(written.contains("\"scene\":{\"kind\":\"plant\""), "kind is written first: {written}");
        let plant = serde_json::to_value(TrialConfig::default_plant().scene).unwrap();
        for kind_first in [true, false] {
            let read = read_with_scene(&scene_text(&plant, kind_first)).unwrap();
            assert_eq!(read, TrialConfig::default_plant(), "kind first: {kind_first}");
        }
        let occlusion = TrialConfig::occlusion(Some(OccluderSide::Top));
        let text = serde_json::to_string(&occlusion).unwrap();
        let read: TrialConfig = serde_json::from_str(&text).unwrap();
        assert_eq!(read, occlusion);
        type Change = fn(&mut serde_json::Value);
        let cases: [(Change, &str); 7] = [
            (|s| s["base_m"] = serde_json::json!([0.0, 0.0]), "at scene.base_m: invalid length 2"),
            (|s| s["bse_m"] = serde_json::json!([0.0, 0.0, 0.0]), "at scene.bse_m: unknown field `bse_m`"),
            (|s| s["preset"] = "stage9".into(), "at scene.preset: "),
            (|s| s["target_node"] = "midle".into(), "at scene.target_node: target node \"midle\" is not"),
            (|s| s["kind"] = "plants".into(), "at scene.kind: unknown variant `plants`"),
            (|s| drop(s.as_object_mut().unwrap().remove("yaw_rad")), "at scene: missing field `yaw_rad`"),
            (|s| *s = serde_json::json!({}), "at scene: missing field `kind`"),
        ];
        for (change, needle) in cases {
            let mut scene = plant.clone();
            change(&mut scene);
            let err = read_with_scene(&scene_text(&scene, true)).unwrap_err();
            assert!(err.contains(needle), "{err:?} does not say {needle:?}");
        }
        // With `kind` last (as a person may write it) the object is read whole, and the field
        // is named inside the message.
        let mut scene = plant.clone();
        scene["base_m"] = "here".into();
        let err = read_with_scene(&scene_text(&scene, false)).unwrap_err();
        assert!(err.contains("at scene: base_m: invalid type"), "{err}");
    }

    #[test]
    fn every_invalid_value_is_named_by_its_field_path() {
        type Mutation = fn(&mut TrialConfig);
        let cases: [(&str, Mutation); 15] = [
            ("views", |c| c.views = 0),
            ("robot.speed_fraction", |c| c.robot.speed_fraction = 2.0),
            ("robot.base_yaw_rad", |c| c.robot.base_yaw_rad = f64::NAN),
            ("detector.class_confusion", |c| c.detector.class_confusion = 1.5),
            ("detector.score_noise", |c| c.detector.score_noise = -0.1),
            ("depth_noise.sigma_per_m2", |c| c.depth_noise.sigma_per_m2 = -1.0),
            ("grid_size_m", |c| c.grid_size_m[1] = 0.0),
            ("roi_offset_m", |c| c.roi_offset_m.x = f64::INFINITY),
            ("start_target_offset_m", |c| c.start_target_offset_m.z = f64::NAN),
            ("camera.fx", |c| c.camera.fx = -1.0),
            ("camera.max_depth_m", |c| c.camera.max_depth_m = 0.0),
            ("fusion.prob_hit", |c| c.fusion.prob_hit = 0.4),
            ("utility.samples_per_ray", |c| c.utility.samples_per_ray = 1),
            ("utility.transmittance_cutoff", |c| c.utility.transmittance_cutoff = 1.0),
            ("scene.base_m", |c| {
                if let SceneSpec::Plant { base_m, .. } = &mut c.scene {
                    base_m.y = f64::NAN;
                }
            }),
        ];
        assert!(TrialConfig::default_plant().validate().is_ok());
        for (field, mutate) in cases {
            let mut c = TrialConfig::default_plant();
            mutate(&mut c);
            let err = c.validate().unwrap_err();
            let SimError::InvalidConfig(e) = &err else { panic!("{field}: {err}") };
            assert_eq!(e.field, field, "{err}");
            assert!(err.to_string().starts_with(&format!("invalid configuration: {field}: ")), "{err}");
        }
    }

    #[test]
    fn target_nodes_read_and_write_as_the_strings_users_type() {
        for (text, node) in [
            ("bottom", TargetNode::Bottom),
            ("middle", TargetNode::Middle),
            ("top", TargetNode::Top),
            ("7", TargetNode::Index(7)),
        ] {
            assert_eq!(text.parse::<TargetNode>().unwrap(), node);
            assert_eq!(serde_json::to_value(node).unwrap(), serde_json::json!(text));
            assert_eq!(serde_json::from_value::<TargetNode>(serde_json::json!(text)).unwrap(), node);
        }
        let typo = serde_json::from_value::<TargetNode>(serde_json::json!("midle")).unwrap_err().to_string();
        assert!(typo.contains("\"midle\" is not bottom, middle, top or a node index"), "{typo}");
    }
}
