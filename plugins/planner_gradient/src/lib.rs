//! # planner_gradient
//!
//! GradientNBV (paper §IV-D): one utility evaluation per view gives I_s(ξ_k) and its exact
//! gradient, and the viewpoint moves uphill, ξ_{k+1} = Π(ξ_k + α ∂f/∂ξ), where Π projects p_c
//! into the camera region V^C and p_t into the ROI.
//!
//! # Objective and step size
//! I_s in bits grows with the number of rays (518 400 at full resolution), so α = 0.065 on its
//! raw gradient would move the camera by kilometres. Plain ascent therefore climbs the mean gain
//! per ROI ray, f = I_s / N_ROI, where N_ROI is the number of rays inside the image rectangle
//! bounding the ROI's projection at ξ_k (held fixed for the step): the same direction as
//! ∂I_s/∂ξ, with a scale that depends neither on the image size nor on how large the ROI
//! appears. With the paper's α = 0.065 the first steps move the camera by several centimetres,
//! and the steps shrink as the ROI gets explored and the gain falls — the smooth, short
//! trajectories of the paper. A step is capped at `max_step_m` for p_c and for p_t.
//!
//! Adam on −log(mean gain) with learning rate 0.03 (the authors' released code) is an option;
//! Adam normalises its steps, so they do not shrink with the gain.
//!
//! With `objective: voxel_gain` (or `voxel_gain_chord`) the ascent climbs the voxel gain G
//! (each ROI voxel counted once) instead of I_s, as f = G · N_s / |ROI| with N_s = edge / Δt the samples a ray takes
//! across the ROI: on a clear ROI seen face on every ROI ray's I_s is N_s·H and every voxel's
//! G is H, so the two f agree there and α = 0.065 means the same step.
//!
//! # Settling
//! With a fixed α the camera keeps oscillating once the visible ROI is explored: the remaining
//! gain (partly observed voxels at the ROI's boundary) keeps a gradient whose direction flips
//! from view to view. With `settle` (the default) the step size is halved each time the camera's
//! step turns back against the previous one (negative dot product of the camera displacements
//! actually taken, after projection onto the constraints), so the ascent settles where
//! the paper's does; `settle: false` is the paper's fixed α.
//!
//! # A hidden ROI
//! The paper's prior (p_s = 0.5) sits on the ROI alone, so when the start view sees none of the
//! ROI (a leaf or the occluder in front of all of it) I_s and its gradient are exactly 0 and the
//! camera never moves. `prior_margin_m` puts the prior also on the unobserved voxels around the
//! ROI, as the authors' released code does (±25 voxels): the unknown space next to the ROI then
//! pulls the camera round the occluder. The default keeps the paper's prior.
//!
//! # Motion failures
//! When the arm cannot take the new viewpoint (out of reach, colliding), the step is halved and
//! tried again, up to [`MAX_MOTION_TRIES`] times; then the camera stays for this view.

use bevy::prelude::*;
use nalgebra::Vector6;

use nbv_core::camera::Viewpoint;
use nbv_core::utility::{Objective, UtilityConfig, UtilityRequest};
use nbv_sim::planner::{
    anchored_view, ascent_step, cap_step, planning_needed, PlannerInputs, PlannerOutput, RoiChanged, ScoredMeasure,
    MAX_MOTION_TRIES,
};
use nbv_sim::registry::{Planner, Reference};
use nbv_sim::{ConfigError, NbvSet, PlannerSystems};

#[cfg(feature = "clap")]
pub mod cli;
mod params;
/// An [`Optimizer`]'s kind without its settings: `--gradient-optimizer`'s values, named as
/// trial files name the optimiser's `kind`.
pub use params::OptimizerKind;
pub use params::{GradientParams, Optimizer};

/// GradientNBV as the app registers it (`"planner": {"gradient": {…}}`).
pub struct GradientNbv;

impl Planner for GradientNbv {
    const NAME: &'static str = "gradient";
    const DISPLAY_NAME: &'static str = "GradientNBV";
    const SUMMARY: &'static str = "GradientNBV: gradient ascent on the utility, one utility call per view";
    const SEED_TAG: Option<u64> = None;
    const RUNS_BY_DEFAULT: bool = true;
    const REFERENCE_FOR: &'static [Reference] = &[Reference::Path];
    type Params = GradientParams;
    type Plugin = GradientPlannerPlugin;

