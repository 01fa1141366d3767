//! # nbv_rerun
//!
//! Streams a gradient-nbv run to a Rerun recording (a `.rrd` file or a running viewer).
//!
//! Timelines: `tick` (one per simulation tick), `view` (the view index k) and, when the arm
//! carries the camera, `sim_time` (simulated seconds). Entity paths:
//!
//! | path | what | when |
//! |---|---|---|
//! | `world` | view coordinates (right-handed, z up) | static |
//! | `world/scene/<kind>` | plant parts and props as meshes, one per part kind, coloured by kind | static |
//! | `world/roi` | the ROI cube | static |
//! | `world/ground_truth/nodes` | true node positions, class-coloured; names on hover (labels hidden, so they do not pile up over the stem) | static |
//! | `world/ground_truth/target` | the true target node | static |
//! | `world/robot` | the arm's base in the world (Transform3D) | static |
//! | `world/robot/<root>/…/<link>` | each arm link's pose in its parent link's frame (Transform3D), nested as the URDF's tree | every tick |
//! | `world/robot/<root>/…/<link>/geometry` | the link's primitives (boxes, cylinders, spheres, capsules) | static |
//! | `world/camera` | camera pose in the world (Transform3D, from its `GlobalTransform`: on the arm, the optical frame's) | every view |
//! | `world/camera/image` | Pinhole (L515 intrinsics, RDF optical frame) | static |
//! | `world/camera/image/rgb` | colour image | every view |
//! | `world/camera/image/depth` | depth image, metres (meter = 1) | every view |
//! | `world/camera/image/segmentation` | part-class segmentation (AnnotationContext names classes) | every view |
//! | `world/camera/image/gain` | per-ray expected gain of the view, colour-mapped (viridis; black: no gain, yellow: at or above the view's 99th percentile) | every view |
//! | `world/detections` | detected nodes (3D estimates) with class and score (on hover) | every view |
//! | `world/trajectory` | camera positions so far (line strip) | every view |
//! | `world/map/occupied` | occupied voxels (p_o > 0.5) in the grid, coloured by class | every view |
//! | `world/tracks` | tracked nodes with their 1σ covariance ellipsoids | every view |
//! | `world/planner/gradient` | ∂I_s/∂p_c as an arrow from the camera | when a planner gives one |
//! | `world/planner/candidates` | candidate camera positions, as arrows to their targets | when a planner samples |
//! | `metrics/<name>` | per-view scalars: `roi_coverage`, `f1`, `utility`, `utility_calls`, `trajectory_m` | every view |
//! | `metrics/gain_image_scale_bits` | the gain per ray that the gain image's yellow stands for | every view with a gain image |
//! | `world/scan/roi`, `world/scan/queue`, `world/scan/visited` | a whole-plant scan's active ROI, queued tracks and visited ROI centres ([`scan::paths`]) | every view of a scan |
//!
//! Every recording carries [`default_blueprint`], the layout the viewer opens on: the 3D world
//! top left, in a tab framed on the ROI ([`Framing`]) and one of the whole scene; the camera's
//! RGB, depth, segmentation and gain images top right; the per-view metrics along the bottom.

pub mod scan;

use std::collections::HashMap;

use bevy::prelude::*;
use rerun::RecordingStream;
use strum::IntoEnumIterator;

use nbv_core::camera::CameraIntrinsics;
use nbv_core::class::NodeClass;
use nbv_robot::model::Geometry;
use nbv_robot::{Arm, ArmLink, ArmState};
use nbv_sim::planner::PlannerOutput;
use nbv_sim::plant::PartKind;
use nbv_sim::scene::{NodeMarker, Scene, ScenePart};
use nbv_sim::{
    DetectionsThisView, NbvSet, Perception, SensorCamera, SensorFrame, TrackedNode, Trial, TrialLog, ViewUtility,
};

