//! The move stage: the protocol between the sim and the camera's carrier (a move requested,
//! arrived or refused), the check of each proposal against the view constraints, the view
//! tick, and the free camera, the simplest carrier.

use bevy::prelude::*;

use nbv_core::camera::Viewpoint;

use crate::planner::{PlannerOutput, Reachability, ViewConstraints};
use crate::{CarrierSystems, CurrentView, NbvSet, Refusal, RunningPlanner, TrialLog, TrialWarning, ViewBudget};

/// The move stage: hands the planner's checked proposal to the carrier in [`NbvSet::Act`],
/// applies the carrier's answer and decides the view tick in [`NbvSet::Move`], after
/// [`CarrierSystems`], and counts the carrier's scene contacts.
#[derive(Clone, Debug)]
pub struct MotionPlugin {
    /// The views the camera may take (the camera region V^C, looking into the map).
    pub constraints: ViewConstraints,
}

impl Plugin for MotionPlugin {
    fn build(&self, app: &mut App) {
        app.insert_resource(self.constraints)
            .init_resource::<Reachability>()
            .init_resource::<MoveInFlight>()
            .insert_resource(ViewTick(true))
            .add_message::<MoveRequested>()
            .add_message::<MoveArrived>()
            .add_message::<MoveRefused>()
            .add_message::<SceneContact>()
            .add_systems(Update, act.in_set(NbvSet::Act))
            .add_systems(Update, (complete_move, decide_view_tick).chain().in_set(NbvSet::Move).after(CarrierSystems))
            .add_systems(Update, count_scene_contacts.in_set(NbvSet::Move).after(CarrierSystems));
    }
}

/// The free camera as the camera's carrier: it jumps straight to each requested viewpoint in
/// one tick (no reach limits, no collisions). Add it, or a robot's carrier plugin that answers
/// [`MoveRequested`] with [`MoveArrived`] or [`MoveRefused`] (as `nbv_robot::ArmPlugin` does),
/// beside [`NbvSimPlugins`](crate::NbvSimPlugins): exactly one carrier per trial. A carrier also
/// places the camera entity ([`SensorCamera`](crate::SensorCamera)): the free camera writes its
/// `Transform` at each view it reaches; the arm parents it to its optical frame, so it rides
/// along between views.
pub struct FreeCameraPlugin;

impl Plugin for FreeCameraPlugin {
    fn build(&self, app: &mut App) {
        // The free camera has no parent: its `Transform` is its pose in the world, put at each
        // view it reaches (a robot's carrier parents the camera to its optical frame instead).
        app.add_systems(Update, teleport_camera.in_set(NbvSet::Move).in_set(CarrierSystems))
            .add_systems(Update, place_camera.in_set(NbvSet::Move).after(complete_move));
    }
}

/// The camera's carrier touches scene parts this tick: the arm's links against the part
/// entities' colliders (sent by the carrier, at most once per tick; the free camera never does).
#[derive(Message, Debug, Clone, PartialEq, Eq)]
pub struct SceneContact {
    /// The touched parts' indices ([`crate::scene::ScenePart::index`]), ascending.
    pub parts: Vec<u32>,
}

/// Counts the ticks in which the carrier touched the scene and the parts it touched (one system
/// owns the counts).
pub(crate) fn count_scene_contacts(mut contacts: MessageReader<SceneContact>, mut log: ResMut<TrialLog>) {
    let mut touched = false;
    for contact in contacts.read() {
        touched = true;
        log.scene_parts_touched.extend(&contact.parts);
    }
    log.scene_contact_ticks += touched as u32;
}

/// `act` asks the camera's carrier to take the camera to the next view (a message; exactly one
/// per planned view, the current view itself when the camera is to stay).
#[derive(Message, Debug, Clone, Copy)]
pub struct MoveRequested {
    /// The viewpoint to reach.
    pub goal: Viewpoint,
}

/// The carrier has brought the camera to the requested view.
#[derive(Message, Debug, Clone, Copy)]
pub struct MoveArrived {
    /// The viewpoint reached.
    pub reached: Viewpoint,
    /// Length of the camera's path, metres.
    pub path_m: f64,
}

/// The carrier cannot take the camera to the requested view; the camera stays where it is.
#[derive(Message, Debug, Clone)]
pub struct MoveRefused {
    /// Why: out of reach, a collision on the way, or a malformed request.
    pub reason: crate::planner::MotionFailure,
}

