//! The arm in the Bevy world.

use std::path::Path;
use std::sync::Arc;

use bevy::prelude::*;
use bevy_rapier3d::plugin::{RapierBevyComponentApply, RapierTransformPropagateSet};
use bevy_rapier3d::prelude::{
    ActiveCollisionTypes, ActiveEvents, Collider, CollidingEntities, CollisionGroups, Group, NoUserData, PhysicsSet,
    RapierPhysicsPlugin, Sensor, TimestepMode,
};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use nbv_core::camera::Viewpoint;
use nbv_core::motion::Contact;
use nbv_sim::config::RobotConfig;
use nbv_sim::convert::to_transform;
use nbv_sim::planner::{InvalidMotion, MotionCheck, MotionFailure, Reachability};
use nbv_sim::plant::PartKind;
use nbv_sim::scene::{ScenePart, SceneTruth};
use nbv_sim::{
    CarrierSystems, MoveArrived, MoveRefused, MoveRequested, NbvSet, SceneContact, SceneSpawnSystems, SensorCamera,
    TrialWarning,
};

use crate::collision::{link_shape, ArmCollision};
use crate::model::{ArmModel, Joints, DOF};
use crate::motion::{ArmPlanner, JointPath, MotionSettings};
use crate::RobotError;

/// Joints the start configuration is chosen nearest to: the IRB 1200's calibration pose.
pub const HOME_JOINTS: Joints = [0.0; DOF];

/// The arm's planner (model, IK, collision world), shared with the motion checks.
#[derive(Resource, Clone)]
pub struct Arm(pub Arc<ArmPlanner>);

/// A move in progress.
#[derive(Clone, Debug)]
pub struct ActiveMove {
    /// The joint path.
    pub path: JointPath,
    /// Time spent on it so far, seconds.
    pub elapsed_s: f64,
    /// The viewpoint it ends at.
    pub goal: Viewpoint,
}

/// The arm's state: joints and the move in progress, a component of the arm's entity (the root
/// of its links, whose `Transform` is the arm's base in the world). The links' poses follow
/// from it on the link entities ([`ArmLink`]).
#[derive(Component, Clone, Debug)]
pub struct ArmState {
    /// Current joints, radians.
    pub joints: Joints,
    /// The move in progress.
    pub active: Option<ActiveMove>,
    /// Simulated time, seconds.
    pub time_s: f64,
    /// Simulated time per tick, seconds.
    pub tick_s: f64,
}

/// A link entity; `index` is the link's index in the model. The links form the URDF's
/// transform hierarchy: each is a child (`ChildOf`) of its parent link, its `Transform` the
/// pose in the parent's frame; the root link is a child of the arm's entity ([`ArmState`]).
/// The camera entity is a child of the optical frame's link, at its origin, so its
/// `GlobalTransform` follows the arm between views too.
#[derive(Component, Clone, Copy, Debug)]
pub struct ArmLink {
    /// Index into [`ArmModel::links`].
    pub index: usize,
}

/// Puts the arm into the simulation as the camera's carrier.
pub struct ArmPlugin {
    planner: Arc<ArmPlanner>,
    start: Joints,
    tick_s: f64,
    /// The contact of a start view that only colliding joint configurations take.
    start_contact: Option<Contact>,
}

/// The start view's contact, for the trial log once (taken by the system that logs it).
#[derive(Resource)]
struct StartContact(Option<Contact>);

struct ArmReach {
    planner: Arc<ArmPlanner>,
    joints: Joints,
}

impl MotionCheck for ArmReach {
    fn check(&self, view: &Viewpoint) -> Result<(), MotionFailure> {
        view.validate().map_err(|e| MotionFailure::Invalid(InvalidMotion::Viewpoint(e)))?;
        self.planner.plan(&self.joints, &view.pose()).map(|_| ())
    }

    /// Some inverse-kinematics solution within the joint limits (turns taken nearest the home
    /// configuration, not the current joints, so the answer is the same from every start) is
    /// free of collisions.
    fn can_hold(&self, view: &Viewpoint) -> bool {
        view.validate().is_ok()
            && self
                .planner
                .solutions(&HOME_JOINTS, &view.pose())
                .is_ok_and(|sols| sols.iter().any(|q| self.planner.contact(q).is_none()))
    }
}