/// Entity paths written by the recorder (documented in the README).
pub mod paths {
    /// Root of the 3D scene.
    pub const WORLD: &str = "world";
    /// Prefix of the static scene meshes.
    pub const SCENE: &str = "world/scene";
    /// The ROI box.
    pub const ROI: &str = "world/roi";
    /// Ground-truth nodes.
    pub const GT_NODES: &str = "world/ground_truth/nodes";
    /// Ground-truth target node.
    pub const GT_TARGET: &str = "world/ground_truth/target";
    /// Prefix of the arm's links (`world/robot/<link>`).
    pub const ROBOT: &str = "world/robot";
    /// Camera pose.
    pub const CAMERA: &str = "world/camera";
    /// Camera pinhole.
    pub const IMAGE: &str = "world/camera/image";
    /// Colour image.
    pub const RGB: &str = "world/camera/image/rgb";
    /// Depth image.
    pub const DEPTH: &str = "world/camera/image/depth";
    /// Segmentation image.
    pub const SEGMENTATION: &str = "world/camera/image/segmentation";
    /// Gain image.
    pub const GAIN: &str = "world/camera/image/gain";
    /// Detected nodes.
    pub const DETECTIONS: &str = "world/detections";
    /// Camera trajectory.
    pub const TRAJECTORY: &str = "world/trajectory";
    /// Occupied voxels.
    pub const OCCUPIED: &str = "world/map/occupied";
    /// Tracked nodes.
    pub const TRACKS: &str = "world/tracks";
    /// Planner gradient arrow.
    pub const GRADIENT: &str = "world/planner/gradient";
    /// Planner candidates.
    pub const CANDIDATES: &str = "world/planner/candidates";
    /// Per-view metric scalars.
    pub const METRICS: &str = "metrics";
    /// The gain image's colour scale: the gain per ray (bits) shown as the top of the map.
    pub const GAIN_SCALE: &str = "metrics/gain_image_scale_bits";
}

/// Viridis at nine evenly spaced stops (matplotlib's table, sampled), sRGB.
const VIRIDIS: [[u8; 3]; 9] = [
    [68, 1, 84],
    [71, 44, 122],
    [59, 81, 139],
    [44, 113, 142],
    [33, 144, 141],
    [39, 173, 129],
    [92, 200, 99],
    [170, 220, 50],
    [253, 231, 37],
];

/// The gain image as RGB, with its scale in bits per ray.
///
/// Each view is scaled by its own 99th percentile of the positive gains: the gain shrinks by
/// orders of magnitude as the ROI is seen, and one fixed range (the viewer's own) shows the late
/// views black. Exactly zero (no information along the ray) is black, below the map's darkest
/// colour.
pub fn gain_colours(gain_bits: &[f32]) -> (Vec<u8>, f32) {
    let mut positive: Vec<f32> = gain_bits.iter().copied().filter(|g| *g > 0.0 && g.is_finite()).collect();
    let scale = if positive.is_empty() {
        0.0
    } else {
        let k = ((positive.len() - 1) as f64 * 0.99).round() as usize;
        *positive.select_nth_unstable_by(k, f32::total_cmp).1
    };
    let colours = gain_bits
        .iter()
        .flat_map(|&g| {
            if !(g > 0.0 && scale > 0.0) {
                return [0, 0, 0];
            }
            let x = (g / scale).clamp(0.0, 1.0) * (VIRIDIS.len() - 1) as f32;
            let i = (x as usize).min(VIRIDIS.len() - 2);
            let t = x - i as f32;
            let (a, b) = (VIRIDIS[i], VIRIDIS[i + 1]);
            [0, 1, 2].map(|c| (a[c] as f32 + t * (b[c] as f32 - a[c] as f32)).round() as u8)
        })
        .collect();
    (colours, scale)
}

/// The recording stream used by the recorder (clone it to flush after the app ends).
#[derive(Resource, Clone)]
pub struct Recorder {
    /// The Rerun stream.
    pub stream: RecordingStream,
    /// Log images and voxels at all (off makes recordings small: poses and metrics only).
    pub log_images: bool,
    tick: i64,
}

/// Streams every tick to `stream`.
pub struct RerunRecorderPlugin {
    /// Destination (file or viewer).
    pub stream: RecordingStream,
    /// Also log images, gain images and the voxel map.
    pub log_images: bool,
}

/// Where the 3D view's eye opens: on the ROI, from the side the camera starts on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Framing {
    /// The point the eye looks at and orbits around (world frame, metres): the ROI's centre.
    pub look_target_m: [f32; 3],
    /// The eye's position (world frame, metres).
    pub eye_m: [f32; 3],
}

impl Framing {
    /// The eye's bearing from the camera's start, about +z (rad): to one side, so the camera's
    /// frustum and path do not hide the ROI.
    const BEARING_RAD: f64 = 1.0;
    /// The eye's elevation above the ROI's horizontal plane (rad).
    const ELEVATION_RAD: f64 = 0.5;
    /// The eye's distance from the ROI's centre as a multiple of the camera's start distance:
    /// the camera's path (which stays near that sphere) and the plant around the ROI in frame.
    const DISTANCE_FACTOR: f64 = 2.2;

