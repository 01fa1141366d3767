//! The plan stage's frame: the planner's output, reset each view before the supervisor and the
//! planner run, and the sets they run in. The planners themselves are plugins of their own.

use bevy::prelude::*;

use crate::planner::{PlannerOutput, PlannerSuspended, RoiChanged};
use crate::{NbvSet, PlannerSystems, SupervisorSystems};

/// The plan stage's frame: owns [`PlannerOutput`] (reset at the start of [`NbvSet::Plan`]),
/// [`PlannerSuspended`] and [`RoiChanged`], and orders [`SupervisorSystems`] before
/// [`PlannerSystems`].
#[derive(Clone, Copy, Debug, Default)]
pub struct PlanPlugin;

impl Plugin for PlanPlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<PlannerOutput>()
            .init_resource::<PlannerSuspended>()
            .add_message::<RoiChanged>()
            .configure_sets(Update, SupervisorSystems.in_set(NbvSet::Plan).before(PlannerSystems))
            .add_systems(Update, clear_planner_output.in_set(NbvSet::Plan).before(SupervisorSystems));
    }
}

/// Resets the planner's output for this view.
pub(crate) fn clear_planner_output(mut out: ResMut<PlannerOutput>) {
    *out = PlannerOutput::default();
}
