//! The score stage: the utility of each view taken, in the planner's measure, on the map before
//! its frame is fused (for the view's record and its gain image).

use bevy::prelude::*;

use nbv_core::utility::{GainImage, Utility, UtilityRequest};

use crate::planner::{PlannerOutput, ScoredMeasure};
use crate::{CurrentView, NbvSet, Perception, SensorCamera, TrialWarning, UtilitySettings};

/// The score stage: scores the view taken ([`ViewUtility`]) in [`NbvSet::Fuse`], before the
/// fusion, unless [`ViewScoring`] is off.
#[derive(Clone, Copy, Debug, Default)]
pub struct ScorePlugin;

impl Plugin for ScorePlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<ViewUtility>()
            .init_resource::<GainImageWanted>()
            .init_resource::<ViewScoring>()
            .init_resource::<ScoredMeasure>()
            .add_systems(Update, score_view.in_set(NbvSet::Fuse).before(crate::fuse::fuse));
    }
}

/// Whether [`ViewUtility`] carries the view's gain image. Computing it costs the voxel gain a
/// second march of every ray, so it is off unless something shows it: the Rerun recorder
/// turns it on when it logs images.
#[derive(Resource, Default, Clone, Copy, Debug, PartialEq, Eq)]
pub struct GainImageWanted(pub bool);

/// Whether each view's utility is scored ([`ViewUtility`]); a supervisor turns it off for views
/// no planner chose, on maps where it would cost more than the view (a scan's sweep, whose
/// "ROI" is the whole region).
#[derive(Resource, Clone, Copy, Debug, PartialEq, Eq)]
pub struct ViewScoring(pub bool);

impl Default for ViewScoring {
    fn default() -> Self {
        Self(true)
    }
}

/// The utility of the view taken in the planner's measure (I_s or G, evaluated on the map
/// before its frame was fused) and, when [`GainImageWanted`], its gain image.
#[derive(Resource, Default)]
pub struct ViewUtility {
    /// The utility's value, when evaluated (its `gradient` is not computed: zeros).
    pub utility: Option<Utility>,
    /// Per-ray gain image.
    pub gain_image: Option<GainImage>,
    /// The value is the planner's own evaluation of this view, not a second one (see
    /// [`PlannerOutput::evaluated`]).
    pub from_planner: bool,
}

/// How views are scored: whether at all, in which measure, with or without the gain image.
#[derive(bevy::ecs::system::SystemParam)]
pub(crate) struct ScoringChoice<'w> {
    scoring: Res<'w, ViewScoring>,
    measure: Res<'w, ScoredMeasure>,
    image_wanted: Res<'w, GainImageWanted>,
}

/// The utility of the view being taken, in the planner's measure ([`ScoredMeasure`]), on the
/// map before its frame is fused: for the record and the gain image (not a planner call, so
/// not counted). Taken from the planner's evaluations of the last tick when one of them was
/// this request ([`PlannerOutput::evaluated`]).
pub(crate) fn score_view(
    settings: Res<UtilitySettings>,
    camera: Single<(&SensorCamera, &CurrentView)>,
    perception: Res<Perception>,
    choice: ScoringChoice,
    planner: Res<PlannerOutput>,
    mut utility: ResMut<ViewUtility>,
    mut warnings: MessageWriter<TrialWarning>,
) {
    let ScoringChoice { scoring, measure, image_wanted } = choice;
    if !scoring.0 {
        *utility = ViewUtility::default();
        return;
    }
    let (sensor, view) = *camera;
    let request = UtilityRequest::new(&perception.grid, &sensor.intrinsics, &view.view, &settings.0)
        .with_measure(measure.0)
        .value_only();
    // The value is the same bits with or without the image (the image is a pass of its own).
    let request = if image_wanted.0 { request.with_gain_image() } else { request };
    // A planner that ranked candidates by value has usually evaluated this very view on this
    // very map (the carrier arrives at the proposal exactly, and nothing is fused between the
    // plan and this score): its result is this one's, bit for bit.
    if let Some(u) = planner.evaluated(&request.key()) {
        *utility = ViewUtility { utility: Some(*u), gain_image: None, from_planner: true };
        return;
    }
    *utility = match request.evaluate() {
        Ok(e) => ViewUtility { utility: Some(e.utility), gain_image: e.gain_image, from_planner: false },
        Err(e) => {
            warnings.write(TrialWarning::Utility { view: view.index, error: e });
            ViewUtility::default()
        }
    };
}