    /// The framing of a trial whose ROI is centred at `roi_centre_m` and whose camera starts at
    /// `start_camera_offset_m` from it.
    pub fn on_roi(roi_centre_m: &nalgebra::Vector3<f64>, start_camera_offset_m: &nalgebra::Vector3<f64>) -> Self {
        let horizontal = nalgebra::Vector2::new(start_camera_offset_m.x, start_camera_offset_m.y);
        let bearing = if horizontal.norm() > 1e-9 { horizontal.y.atan2(horizontal.x) } else { std::f64::consts::PI };
        let azimuth = bearing + Self::BEARING_RAD;
        let distance = Self::DISTANCE_FACTOR * start_camera_offset_m.norm().max(0.1);
        let direction = nalgebra::Vector3::new(
            Self::ELEVATION_RAD.cos() * azimuth.cos(),
            Self::ELEVATION_RAD.cos() * azimuth.sin(),
            Self::ELEVATION_RAD.sin(),
        );
        Self { look_target_m: v3(roi_centre_m), eye_m: v3(&(roi_centre_m + distance * direction)) }
    }
}

/// The viewer layout sent with every recording: the 3D world (plant, arm, map, ROI, trajectory,
/// tracks, planner arrows) beside the camera's four images and the per-view metrics as time
/// series (percentages, utility in bits, trajectory in metres). The utility plot and the gain
/// image are named by `measure`, the gain the trial's planner scores views in.
///
/// The world has two tabs: "Work", which opens framed by [`send_blueprint`] on the ROI, and
/// "Scene", the viewer's own framing of everything. The returned path is the work view's
/// blueprint path, where its eye is set.
pub fn default_blueprint(measure: nbv_core::utility::GainMeasure) -> (rerun::blueprint::Blueprint, String) {
    use rerun::blueprint::components::{PanelState, PlayState};
    use rerun::blueprint::{
        Blueprint, BlueprintPanel, ContainerLike, Grid, Horizontal, Spatial2DView, Spatial3DView, Tabs, TimePanel,
        TimeSeriesView, Vertical,
    };
    let image = |name: &str, path: &str| {
        Spatial2DView::new(name).with_origin(paths::IMAGE).with_contents([format!("{path}/**")])
    };
    let series = |name: &str, metrics: &[&str]| {
        TimeSeriesView::new(name)
            .with_origin(paths::METRICS)
            .with_contents(metrics.iter().map(|m| format!("{}/{m}", paths::METRICS)))
    };
    let work: ContainerLike = Spatial3DView::new("Work (ROI)").with_origin(paths::WORLD).into();
    let ContainerLike::View(view) = &work else { unreachable!("a view converts to ContainerLike::View") };
    let work_path = view.blueprint_path().to_string();
    // The plots span the page's width under the world and the images: side by side in one
    // column, their titles do not fit.
    let blueprint = Blueprint::new(
        Vertical::new([
            Horizontal::new([
                Tabs::new([work, Spatial3DView::new("Scene").with_origin(paths::WORLD).into()]).into(),
                Grid::new([
                    image("RGB", paths::RGB).into(),
                    image("Depth (m)", paths::DEPTH).into(),
                    image("Segmentation", paths::SEGMENTATION).into(),
                    image(&format!("Gain {} per ray", measure_symbol(measure)), paths::GAIN).into(),
                ])
                .into(),
            ])
            .with_column_shares([3.0, 2.0])
            .into(),
            Horizontal::new([
                series("Coverage and F1 (%)", &["roi_coverage", "f1"]).into(),
                series(&format!("{} (bits)", measure_title(measure)), &["utility"]).into(),
                series("Trajectory (m)", &["trajectory_m"]).into(),
            ])
            .into(),
        ])
        .with_row_shares([3.0, 1.0]),
    )
    // The views get the room: the blueprint tree is folded away, the time panel is the one-line
    // scrubber on the `view` timeline, and the cursor follows the data to the last view.
    .with_blueprint_panel(BlueprintPanel::new().with_state(PanelState::Collapsed))
    .with_time_panel(
        TimePanel::new().with_timeline("view").with_state(PanelState::Collapsed).with_play_state(PlayState::Following),
    );
    (blueprint, work_path)
}