impl ArmPlugin {
    /// Loads the arm, places it, builds its collision world from the scene and solves the
    /// start view. Errors on a bad URDF or a start view the arm cannot reach; a start view
    /// that reaches but collides is kept with a warning (the trial defines it).
    pub fn new(robot: &RobotConfig, scene: &SceneTruth) -> Result<Self, RobotError> {
        let model = match &robot.urdf {
            Some(path) => ArmModel::from_urdf_file(Path::new(path))?,
            None => ArmModel::irb1200(),
        };
        let base = Isometry3::from_parts(
            Translation3::from(robot.base_m),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), robot.base_yaw_rad),
        );
        let leaves = robot.leaves_are_obstacles;
        let obstacles = scene.shapes_of(|k| leaves || !matches!(k, PartKind::Leaflet | PartKind::Petiole));
        let collision = ArmCollision::new(&model, base, robot.clearance_m).with_scene(obstacles);
        let settings = MotionSettings { speed_fraction: robot.speed_fraction, ..MotionSettings::default() };
        let planner = ArmPlanner::new(model, base, collision, settings)?;
        let view = scene.start_view;
        let sols = planner
            .solutions(&HOME_JOINTS, &view.pose())
            .map_err(|failure| RobotError::StartUnreachable { camera_m: view.camera_m.into(), failure })?;
        let (start, start_contact) = match sols.iter().find(|q| planner.contact(q).is_none()) {
            Some(q) => (*q, None),
            None => (sols[0], Some(planner.contact(&sols[0]).expect("all solutions collide"))),
        };
        Ok(Self { planner: Arc::new(planner), start, tick_s: robot.tick_s, start_contact })
    }

    /// The start joints, radians.
    pub fn start_joints(&self) -> Joints {
        self.start
    }

    /// The planner (model, IK, collisions).
    pub fn planner(&self) -> &Arc<ArmPlanner> {
        &self.planner
    }
}

impl Plugin for ArmPlugin {
    fn build(&self, app: &mut App) {
        let planner = self.planner.clone();
        let state = ArmState { joints: self.start, active: None, time_s: 0.0, tick_s: self.tick_s };
        app.insert_resource(StartContact(self.start_contact.clone()))
            .insert_resource(Reachability(Arc::new(ArmReach { planner: planner.clone(), joints: self.start })))
            .insert_resource(Arm(planner))
            .add_systems(Startup, (spawn_arm(state).after(SceneSpawnSystems), log_setup_warnings))
            .add_systems(
                Update,
                (drive_arm, update_links, update_reachability).chain().in_set(NbvSet::Move).in_set(CarrierSystems),
            )
            .add_systems(
                Update,
                monitor_scene_contacts.after(PhysicsSet::Writeback).in_set(NbvSet::Move).in_set(CarrierSystems),
            );
        add_contact_detection(app, self.tick_s);
    }
}

/// Runs bevy_rapier3d's pipeline in the arm's move, between the links' update and the contact
/// monitor, so that the contacts a move makes are found in the tick it makes them: rapier syncs
/// the colliders from the entities' `GlobalTransform`s (propagating them itself), steps (no
/// rigid bodies, so no dynamics: only its broad and narrow phases), and writes the links'
/// `CollidingEntities`.
fn add_contact_detection(app: &mut App, tick_s: f64) {
    type Rapier = RapierPhysicsPlugin<NoUserData>;
    app.add_plugins(Rapier::default().with_default_system_setup(false))
        .insert_resource(TimestepMode::Fixed { dt: tick_s as f32, substeps: 1 })
        .configure_sets(
            Update,
            (PhysicsSet::SyncBackend, PhysicsSet::StepSimulation, PhysicsSet::Writeback)
                .chain()
                .after(update_links)
                .in_set(NbvSet::Move),
        )
        .configure_sets(Update, RapierTransformPropagateSet.in_set(PhysicsSet::SyncBackend))
        .configure_sets(Update, RapierBevyComponentApply.in_set(PhysicsSet::SyncBackend))
        .add_systems(Update, Rapier::get_systems(PhysicsSet::SyncBackend))
        .add_systems(Update, Rapier::get_systems(PhysicsSet::StepSimulation))
        .add_systems(Update, Rapier::get_systems(PhysicsSet::Writeback));
}

/// Hands the start view's contact to the trial log once, whichever plugin was added first.
fn log_setup_warnings(mut start: ResMut<StartContact>, mut warnings: MessageWriter<TrialWarning>) {
    warnings.write_batch(start.0.take().map(TrialWarning::StartInCollision));
}

/// The start-up system that spawns the arm's entity (with `state`, at the base), its links
/// below it, and makes the camera a child of the optical frame's link.
fn spawn_arm(state: ArmState) -> impl FnMut(Commands, Res<Arm>, Single<Entity, With<SensorCamera>>) {
    move |commands, arm, camera| spawn_arm_entities(commands, &arm, *camera, state.clone())
}