/// True from a [`MoveRequested`] until its [`MoveArrived`] or [`MoveRefused`] is applied: no view
/// is taken while the camera moves (owned by the sim's motion systems).
#[derive(Resource, Default, Debug, Clone, Copy)]
pub struct MoveInFlight(pub bool);

/// True on ticks where a view is taken (the camera is at rest); decided at the end of
/// [`crate::NbvSet::Move`] and constant for the rest of the tick.
#[derive(Resource, Default, Debug, Clone, Copy)]
pub struct ViewTick(pub bool);

/// Run condition: a view is taken this tick.
pub fn view_tick(tick: Res<ViewTick>) -> bool {
    tick.0
}

/// Puts the camera entity's `Transform` at its view once a move completes.
pub(crate) fn place_camera(mut camera: Query<(&CurrentView, &mut Transform), Changed<CurrentView>>) {
    for (view, mut t) in &mut camera {
        *t = crate::convert::to_transform(&view.view.pose());
    }
}

/// What `act` sends: the move request to the carrier (and the flag that one is in flight), and
/// a warning when the proposal breaks the constraints.
#[derive(bevy::ecs::system::SystemParam)]
pub(crate) struct ActOutputs<'w> {
    requests: MessageWriter<'w, MoveRequested>,
    in_flight: ResMut<'w, MoveInFlight>,
    warnings: MessageWriter<'w, TrialWarning>,
}

/// Asks the camera's carrier for the planner's proposal after checking it against the
/// constraints; a proposal outside them is reported, counted, and the camera stays.
pub(crate) fn act(
    budget: Res<ViewBudget>,
    planner_name: Res<RunningPlanner>,
    constraints: Res<ViewConstraints>,
    planner: Res<PlannerOutput>,
    view: Single<&CurrentView>,
    mut log: ResMut<TrialLog>,
    mut out: ActOutputs,
) {
    log.utility_calls += planner.utility_calls;
    log.motion_failures += planner.motion_failures;
    if view.index >= budget.0 {
        return;
    }
    // The planner should have asked the constraints and the carrier already; a refusal here is
    // its mistake, counted once. The carrier's own answer comes back as a message.
    let next = match planner.proposal {
        Some(p) => match constraints.check(&p) {
            Ok(()) => p,
            Err(e) => {
                out.warnings.write(log.refused(view.index + 1, &planner_name.0, Refusal::Constraints(e)));
                view.view
            }
        },
        None => view.view,
    };
    out.requests.write(MoveRequested { goal: next });
    out.in_flight.0 = true;
}

/// Applies the carrier's answer: the camera is at the reached view (the view index advances)
/// after travelling its path, or, refused, stays where it is (the index advances too: the view
/// is taken again) and the refusal is counted.
pub(crate) fn complete_move(
    planner_name: Res<RunningPlanner>,
    mut arrivals: MessageReader<MoveArrived>,
    mut refusals: MessageReader<MoveRefused>,
    mut view: Single<&mut CurrentView>,
    mut in_flight: ResMut<MoveInFlight>,
    mut log: ResMut<TrialLog>,
    mut warnings: MessageWriter<TrialWarning>,
) {
    for a in arrivals.read() {
        view.view = a.reached;
        view.index += 1;
        log.camera_path_m += a.path_m;
        in_flight.0 = false;
    }
    for r in refusals.read() {
        warnings.write(log.refused(view.index + 1, &planner_name.0, Refusal::Carrier(r.reason.clone())));
        view.index += 1;
        in_flight.0 = false;
    }
}

/// The free camera's move: straight to the goal in one tick.
pub(crate) fn teleport_camera(
    view: Single<&CurrentView>,
    mut requests: MessageReader<MoveRequested>,
    mut arrivals: MessageWriter<MoveArrived>,
) {
    for r in requests.read() {
        arrivals.write(MoveArrived { reached: r.goal, path_m: (r.goal.camera_m - view.view.camera_m).norm() });
    }
}

/// Decides whether this tick takes a view (the camera is at rest).
pub(crate) fn decide_view_tick(in_flight: Res<MoveInFlight>, mut tick: ResMut<ViewTick>) {
    tick.0 = !in_flight.0;
}