/// Sends [`default_blueprint`] to `stream`, with the work view's eye set to `framing`, as the
/// active and default layout.
///
/// Rerun 0.36's Rust blueprint has no setting for a 3D view's eye (its Python one does), so
/// the blueprint's messages are captured from a memory stream, the eye is logged into the same
/// blueprint store at the view's `EyeControls3D` property, and the activation goes last, as
/// the SDK's own send does.
pub fn send_blueprint(
    stream: &RecordingStream,
    measure: nbv_core::utility::GainMeasure,
    framing: Framing,
) -> rerun::RecordingStreamResult<()> {
    use rerun::external::re_log_types::LogMsg;
    let application_id =
        stream.store_info().map(|info| info.application_id().clone()).unwrap_or_else(|| "gradient_nbv".into());
    let (blueprint, work_view) = default_blueprint(measure);
    let (capture, storage) = rerun::RecordingStreamBuilder::new(application_id.clone()).memory()?;
    blueprint.send(&capture, rerun::blueprint::BlueprintActivation { make_active: true, make_default: true })?;
    let captured = storage.take();
    let Some(activation) = captured.iter().find_map(|m| match m {
        LogMsg::BlueprintActivationCommand(cmd) => Some(cmd.clone()),
        _ => None,
    }) else {
        // The SDK always activates what it sends; without it there is nothing to extend.
        return blueprint.send(stream, rerun::blueprint::BlueprintActivation { make_active: true, make_default: true });
    };
    let blueprint_id = activation.blueprint_id.clone();
    let (eye_stream, eye_storage) = rerun::RecordingStreamBuilder::new(application_id)
        .recording_id(blueprint_id.recording_id().clone())
        .blueprint()
        .memory()?;
    // The viewer reads blueprint data on this timeline, as the SDK's blueprints do.
    eye_stream.set_time_sequence("blueprint", 0);
    eye_stream.log(
        format!("{work_view}/EyeControls3D"),
        &rerun::external::re_sdk_types::blueprint::archetypes::EyeControls3D::new()
            .with_kind(rerun::blueprint::components::Eye3DKind::Orbital)
            .with_position(framing.eye_m)
            .with_look_target(framing.look_target_m)
            .with_eye_up([0.0, 0.0, 1.0]),
    )?;
    let eye = eye_storage.take();
    let mut messages: Vec<LogMsg> = captured
        .into_iter()
        .filter(|m| m.store_id() == &blueprint_id && !matches!(m, LogMsg::BlueprintActivationCommand(_)))
        .collect();
    messages.extend(eye.into_iter().filter(|m| matches!(m, LogMsg::ArrowMsg(id, _) if id == &blueprint_id)));
    stream.send_blueprint(messages, activation);
    Ok(())
}

/// The measure's symbol in titles: I_s or G.
fn measure_symbol(measure: nbv_core::utility::GainMeasure) -> &'static str {
    match measure {
        nbv_core::utility::GainMeasure::RaySum => "I_s",
        nbv_core::utility::GainMeasure::VoxelGain | nbv_core::utility::GainMeasure::VoxelGainChord => "G",
    }
}

/// The utility plot's title for the measure views are scored in.
fn measure_title(measure: nbv_core::utility::GainMeasure) -> &'static str {
    match measure {
        nbv_core::utility::GainMeasure::RaySum => "Utility I_s",
        nbv_core::utility::GainMeasure::VoxelGain => "Voxel gain G",
        nbv_core::utility::GainMeasure::VoxelGainChord => "Voxel gain G, chord visits",
    }
}

impl Plugin for RerunRecorderPlugin {
    fn build(&self, app: &mut App) {
        // The planner's plugin comes before the recorder's: its measure and the trial's spec
        // are in the world already. The blueprint waits for the scene (its ROI frames the view).
        let measure = app.world().get_resource::<nbv_sim::planner::ScoredMeasure>().map(|m| m.0).unwrap_or_default();
        if let Some(trial) = app.world().get_resource::<nbv_sim::Trial>() {
            let spec = &trial.0.planner;
            let properties = rerun::AnyValues::default()
                .with_component::<rerun::components::Text>("name", [spec.name.as_str()])
                .with_component::<rerun::components::Text>("parameters", [spec.params.to_string()])
                .with_component::<rerun::components::Text>("objective", [measure.name()]);
            warn_on_err("the planner's properties", self.stream.send_property("planner", &properties));
        }
        if self.log_images {
            app.insert_resource(nbv_sim::GainImageWanted(true));
        }
        app.insert_resource(Recorder { stream: self.stream.clone(), log_images: self.log_images, tick: 0 })
            .add_systems(PostStartup, log_static_scene)
            .add_systems(PostUpdate, (log_arm, log_tick.run_if(nbv_sim::view_tick)).chain().in_set(NbvSet::Record))
            .add_systems(
                PostUpdate,
                scan::record_scan
                    .in_set(NbvSet::Record)
                    .run_if(nbv_sim::view_tick)
                    .run_if(resource_exists::<nbv_scan::ScanState>),
            );
    }
}

/// Colour of a node class as the parts are coloured; grey for background voxels.
fn class_colour(class: Option<NodeClass>) -> rerun::Color {
    match class {
        Some(NodeClass::Fruit) => rgba(PartKind::FruitNode.color()),
        Some(NodeClass::Leaf) => rgba(PartKind::LeafNode.color()),
        None => rerun::Color::from_rgb(120, 120, 120),
    }
}

fn rgba(c: [u8; 3]) -> rerun::Color {
    rerun::Color::from_rgb(c[0], c[1], c[2])
}

fn v3(v: &nalgebra::Vector3<f64>) -> [f32; 3] {
    nbv_core::convert::to_vec3(v).to_array()
}