    fn plugin(params: GradientParams) -> GradientPlannerPlugin {
        GradientPlannerPlugin { params }
    }

    fn validate(params: &GradientParams) -> Result<(), ConfigError> {
        params.validate()
    }

    #[cfg(feature = "clap")]
    fn flags() -> Vec<clap::Arg> {
        use clap::Args as _;
        cli::GradientFlags::augment_args(clap::Command::new(Self::NAME)).get_arguments().cloned().collect()
    }

    #[cfg(feature = "clap")]
    fn params_from_flags(matches: &clap::ArgMatches) -> GradientParams {
        use clap::FromArgMatches as _;
        // The registry calls this with the matches of a command its flags were added to.
        cli::GradientFlags::from_arg_matches(matches).expect("GradientNBV's flags were added to the command").params()
    }
}

/// Adds GradientNBV with its parameters (checked ones: [`GradientParams::validate`]).
#[derive(Default)]
pub struct GradientPlannerPlugin {
    /// The planner's parameters.
    pub params: GradientParams,
}

#[derive(Resource)]
struct GradientState {
    params: GradientParams,
    adam_m: Vector6<f64>,
    adam_v: Vector6<f64>,
    adam_t: i32,
    /// Camera part of the last planned step, for the settling rule.
    last_camera_step: Option<[f64; 3]>,
    /// Current multiplier of α (halved on every reversal).
    step_scale: f64,
}

impl GradientState {
    /// The state at the start of a trial, or of a new ROI.
    fn fresh(params: GradientParams) -> Self {
        Self {
            params,
            adam_m: Vector6::zeros(),
            adam_v: Vector6::zeros(),
            adam_t: 0,
            last_camera_step: None,
            step_scale: 1.0,
        }
    }
}

impl Plugin for GradientPlannerPlugin {
    fn build(&self, app: &mut App) {
        app.insert_resource(GradientState::fresh(self.params))
            .insert_resource(ScoredMeasure(self.params.objective))
            .add_systems(
                Update,
                (reset_on_new_roi, plan_gradient.run_if(planning_needed))
                    .chain()
                    .in_set(NbvSet::Plan)
                    .in_set(PlannerSystems),
            );
    }
}

/// A new ROI (a scan's next node) starts the ascent afresh: the settled step scale and Adam's
/// moments belong to the last ROI's landscape.
fn reset_on_new_roi(mut changes: MessageReader<RoiChanged>, mut state: ResMut<GradientState>) {
    if changes.read().last().is_some() {
        *state = GradientState::fresh(state.params);
    }
}

/// The settling rule: halve the step scale when the camera's step turns back, then apply it.
///
/// `taken` maps a step to the camera displacement it would really produce (after projection
/// onto the constraints). Reversals are judged on that, not on the raw step: with the camera
/// pinned against a face of its region, the raw step's push into the face (clipped away every
/// time) would otherwise hide a sideways step flipping back and forth.
fn settle(state: &mut GradientState, step: &mut Vector6<f64>, taken: impl Fn(&Vector6<f64>) -> [f64; 3]) {
    let camera = taken(&(*step * state.step_scale));
    if let Some(last) = state.last_camera_step {
        if camera.iter().zip(&last).map(|(a, b)| a * b).sum::<f64>() < 0.0 {
            state.step_scale *= 0.5;
        }
    }
    state.last_camera_step = Some(camera);
    *step *= state.step_scale;
}