fn spawn_arm_entities(mut commands: Commands, arm: &Arm, camera: Entity, state: ArmState) {
    let model = &arm.0.model;
    let poses = model.local_poses(&state.joints);
    let root = commands.spawn((Name::new("arm"), to_transform(&arm.0.base), state)).id();
    let links: Vec<Entity> = model
        .links
        .iter()
        .enumerate()
        .map(|(i, link)| {
            let mut e = commands.spawn((Name::new(link.name.clone()), ArmLink { index: i }, to_transform(&poses[i])));
            if let Some(shape) = link_shape(&link.collisions, 0.0) {
                // A sensor: rapier tests it against the scene's (fixed) colliders exactly, with
                // no contact response, and never against the other links.
                e.insert((
                    Collider::from(shape),
                    Sensor,
                    ActiveCollisionTypes::default() | ActiveCollisionTypes::STATIC_STATIC,
                    ActiveEvents::COLLISION_EVENTS,
                    CollisionGroups::new(Group::GROUP_1, Group::GROUP_2),
                    CollidingEntities::default(),
                ));
            }
            e.id()
        })
        .collect();
    for (child, parent) in model.parents().into_iter().enumerate() {
        let parent = parent.map_or(root, |p| links[p]);
        commands.entity(links[child]).insert(ChildOf(parent));
    }
    commands.entity(camera).insert((ChildOf(links[model.camera_link]), Transform::IDENTITY));
}

/// Starts a move on each request (or refuses it: the camera then stays), advances the active
/// move and reports the arrival.
fn drive_arm(
    arm: Res<Arm>,
    mut state: Single<&mut ArmState>,
    mut requests: MessageReader<MoveRequested>,
    mut arrivals: MessageWriter<MoveArrived>,
    mut refusals: MessageWriter<MoveRefused>,
) {
    for r in requests.read() {
        match arm.0.plan(&state.joints, &r.goal.pose()) {
            Ok(path) => state.active = Some(ActiveMove { path, elapsed_s: 0.0, goal: r.goal }),
            Err(e) => {
                refusals.write(MoveRefused { reason: e });
            }
        }
    }
    if state.active.is_none() {
        return;
    }
    let tick = state.tick_s;
    state.time_s += tick;
    let active = state.active.as_mut().expect("a move is active");
    active.elapsed_s += tick;
    let done = active.elapsed_s >= active.path.duration_s;
    let q = if done { active.path.goal } else { active.path.at(active.elapsed_s) };
    let (reached, path_m) = (active.goal, active.path.camera_path_m);
    state.joints = q;
    if done {
        state.active = None;
        arrivals.write(MoveArrived { reached, path_m });
    }
}

/// The joint state onto the link entities (each link's pose relative to its parent), when it
/// changed.
fn update_links(arm: Res<Arm>, state: Single<Ref<ArmState>>, mut links: Query<(&ArmLink, &mut Transform)>) {
    if !state.is_changed() {
        return;
    }
    let poses = arm.0.model.local_poses(&state.joints);
    for (link, mut t) in &mut links {
        *t = to_transform(&poses[link.index]);
    }
}

/// Hands the planners a motion check from the arm's joints, each time the arm is at rest (the
/// check keeps the joints it starts from; the arm's entity stays their one home).
fn update_reachability(arm: Res<Arm>, state: Single<&ArmState>, mut reach: ResMut<Reachability>) {
    if state.active.is_none() {
        *reach = Reachability(Arc::new(ArmReach { planner: arm.0.clone(), joints: state.joints }));
    }
}

/// Reports the scene parts the arm's links touch whenever its joints change, exactly (no
/// clearance), as rapier found them this tick ([`add_contact_detection`]). The arm's planner
/// keeps its clearance from the obstacles it knows (by default every part but leaflets and
/// petioles), so what this finds is mostly the arm brushing leaves; it is reported as a
/// [`SceneContact`] for the trial's count.
fn monitor_scene_contacts(
    state: Single<Ref<ArmState>>,
    links: Query<&CollidingEntities, With<ArmLink>>,
    parts: Query<&ScenePart>,
    mut contacts: MessageWriter<SceneContact>,
) {
    if !state.is_changed() {
        return;
    }
    let mut touched: Vec<u32> =
        links.iter().flat_map(|c| c.iter()).filter_map(|e| parts.get(e).ok()).map(|p| p.index).collect();
    if !touched.is_empty() {
        touched.sort_unstable();
        touched.dedup();
        contacts.write(SceneContact { parts: touched });
    }
}