fn warn_on_err(what: &str, r: rerun::RecordingStreamResult<()>) {
    if let Err(e) = r {
        warn!("rerun: could not log {what}: {e}");
    }
}

/// Segmentation class descriptions: 0 = nothing, then every part kind.
fn annotation_context() -> rerun::AnnotationContext {
    let mut classes: Vec<rerun::datatypes::ClassDescriptionMapElem> =
        vec![(0u16, "no return", rerun::Rgba32::from_rgb(0, 0, 0)).into()];
    for k in PartKind::iter() {
        let c = k.color();
        classes.push((k.segmentation_id(), k.label(), rerun::Rgba32::from_rgb(c[0], c[1], c[2])).into());
    }
    rerun::AnnotationContext::new(classes)
}

fn pinhole(k: &CameraIntrinsics) -> rerun::Pinhole {
    rerun::Pinhole::from_focal_length_and_resolution([k.fx as f32, k.fy as f32], [k.width as f32, k.height as f32])
        .with_principal_point([k.cx as f32, k.cy as f32])
        .with_camera_xyz(rerun::components::ViewCoordinates::RDF)
}

/// The layout, framed on the scene's ROI; the scene's part and node entities (with the meshes
/// they index), the ROI and the camera model, once (after Startup has spawned the entities).
fn log_static_scene(
    rec: Res<Recorder>,
    truth: Res<Scene>,
    trial: Res<Trial>,
    sensor: Single<&SensorCamera>,
    measure: Option<Res<nbv_sim::planner::ScoredMeasure>>,
    parts: Query<&ScenePart>,
    nodes: Query<(&NodeMarker, &Transform)>,
) {
    let s = &rec.stream;
    let framing = Framing::on_roi(&truth.roi.centre_m, &trial.0.start_camera_offset_m);
    warn_on_err("blueprint", send_blueprint(s, measure.map(|m| m.0).unwrap_or_default(), framing));
    warn_on_err("world", s.log_static(paths::WORLD, &rerun::ViewCoordinates::RIGHT_HAND_Z_UP()));
    let mut parts: Vec<&ScenePart> = parts.iter().collect();
    parts.sort_by_key(|p| p.index);
    for kind in PartKind::iter() {
        let mut positions = Vec::new();
        let mut triangles = Vec::new();
        for part in parts.iter().filter(|p| p.kind == kind).map(|p| &truth.parts[p.index as usize]) {
            let base = positions.len() as u32;
            positions.extend(part.mesh.vertices.iter().map(v3));
            triangles.extend(part.mesh.triangles.iter().map(|t| [t[0] + base, t[1] + base, t[2] + base]));
        }
        if triangles.is_empty() {
            continue;
        }
        let label = kind.name();
        let mesh = rerun::Mesh3D::new(positions)
            .with_triangle_indices(triangles)
            .with_albedo_factor(rerun::Rgba32::from_rgb(kind.color()[0], kind.color()[1], kind.color()[2]));
        warn_on_err("scene mesh", s.log_static(format!("{}/{label}", paths::SCENE), &mesh));
    }
    let h = truth.roi.edge_m as f32 / 2.0;
    warn_on_err(
        "roi",
        s.log_static(
            paths::ROI,
            &rerun::Boxes3D::from_centers_and_half_sizes([v3(&truth.roi.centre_m)], [[h, h, h]])
                .with_colors([rerun::Color::from_rgb(255, 200, 0)])
                .with_labels(["ROI"])
                // Only the target's label is drawn by default: the others crowd the few
                // centimetres around the ROI; they stay in the data (hover, selection panel).
                .with_show_labels(false),
        ),
    );
    let mut nodes: Vec<(&NodeMarker, &Transform)> = nodes.iter().collect();
    nodes.sort_by_key(|(n, _)| n.id);
    warn_on_err(
        "nodes",
        s.log_static(
            paths::GT_NODES,
            &rerun::Points3D::new(nodes.iter().map(|(_, t)| t.translation.to_array()))
                .with_colors(nodes.iter().map(|(n, _)| class_colour(Some(n.class))))
                .with_labels(nodes.iter().map(|(n, _)| format!("node {} ({})", n.id, n.class.label())))
                .with_show_labels(false)
                .with_radii([0.004f32]),
        ),
    );
    let targets: Vec<_> = nodes.iter().filter(|(n, _)| n.is_target).collect();
    warn_on_err(
        "target",
        s.log_static(
            paths::GT_TARGET,
            &rerun::Points3D::new(targets.iter().map(|(_, t)| t.translation.to_array()))
                .with_labels(targets.iter().map(|(n, _)| format!("target node {}", n.id)))
                .with_radii([0.006f32])
                .with_colors([rerun::Color::from_rgb(255, 0, 255)]),
        ),
    );
    warn_on_err("pinhole", s.log_static(paths::IMAGE, &pinhole(&sensor.intrinsics)));
    warn_on_err("annotations", s.log_static(paths::SEGMENTATION, &annotation_context()));
}