fn plan_gradient(inputs: PlannerInputs, mut state: ResMut<GradientState>, mut out: ResMut<PlannerOutput>) {
    let PlannerInputs { utility, view, sensor, perception, tracked, constraints, reach } = inputs;
    let current = anchored_view(&view.view, &tracked.tracks(), &constraints);
    let objective = match state.params.optimizer {
        Optimizer::Ascent { .. } => Objective::Sum,
        Optimizer::Adam { .. } => Objective::LogMean,
    };
    let utility_cfg = UtilityConfig { objective, ..utility.0 };
    let request = UtilityRequest::new(&perception.grid, &sensor.intrinsics, &current, &utility_cfg);
    let request = request.with_measure(state.params.objective).with_prior_margin(state.params.prior_margin_m);
    let u = match out.evaluate_with(request) {
        Ok(u) => u,
        Err(e) => {
            warn!("gradient: utility failed at {current:?}: {e}");
            out.proposal = Some(current);
            return;
        }
    };
    out.current_utility = Some(u.gain_bits);
    out.gradient = Some(u.gradient);
    let g = u.gradient;
    // The viewpoint a step (scaled by `scale`) leads to, projected onto the constraints.
    let xi = current.xi();
    let stepped = |s: &Vector6<f64>, scale: f64| constraints.project(&Viewpoint::from_xi(&(xi + s * scale)));
    let mut step = Vector6::zeros();
    if u.gain_bits > 0.0 && g.iter().all(|x| x.is_finite()) {
        let params = state.params;
        match params.optimizer {
            Optimizer::Ascent { step_size } => {
                step = ascent_step(&u, params.objective, &perception.grid, &utility.0, step_size);
                if params.settle {
                    settle(&mut state, &mut step, |s| (stepped(s, 1.0).camera_m - current.camera_m).into());
                }
            }
            Optimizer::Adam { learning_rate, beta1, beta2 } => {
                state.adam_t += 1;
                let t = state.adam_t;
                for k in 0..6 {
                    let loss_grad = -g[k];
                    state.adam_m[k] = beta1 * state.adam_m[k] + (1.0 - beta1) * loss_grad;
                    state.adam_v[k] = beta2 * state.adam_v[k] + (1.0 - beta2) * loss_grad * loss_grad;
                    let m_hat = state.adam_m[k] / (1.0 - beta1.powi(t));
                    let v_hat = state.adam_v[k] / (1.0 - beta2.powi(t));
                    step[k] = -learning_rate * m_hat / (v_hat.sqrt() + 1e-8);
                }
            }
        }
        cap_step(&mut step, params.max_step_m);
    }
    let mut scale = 1.0;
    for _ in 0..MAX_MOTION_TRIES {
        let next = stepped(&step, scale);
        if out.reachable(&reach, &next) {
            out.proposal = Some(next);
            return;
        }
        scale *= 0.5;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_are_capped_per_part() {
        let mut s = Vector6::new(3.0, 4.0, 0.0, 0.01, 0.0, 0.0);
        cap_step(&mut s, 0.1);
        assert!(((s[0] * s[0] + s[1] * s[1]).sqrt() - 0.1).abs() < 1e-12);
        assert_eq!(s[3], 0.01);
    }

    #[test]
    fn reversals_halve_the_step_and_forward_steps_keep_it() {
        let mut state = GradientState::fresh(GradientParams::default());
        let free = |s: &Vector6<f64>| [s[0], s[1], s[2]];
        let mut forward = Vector6::new(0.02, 0.0, 0.0, 0.01, 0.0, 0.0);
        settle(&mut state, &mut forward, free);
        assert_eq!(forward[0], 0.02);
        let mut back = Vector6::new(-0.02, 0.001, 0.0, 0.0, 0.0, 0.0);
        settle(&mut state, &mut back, free);
        assert_eq!(back[0], -0.01, "the reversal halves it");
        let mut again = Vector6::new(-0.02, 0.0, 0.0, 0.0, 0.0, 0.0);
        settle(&mut state, &mut again, free);
        assert_eq!(again[0], -0.01, "same direction: the scale stays");
        // Pinned against the region's +x face: the raw steps agree (their push into the face
        // dominates the dot product), but the displacements actually taken flip in y.
        state.last_camera_step = None;
        state.step_scale = 1.0;
        let pinned = |s: &Vector6<f64>| [0.0, s[1], s[2]];
        let mut right = Vector6::new(0.05, 0.01, 0.0, 0.0, 0.0, 0.0);
        settle(&mut state, &mut right, pinned);
        let mut left = Vector6::new(0.05, -0.01, 0.0, 0.0, 0.0, 0.0);
        settle(&mut state, &mut left, pinned);
        assert_eq!(left[1], -0.005, "a reversal of the step actually taken halves it");
    }
}
