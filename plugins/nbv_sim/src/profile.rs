//! Where a trial's time goes: wall time per pipeline stage, measured between the stages.
//!
//! [`StageProfilePlugin`] puts a clock system at every boundary of the chained [`NbvSet`]s (and
//! between the visibility and detection, and the scoring and fusion, systems inside them). Each
//! clock charges the time since the previous one to the stage that just ended, so the stages
//! add up to the whole run: what no stage holds (Bevy's other schedules, messages, the app's own
//! bookkeeping) is charged to "between ticks", and the time from building the plugin to the
//! first tick to "start-up". With the single-threaded executor and a one-thread rayon pool, as
//! the experiment sweeps run trials, wall time per stage is its CPU time on one core.
//!
//! The clocks only read the time and write [`StageProfile`], so a profiled trial computes the
//! same numbers as any other; without the plugin nothing is added to the schedule.

use std::time::{Duration, Instant};

use bevy::prelude::*;
use strum::{EnumCount, IntoEnumIterator};

use crate::NbvSet;

/// One stage of a view, in pipeline order; its name for tables is the variant's in kebab case.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, strum::EnumIter, strum::EnumCount, strum::IntoStaticStr,
)]
#[strum(serialize_all = "kebab-case")]
pub enum Stage {
    /// From building the sim plugin to the first tick (spawning the scene, start-up systems).
    StartUp,
    /// The carrier: the arm's motion along its path, or the free camera's jump; the view tick.
    Move,
    /// Rendering the RGB-D frame.
    Sense,
    /// Every node's true visibility in the frame (the detector's ground truth).
    Visibility,
    /// The simulated detector and the 3D localisation of its masks.
    Detect,
    /// The utility of the view taken and its gain image, before fusion.
    Score,
    /// Fusing depth and labels into the voxel grid.
    Fuse,
    /// The node tracker.
    Track,
    /// The planner plugin (its utility evaluations and reachability queries).
    Plan,
    /// Checking the proposal and asking the carrier (the arm's motion planning happens in
    /// `Move` on the next tick).
    Act,
    /// Coverage, F1 against the ground truth, detection and σ.
    Evaluate,
    /// The Rerun recorder, when recording.
    Record,
    /// Everything outside the stages: Bevy's other schedules and the time between ticks.
    #[strum(serialize = "between ticks")]
    BetweenTicks,
}

impl Stage {
    /// Short name for tables.
    pub fn name(self) -> &'static str {
        self.into()
    }
}

/// Accumulated wall time per stage.
#[derive(Resource, Clone, Debug)]
pub struct StageProfile {
    /// When the previous clock ran (the plugin's build before the first).
    last: Instant,
    /// Whether the first tick has started (until then the time is start-up).
    started: bool,
    /// Time per stage, indexed by its declaration order.
    totals: [Duration; Stage::COUNT],
}

impl Default for StageProfile {
    fn default() -> Self {
        Self { last: Instant::now(), started: false, totals: [Duration::ZERO; Stage::COUNT] }
    }
}

impl StageProfile {
    /// Time spent in `stage` so far.
    pub fn total(&self, stage: Stage) -> Duration {
        self.totals[stage as usize]
    }

    /// Every stage with its time, in table order.
    pub fn stages(&self) -> impl Iterator<Item = (Stage, Duration)> + '_ {
        Stage::iter().zip(self.totals)
    }

    /// The sum over the stages.
    pub fn sum(&self) -> Duration {
        self.totals.iter().sum()
    }

    fn charge(&mut self, stage: Stage) {
        let now = Instant::now();
        self.totals[stage as usize] += now - self.last;
        self.last = now;
    }
}

/// Measures the wall time of every stage of the trial into [`StageProfile`].
pub struct StageProfilePlugin;

impl Plugin for StageProfilePlugin {
    fn build(&self, app: &mut App) {
        app.insert_resource(StageProfile::default())
            .add_systems(Update, tick_starts.before(NbvSet::Move))
            .add_systems(Update, clock(Stage::Move).after(NbvSet::Move).before(NbvSet::Sense))
            .add_systems(Update, clock(Stage::Sense).after(NbvSet::Sense).before(NbvSet::Detect))
            .add_systems(
                Update,
                clock(Stage::Visibility)
                    .in_set(NbvSet::Detect)
                    .after(crate::detect::measure_visibility)
                    .before(crate::detect::detect),
            )
            .add_systems(Update, clock(Stage::Detect).after(NbvSet::Detect).before(NbvSet::Fuse))
            .add_systems(
                Update,
                clock(Stage::Score).in_set(NbvSet::Fuse).after(crate::score::score_view).before(crate::fuse::fuse),
            )
            .add_systems(Update, clock(Stage::Fuse).after(NbvSet::Fuse).before(NbvSet::Track))
            .add_systems(Update, clock(Stage::Track).after(NbvSet::Track).before(NbvSet::Measure))
            // A trial's view metrics are measured before planning; their time is the evaluation's.
            .add_systems(Update, clock(Stage::Evaluate).after(NbvSet::Measure).before(NbvSet::Plan))
            .add_systems(Update, clock(Stage::Plan).after(NbvSet::Plan).before(NbvSet::Act))
            .add_systems(Update, clock(Stage::Act).after(NbvSet::Act).before(NbvSet::Evaluate))
            .add_systems(Update, clock(Stage::Evaluate).after(NbvSet::Evaluate))
            // Record runs in PostUpdate; its time includes the transform propagation before it.
            .add_systems(PostUpdate, clock(Stage::Record).after(NbvSet::Record));
    }
}

/// The clock at the start of a tick: what passed since the last clock was start-up (before the
/// first tick) or between ticks.
fn tick_starts(mut profile: ResMut<StageProfile>) {
    let stage = if profile.started { Stage::BetweenTicks } else { Stage::StartUp };
    profile.started = true;
    profile.charge(stage);
}

/// The clock at the end of `stage`.
fn clock(stage: Stage) -> impl FnMut(ResMut<StageProfile>) {
    move |mut profile: ResMut<StageProfile>| profile.charge(stage)
}