fn quat(q: &nalgebra::UnitQuaternion<f64>) -> rerun::Quaternion {
    quat_f32(&nbv_core::convert::to_quat(q))
}

/// Entity path of every arm link, `world/robot/<root>/…/<link>`: the names of the link and of
/// its ancestor links (the arm's entity above the root link is `world/robot` itself).
fn link_paths(
    links: &Query<(Entity, &ArmLink, &Name, &Transform)>,
    parents: &Query<&ChildOf>,
) -> HashMap<Entity, String> {
    links
        .iter()
        .map(|(e, ..)| {
            let mut names: Vec<&str> = std::iter::once(e)
                .chain(parents.iter_ancestors(e))
                .map_while(|a| links.get(a).ok().map(|(_, _, name, _)| name.as_str()))
                .collect();
            names.reverse();
            (e, format!("{}/{}", paths::ROBOT, names.join("/")))
        })
        .collect()
}

/// The arm's link primitives, static, in each link's frame at the link's path.
fn log_arm_geometry(rec: &Recorder, arm: &Arm, links: &[(usize, &String)]) {
    let colour = rerun::Color::from_rgb(235, 110, 20);
    for &(index, link_path) in links {
        let link = &arm.0.model.links[index];
        let path = format!("{link_path}/geometry");
        for (i, p) in link.visuals.iter().enumerate() {
            let (c, q) = (v3(&p.origin.translation.vector), quat(&p.origin.rotation));
            let path = format!("{path}/{i}");
            let r = match p.geometry {
                Geometry::Box { size_m } => s_log(
                    rec,
                    &path,
                    &rerun::Boxes3D::from_centers_and_half_sizes(
                        [c],
                        [[size_m[0] as f32 / 2.0, size_m[1] as f32 / 2.0, size_m[2] as f32 / 2.0]],
                    )
                    .with_quaternions([q])
                    .with_colors([colour]),
                ),
                Geometry::Cylinder { radius_m, length_m } => s_log(
                    rec,
                    &path,
                    &rerun::Cylinders3D::from_lengths_and_radii([length_m as f32], [radius_m as f32])
                        .with_centers([c])
                        .with_quaternions([q])
                        .with_colors([colour]),
                ),
                Geometry::Sphere { radius_m } => s_log(
                    rec,
                    &path,
                    &rerun::Ellipsoids3D::from_centers_and_radii([c], [radius_m as f32]).with_colors([colour]),
                ),
                Geometry::Capsule { radius_m, length_m } => {
                    // Rerun's capsules start at their origin; URDF's are centred on it.
                    let start = p.origin * nalgebra::Point3::new(0.0, 0.0, -length_m / 2.0);
                    s_log(
                        rec,
                        &path,
                        &rerun::Capsules3D::from_lengths_and_radii([length_m as f32], [radius_m as f32])
                            .with_translations([v3(&start.coords)])
                            .with_quaternions([q])
                            .with_colors([colour]),
                    )
                }
            };
            warn_on_err("arm geometry", r);
        }
    }
}

fn s_log(rec: &Recorder, path: &str, a: &impl rerun::AsComponents) -> rerun::RecordingStreamResult<()> {
    rec.stream.log_static(path, a)
}

/// The tick's timelines and every arm link entity's pose in its parent's frame (every tick;
/// the links' geometry on the first).
fn log_arm(
    mut rec: ResMut<Recorder>,
    log: Res<TrialLog>,
    arm: Option<Res<Arm>>,
    state: Option<Single<(&ArmState, &Transform)>>,
    links: Query<(Entity, &ArmLink, &Name, &Transform)>,
    parents: Query<&ChildOf>,
) {
    let tick = rec.tick;
    rec.tick += 1;
    let s = &rec.stream;
    s.set_time_sequence("tick", tick);
    s.set_time_sequence("view", log.records.len().saturating_sub(1) as i64);
    let (Some(arm), Some(state)) = (arm, state) else { return };
    let (state, base) = *state;
    s.set_duration_secs("sim_time", state.time_s);
    let paths = link_paths(&links, &parents);
    if tick == 0 {
        warn_on_err(
            "arm base",
            s.log_static(
                paths::ROBOT,
                &rerun::Transform3D::from_translation_rotation(base.translation.to_array(), quat_f32(&base.rotation)),
            ),
        );
        let geometry: Vec<(usize, &String)> = links.iter().map(|(e, link, ..)| (link.index, &paths[&e])).collect();
        log_arm_geometry(&rec, &arm, &geometry);
    }
    for (e, _, _, t) in &links {
        warn_on_err(
            "arm link",
            rec.stream.log(
                paths[&e].as_str(),
                &rerun::Transform3D::from_translation_rotation(t.translation.to_array(), quat_f32(&t.rotation)),
            ),
        );
    }
}

fn quat_f32(q: &Quat) -> rerun::Quaternion {
    rerun::Quaternion::from_xyzw([q.x, q.y, q.z, q.w])
}

/// The view's images, detections, map, tracks, planner output and metrics (view ticks only).
#[allow(clippy::too_many_arguments)]
fn log_tick(
    rec: Res<Recorder>,
    frame: Res<SensorFrame>,
    detections: Res<DetectionsThisView>,
    perception: Res<Perception>,
    utility: Res<ViewUtility>,
    planner: Res<PlannerOutput>,
    log: Res<TrialLog>,
    camera: Single<(&SensorCamera, &GlobalTransform)>,
    tracked: Query<&TrackedNode>,
) {
    let s = &rec.stream;
    let k = log.records.len().saturating_sub(1);
    let (sensor, pose) = *camera;
    let wh = [sensor.intrinsics.width, sensor.intrinsics.height];
    let t = pose.compute_transform();
    warn_on_err(
        "camera",
        s.log(
            paths::CAMERA,
            &rerun::Transform3D::from_translation_rotation(t.translation.to_array(), quat_f32(&t.rotation)),
        ),
    );
    if let Some(f) = frame.0.as_ref() {
        if rec.log_images {
            let rgb: Vec<u8> = f.color.iter().flatten().copied().collect();
            warn_on_err("rgb", s.log(paths::RGB, &rerun::Image::from_rgb24(rgb, wh)));
            let depth: Vec<u8> = f.depth.depth_m.iter().flat_map(|d| d.to_le_bytes()).collect();
            warn_on_err(
                "depth",
                s.log(
                    paths::DEPTH,
                    &rerun::DepthImage::from_data_type_and_bytes(depth, wh, rerun::datatypes::ChannelDatatype::F32)
                        .with_meter(1.0),
                ),
            );
            let seg: Vec<u8> = f.segmentation.iter().flat_map(|c| c.to_le_bytes()).collect();
            warn_on_err(
                "segmentation",
                s.log(
                    paths::SEGMENTATION,
                    &rerun::SegmentationImage::new(
                        seg,
                        rerun::components::ImageFormat::segmentation(wh, rerun::datatypes::ChannelDatatype::U16),
                    ),
                ),
            );
        }
    }
    if let (true, Some(img)) = (rec.log_images, utility.gain_image.as_ref()) {
        let (rgb, scale) = gain_colours(&img.gain_bits);
        warn_on_err("gain", s.log(paths::GAIN, &rerun::Image::from_rgb24(rgb, [img.width, img.height])));
        warn_on_err("gain scale", s.log(paths::GAIN_SCALE, &rerun::Scalars::single(scale as f64)));
    }
    let d = &detections.localized;
    warn_on_err(
        "detections",
        s.log(
            paths::DETECTIONS,
            &rerun::Points3D::new(d.iter().map(|x| v3(&x.position_m)))
                .with_labels(d.iter().map(|x| format!("{} {:.2}", x.class.label(), x.score)))
                .with_show_labels(false)
                .with_show_labels(false)
                .with_radii([0.005f32]),
        ),
    );
    let traj: Vec<[f32; 3]> = log.trajectory.iter().take(k + 1).map(|v| v3(&v.camera_m)).collect();
    if traj.len() >= 2 {
        warn_on_err("trajectory", s.log(paths::TRAJECTORY, &rerun::LineStrips3D::new([traj])));
    }
    let mut tracks: Vec<&nbv_core::tracker::Track> = tracked.iter().map(|n| &n.0).collect();
    tracks.sort_by_key(|t| t.id);
    warn_on_err(
        "tracks",
        s.log(
            paths::TRACKS,
            &rerun::Ellipsoids3D::from_centers_and_half_sizes(
                tracks.iter().map(|t| v3(&t.mean_m)),
                tracks.iter().map(|t| {
                    let e = t.covariance.symmetric_eigen();
                    let sd = e.eigenvalues.map(|l| l.max(0.0).sqrt() as f32);
                    [sd.x, sd.y, sd.z]
                }),
            )
            .with_quaternions(tracks.iter().map(|t| {
                let e = t.covariance.symmetric_eigen();
                let mut m = e.eigenvectors;
                if m.determinant() < 0.0 {
                    m.column_mut(2).neg_mut();
                }
                quat(&nalgebra::UnitQuaternion::from_matrix(&m))
            }))
            .with_labels(tracks.iter().map(|t| format!("track {} ({})", t.id, t.class().label())))
            .with_show_labels(false),
        ),
    );
    if rec.log_images {
        let occupied: Vec<_> = perception.grid.occupied_voxels(0.5).collect();
        let spec = perception.grid.spec();
        warn_on_err(
            "voxels",
            s.log(
                paths::OCCUPIED,
                &rerun::Points3D::new(occupied.iter().map(|(v, _, _)| v3(&spec.centre_of(*v))))
                    .with_colors(occupied.iter().map(|(_, _, c)| class_colour(*c)))
                    .with_radii([spec.resolution_m as f32 * 0.5]),
            ),
        );
    }
    if let Some(g) = planner.gradient {
        let c = view_before_move(&log, k);
        let scale = 0.05 / (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt().max(1e-12);
        warn_on_err(
            "gradient",
            s.log(
                paths::GRADIENT,
                &rerun::Arrows3D::from_vectors([[(g[0] * scale) as f32, (g[1] * scale) as f32, (g[2] * scale) as f32]])
                    .with_origins([c]),
            ),
        );
    }
    if !planner.candidates.is_empty() {
        warn_on_err(
            "candidates",
            s.log(
                paths::CANDIDATES,
                &rerun::Arrows3D::from_vectors(
                    planner.candidates.iter().map(|(v, _)| v3(&((v.target_m - v.camera_m).normalize() * 0.05))),
                )
                .with_origins(planner.candidates.iter().map(|(v, _)| v3(&v.camera_m)))
                .with_labels(planner.candidates.iter().map(|(_, u)| format!("{u:.0} bits")))
                .with_show_labels(false),
            ),
        );
    }
    if let Some(r) = log.records.last() {
        for (name, value) in [
            ("roi_coverage", r.roi_coverage),
            ("f1", r.f1),
            ("utility", r.utility.unwrap_or(f64::NAN)),
            ("utility_calls", r.utility_calls as f64),
            ("trajectory_m", r.trajectory_m),
        ] {
            if value.is_finite() {
                warn_on_err("metric", s.log(format!("{}/{name}", paths::METRICS), &rerun::Scalars::single(value)));
            }
        }
    }
}

fn view_before_move(log: &TrialLog, k: usize) -> [f32; 3] {
    log.trajectory.get(k).map(|v| v3(&v.camera_m)).unwrap_or([0.0; 3])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_work_view_looks_at_the_roi_from_above_and_beside_the_camera() {
        let roi = nalgebra::Vector3::new(0.65, 0.0, 1.0);
        let start = nalgebra::Vector3::new(-0.35, 0.0, 0.0);
        let f = Framing::on_roi(&roi, &start);
        assert_eq!(f.look_target_m, [0.65, 0.0, 1.0]);
        let eye = nalgebra::Vector3::new(f.eye_m[0] as f64, f.eye_m[1] as f64, f.eye_m[2] as f64) - roi;
        // Far enough back to hold the camera's path (which keeps near the start's distance).
        assert!((eye.norm() - Framing::DISTANCE_FACTOR * 0.35).abs() < 1e-5, "{}", eye.norm());
        assert!(eye.z > 0.0, "above the ROI");
        // Off the camera's line of sight to the ROI, so the camera's frustum does not hide it.
        let angle = eye.xy().normalize().dot(&start.xy().normalize()).acos();
        assert!((angle - Framing::BEARING_RAD).abs() < 1e-6, "{angle}");
    }

    #[test]
    fn the_gain_image_shows_structure_at_any_magnitude() {
        // The same pattern at 1000 bits and at 0.001 bits per ray gives the same colours.
        let pattern: Vec<f32> = (0..200).map(|i| (i % 50) as f32).collect();
        let (early, early_scale) = gain_colours(&pattern.iter().map(|g| g * 1000.0).collect::<Vec<_>>());
        let (late, late_scale) = gain_colours(&pattern.iter().map(|g| g * 0.001).collect::<Vec<_>>());
        assert_eq!(early, late);
        assert!((early_scale / late_scale - 1e6).abs() < 1.0, "{early_scale} {late_scale}");
        // Zero is black, the top of the scale yellow, and values in between are told apart.
        assert_eq!(early[0..3], [0, 0, 0]);
        assert_eq!(early[49 * 3..50 * 3], VIRIDIS[8]);
        let distinct: std::collections::BTreeSet<_> = early.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
        assert!(distinct.len() >= 45, "{} distinct colours for 50 levels", distinct.len());
        // An image without gain is black, with a zero scale.
        let (none, scale) = gain_colours(&[0.0; 12]);
        assert!(none.iter().all(|&c| c == 0) && scale == 0.0);
    }
}
