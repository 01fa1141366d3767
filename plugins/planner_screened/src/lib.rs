//! # planner_screened
//!
//! ScreenedNBV: SamplingNBV's quality at close to GradientNBV's cost. SamplingNBV (paper §V)
//! evaluates I_s at N_c = 10 random local candidates and takes the best; GradientNBV (§IV-D)
//! evaluates I_s and its exact gradient once and steps uphill. ScreenedNBV uses the gradient to
//! decide which candidates are worth evaluating, then lets the utility decide between them:
//!
//! 1. **Gradient** (1 call): I_s(ξ₀) and g = ∂I_s/∂ξ at the current view ξ₀ = (p_c, p_t), with
//!    p_t on the tracked target (§IV-E), exactly as GradientNBV.
//! 2. **Candidates** (free): M local candidates ξ_i = Π(ξ₀ + (u_i, w_i)) with u_i, w_i uniform in
//!    balls of radius r around p_c and p_t, projected onto p_c ∈ V^C, p_t ∈ ROI — SamplingNBV's
//!    candidates, more of them.
//! 3. **Screening** (free): each candidate's first-order predicted gain
//!    ΔÎ_i = g · (ξ_i − ξ₀), a dot product in ℝ⁶. Ranked by ΔÎ_i, the probes are chosen
//!    greedily: the best candidate the arm can reach, then the best reachable one whose camera
//!    displacement points at least θ_min away from the first's (falling back to the next best
//!    when none does). At 0.1 m the first-order model is often wrong — leaves open and close
//!    lines of sight — so two probes in different directions make the check below informative
//!    where two neighbouring ones would agree.
//! 4. **Check** (K = 2 value-only calls): I_s(ξ_j) at each probe; the next view is
//!    argmax_j I_s(ξ_j) · exp(−λ ‖p_c,j − p_c,0‖), the classical gain-per-cost trade of
//!    receding-horizon NBV planners, λ in 1/m (λ = 0: the best probe by gain alone).
//!
//! 5. **Staying** (`stay_when_best`, optional): the current view is a candidate too, with the
//!    I_s(ξ₀) the gradient call already gave and no travel: when it beats every probe's score the
//!    camera stays. Once the ROI is explored the probes' gains are as small as the current view's
//!    and the camera stops wandering.
//!
//! 6. **Gradient probe** (`gradient_probe`, optional): GradientNBV's own step,
//!    Π(ξ₀ + α ∂f/∂ξ), f the mean gain per ROI ray, with the paper's α = 0.065 and each part
//!    capped at r (`nbv_sim::planner::ascent_step`, the function GradientNBV steps with), is
//!    ranked first, so the probes are the gradient's step and the best screened candidate in
//!    another direction. The value check then chooses between them.
//!
//! 7. **Curvature model** (`curvature_model`, optional): the first-order prediction always
//!    favours the candidates farthest along g, at the edge of the ball. With it, candidates are
//!    ranked by the quadratic model ΔÎ_i = g·δ_i − ½ (‖g‖ / L) ‖δ_i‖², δ_i = ξ_i − ξ₀, whose
//!    maximum along g lies at ‖δ‖ = L, a trust length learned at no extra call: every probe j
//!    already gives I_s(ξ₀), the slope a_j = g·δ_j / ‖δ_j‖ and I_s(ξ_j), the three numbers that
//!    fix one quadratic along δ_j, with curvature κ_j = 2 (g·δ_j − (I_s(ξ_j) − I_s(ξ₀))) / ‖δ_j‖²
//!    and peak t*_j = a_j / κ_j; L is the median of the trial's t*_j so far (+∞ where the gain
//!    rose at least linearly), used from the second view on. A length carries over between views
//!    whose gains differ by orders of magnitude; a curvature scaled by I_s(ξ₀) did not (the
//!    start view's I_s is a twentieth of the later views', so its κ over-penalised every step).
//!
//! 8. **Slope ranking** (`rank_by_slope`, optional): candidates are ranked by the predicted
//!    slope g·δ_i / ‖δ_i‖ instead of the predicted gain g·δ_i. A gradient says which way I_s
//!    rises, not how far it keeps rising, and g·δ_i always prefers the longest steps; ranked by
//!    slope, the best direction wins at whatever length it was drawn.
//!
//! 9. **Occlusion screen** (`occlusion_screen`, optional): candidates whose line of sight from
//!    p_c to p_t crosses a voxel outside the ROI that the map holds occupied (p_o > ½) are ranked
//!    after every clear one, each group in its own order. One DDA walk per candidate through the
//!    map, no utility call: a leaf already mapped in front of the target is a step change of
//!    I_s that no gradient at ξ₀ sees.
//!
//! 10. **Range model** (`range_model`, optional): the ray-sum I_s grows with the solid angle the
//!     ROI fills, ∝ 1/r² for a camera at distance r from the target, a change that reaches the
//!     first-order model only through the rays at the ROI's silhouette. With it the prediction is
//!     g·δ_i + I_s(ξ₀) ((r₀ / r_i)² − 1), r the camera's distance to the current p_t.
//!
//! 11. **Line search** (`line_search`, optional): along the chosen probe's step δ_w the three
//!     numbers I_s(ξ₀), the slope g·δ_w and I_s(ξ_w) fix one quadratic q(s) = p s − c s² on
//!     s ∈ [0, 1], p = g·δ_w, c = p − (I_s(ξ_w) − I_s(ξ₀)); when it peaks inside the step,
//!     s* = p / 2c < 1, the camera goes to ξ₀ + max(s*, ½) δ_w instead, a view that is not
//!     evaluated (no extra call).
//!
//! So a view costs 1 + K = 3 utility evaluations, counted through
//! [`PlannerOutput::evaluate`] and [`PlannerOutput::evaluate_value`]. Every probe was accepted
//! by the motion check before it was evaluated, so no evaluation is spent on a view the arm
//! cannot take and the proposal is never refused; the refusals of that screening are counted as
//! motion failures like any other planner's.
//!
//! # The objective
//! Every call above evaluates the planner's `objective`: by default the voxel gain G, which
//! counts each ROI voxel's entropy once by the probability that the view observes it (see
//! `nbv_core::utility`), or the paper's ray sum I_s (`objective: ray_sum`), which counts a voxel
//! again for every ray and sample through it. The experiments score coverage, a count of
//! voxels; G is that count's expectation, weighted by entropy.
//!
//! # When the gain vanishes
//! When the gradient vanishes (nothing left to gain nearby, a wholly hidden ROI, or a
//! non-finite value) every ΔÎ_i is 0 and the ranking keeps the draw order: the probes are then
//! random local candidates, and the planner is SamplingNBV with K candidates. When every probe
//! gains nothing too, the first probe (a random local candidate) is taken: the camera keeps
//! moving through its region until some view sees the ROI again, where GradientNBV, whose step
//! is zero with its gradient, would stay where it is.

use bevy::prelude::*;
use nalgebra::Vector6;

use nbv_core::camera::Viewpoint;
use nbv_core::grid::VoxelGrid;
use nbv_core::utility::{GainMeasure, Utility, UtilityConfig, UtilityRequest};
use nbv_sim::planner::{
    anchored_view, ascent_step, cap_step, draw_candidate, planning_needed, PlannerInputs, PlannerOutput, PlannerRng,
    ScoredMeasure, PAPER_STEP_SIZE,
};
use nbv_sim::registry::Planner;
use nbv_sim::{ConfigError, NbvSet, PlannerSystems};

mod params;
pub use params::ScreenedParams;

/// Tag of ScreenedNBV's random stream ("SCRN").
pub const SEED_TAG: u64 = 0x5343_524E;

/// ScreenedNBV as the app registers it (`"planner": {"screened": {…}}`).
pub struct ScreenedNbv;

impl Planner for ScreenedNbv {
    const NAME: &'static str = "screened";
    const DISPLAY_NAME: &'static str = "ScreenedNBV";
    const SUMMARY: &'static str =
        "ScreenedNBV: 16 local candidates ranked by the exact gradient, the best two checked by value; 3 utility calls per view";
    const SEED_TAG: Option<u64> = Some(SEED_TAG);
    const RUNS_BY_DEFAULT: bool = true;
    const REFERENCE_FOR: &'static [nbv_sim::registry::Reference] = &[nbv_sim::registry::Reference::CommandDefault];
    type Params = ScreenedParams;
    type Plugin = ScreenedPlannerPlugin;

    fn plugin(params: ScreenedParams) -> ScreenedPlannerPlugin {
        ScreenedPlannerPlugin { params }
    }

    fn validate(params: &ScreenedParams) -> Result<(), ConfigError> {
        params.validate()
    }

    /// ScreenedNBV evaluated the ray sum before it took an `objective`; a parameter map written
    /// in full by such a version (every field but `objective`) says so, while a hand-written
    /// partial map takes today's default.
    fn upgrade(params: &mut serde_json::Value) {
        let defaults = serde_json::to_value(ScreenedParams::default()).expect("the parameters serialise");
        let written_in_full_before_objective = |map: &serde_json::Map<String, serde_json::Value>| {
            !map.contains_key("objective")
                && defaults.as_object().is_some_and(|d| d.keys().all(|k| k == "objective" || map.contains_key(k)))
        };
        if let Some(map) = params.as_object_mut() {
            if written_in_full_before_objective(map) {
                map.insert(
                    "objective".into(),
                    serde_json::Value::String(nbv_core::utility::GainMeasure::RaySum.name().into()),
                );
            }
        }
    }
}

/// Adds ScreenedNBV with its parameters (checked ones: [`ScreenedParams::validate`]).
#[derive(Default)]
pub struct ScreenedPlannerPlugin {
    /// The planner's parameters.
    pub params: ScreenedParams,
}

#[derive(Resource)]
struct ScreenedState {
    params: ScreenedParams,
    trust: TrustLength,
}

/// The trust length L of the first-order model, learned from the probes of past views. Probe j,
/// a step δ_j of length d_j, gives three numbers along its line: I_s(ξ₀), the slope
/// a_j = g·δ_j / d_j and I_s(ξ_j). The one quadratic through them, I_s(ξ₀) + a t − ½ κ_j t² with
/// κ_j = 2 (a_j d_j − (I_s(ξ_j) − I_s(ξ₀))) / d_j², peaks at t*_j = a_j / κ_j: how far the
/// gain kept rising along that line. L is the median of the t*_j (+∞ for a probe whose gain rose
/// at least linearly), in metres, so it carries over between views whose gains differ by orders
/// of magnitude, and one wild probe does not move it.
#[derive(Default, Clone, Debug)]
struct TrustLength {
    peaks_m: Vec<f64>,
}

impl TrustLength {
    /// Adds probe j: its first-order prediction and measured change of I_s (bits) over a step
    /// of `step_m`. Probes that point downhill (a_j ≤ 0) say nothing about how far uphill goes.
    fn observe(&mut self, predicted_bits: f64, measured_bits: f64, step_m: f64) {
        if !(predicted_bits > 0.0 && measured_bits.is_finite() && step_m > 0.0) {
            return;
        }
        let slope = predicted_bits / step_m;
        let kappa = 2.0 * (predicted_bits - measured_bits) / (step_m * step_m);
        self.peaks_m.push(if kappa > 0.0 { slope / kappa } else { f64::INFINITY });
    }

    /// L, metres (+∞: the first-order model held along most probes); `None` before a probe.
    fn median_m(&self) -> Option<f64> {
        let mut v = self.peaks_m.clone();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        match n {
            0 => None,
            _ if n % 2 == 1 => Some(v[n / 2]),
            _ => Some(0.5 * (v[n / 2 - 1] + v[n / 2])),
        }
    }
}

impl Plugin for ScreenedPlannerPlugin {
    fn build(&self, app: &mut App) {
        // The candidates' random stream is the registry's `PlannerRng`, seeded with `SEED_TAG`.
        app.insert_resource(ScoredMeasure(self.params.objective))
            .insert_resource(ScreenedState { params: self.params, trust: TrustLength::default() })
            .add_systems(Update, plan_screened.in_set(NbvSet::Plan).in_set(PlannerSystems).run_if(planning_needed));
    }
}

/// First-order predicted gain g · (ξ − ξ₀), bits.
fn predicted_gain(gradient: &Vector6<f64>, from: &Viewpoint, to: &Viewpoint) -> f64 {
    // Summed as an iterator sums, from −0.0, not by `dot`, which starts from +0.0: the two
    // differ for a zero gradient, and the candidates' ranking (`total_cmp`) tells the zeros apart.
    let delta = to.xi() - from.xi();
    gradient.iter().zip(delta.iter()).map(|(g, d)| g * d).sum()
}

/// (r₀ / r)²: how much larger a solid angle the region around the current target p_t fills
/// from `to`'s camera than from `from`'s, r the camera's distance to `from`'s p_t.
fn solid_angle_ratio(from: &Viewpoint, to: &Viewpoint) -> f64 {
    let (r0, r) = ((from.target_m - from.camera_m).norm(), (from.target_m - to.camera_m).norm());
    if r > 0.0 {
        (r0 / r).powi(2)
    } else {
        1.0
    }
}

/// ‖ξ − ξ₀‖², m².
fn step_sq(from: &Viewpoint, to: &Viewpoint) -> f64 {
    (to.xi() - from.xi()).norm_squared()
}

/// Picks up to `k` probes from candidates ranked best first: greedily the best that `accept`s,
/// each further one pointing its camera at least `min_angle_rad` away from every probe taken
/// (the next best when none does).
fn pick_probes(
    ranked: &[Viewpoint],
    from: &Viewpoint,
    k: usize,
    min_angle_rad: f64,
    mut accept: impl FnMut(&Viewpoint) -> bool,
) -> Vec<Viewpoint> {
    let cos_max = min_angle_rad.cos();
    let apart = |a: &Viewpoint, b: &Viewpoint| {
        let (da, db) = (a.camera_m - from.camera_m, b.camera_m - from.camera_m);
        let n = da.norm() * db.norm();
        n == 0.0 || da.dot(&db) <= cos_max * n
    };
    let mut probes: Vec<Viewpoint> = Vec::new();
    let mut refused = vec![false; ranked.len()];
    while probes.len() < k {
        // The best untried candidate apart from every probe, else the best untried one.
        let untried = |i: &usize| !refused[*i] && !probes.contains(&ranked[*i]);
        let next = (0..ranked.len())
            .filter(untried)
            .find(|i| probes.iter().all(|p| apart(p, &ranked[*i])))
            .or_else(|| (0..ranked.len()).find(untried));
        let Some(i) = next else { break };
        if accept(&ranked[i]) {
            probes.push(ranked[i]);
        } else {
            refused[i] = true;
        }
    }
    probes
}

/// GradientNBV's ascent step from `current` ([`ascent_step`] with the paper's α = 0.065 on
/// the utility `u` of `measure`), each of the camera and target parts capped at `max_m`,
/// projected onto the constraints.
fn gradient_step(
    current: &Viewpoint,
    u: &Utility,
    measure: GainMeasure,
    grid: &VoxelGrid,
    settings: &UtilityConfig,
    max_m: f64,
    constraints: &nbv_sim::planner::ViewConstraints,
) -> Viewpoint {
    let mut step = ascent_step(u, measure, grid, settings, PAPER_STEP_SIZE);
    cap_step(&mut step, max_m);
    constraints.project(&Viewpoint::from_xi(&(current.xi() + step)))
}

/// Where, as a fraction of a step, the quadratic through I_s(ξ₀) (the origin), the first-order
/// prediction `predicted_bits` and the measured change `measured_bits` at the step's end peaks,
/// when it peaks inside the step; clamped to at least ½, a backtracking line search's first
/// halving, because a step shorter still sees what the current view saw. `None`: keep the step.
fn peak_fraction(predicted_bits: f64, measured_bits: f64) -> Option<f64> {
    // Along the step, s ∈ [0, 1]: q(s) = predicted s − c s², with q(1) = measured.
    let c = predicted_bits - measured_bits;
    if !(predicted_bits > 0.0 && c > 0.0 && measured_bits.is_finite()) {
        return None;
    }
    let peak = predicted_bits / (2.0 * c);
    (peak < 1.0).then(|| peak.max(0.5))
}

/// ξ₀ + f (ξ − ξ₀), projected onto the constraints.
fn blend(from: &Viewpoint, to: &Viewpoint, f: f64, constraints: &nbv_sim::planner::ViewConstraints) -> Viewpoint {
    let (a, b) = (from.xi(), to.xi());
    constraints.project(&Viewpoint::from_xi(&(a + (b - a) * f)))
}

fn plan_screened(
    inputs: PlannerInputs,
    mut state: ResMut<ScreenedState>,
    mut rng: ResMut<PlannerRng>,
    mut out: ResMut<PlannerOutput>,
) {
    let PlannerInputs { utility, view, sensor, perception, tracked, constraints, reach } = inputs;
    let params = state.params;
    let current = anchored_view(&view.view, &tracked.tracks(), &constraints);
    let mut evaluated = None;
    let (grid, objective) = (&perception.grid, params.objective);
    let request = UtilityRequest::new(grid, &sensor.intrinsics, &current, &utility.0).with_measure(objective);
    let gradient = match out.evaluate_with(request) {
        Ok(u) => {
            evaluated = Some(u);
            out.current_utility = Some(u.gain_bits);
            out.gradient = Some(u.gradient);
            if u.gradient.iter().all(|g| g.is_finite()) {
                u.gradient
            } else {
                Vector6::zeros()
            }
        }
        Err(e) => {
            warn!("screened: utility failed at {current:?}: {e}");
            Vector6::zeros()
        }
    };
    // The current view's own gain, known from the gradient call.
    let stay_gain = evaluated.map(|u| u.gain_bits);
    // The quadratic model's penalty ½ (‖g‖ / L) ‖δ‖², whose maximum along g lies at ‖δ‖ = L,
    // once a trust length has been measured (bits/m²).
    let g_norm = gradient.iter().map(|g| g * g).sum::<f64>().sqrt();
    let penalty = match (params.curvature_model, state.trust.median_m()) {
        (true, Some(l)) if l.is_finite() && l > 0.0 => 0.5 * g_norm / l,
        _ => 0.0,
    };
    let mut drawn: Vec<(Viewpoint, f64)> = (0..params.candidates)
        .map(|_| {
            let c = draw_candidate(&mut rng.0, &current, &constraints, params.radius_m);
            let mut prediction = predicted_gain(&gradient, &current, &c);
            if let (true, Some(i0)) = (params.range_model, stay_gain.filter(|i| i.is_finite())) {
                prediction += i0 * (solid_angle_ratio(&current, &c) - 1.0);
            }
            let length = step_sq(&current, &c).sqrt();
            let score = if params.rank_by_slope && length > 0.0 {
                prediction / length
            } else if penalty > 0.0 {
                prediction - penalty * length * length
            } else {
                prediction
            };
            (c, score)
        })
        .collect();
    // Best predicted first; the sort is stable, so ties keep the draw order (deterministic).
    drawn.sort_by(|a, b| b.1.total_cmp(&a.1));
    if params.occlusion_screen {
        // Clear lines of sight first, each group still best predicted first (stable).
        drawn.sort_by_cached_key(|(c, _)| perception.grid.blocked_before_roi(&c.camera_m, &c.target_m, 0.5));
    }
    let mut ranked: Vec<Viewpoint> = drawn.into_iter().map(|(c, _)| c).collect();
    let probe_from =
        evaluated.filter(|u| params.gradient_probe && u.roi_rays > 0 && gradient.iter().any(|g| *g != 0.0));
    if let Some(u) = probe_from {
        ranked.insert(0, gradient_step(&current, &u, objective, grid, &utility.0, params.radius_m, &constraints));
    }
    let probes = pick_probes(&ranked, &current, params.probes, params.min_probe_angle_deg.to_radians(), |c| {
        out.reachable(&reach, c)
    });
    // The winning probe with its score and its first-order prediction and measured change of
    // I_s (bits).
    let mut best: Option<(Viewpoint, f64)> = None;
    let mut best_fit: Option<(f64, f64)> = None;
    for p in probes {
        let request = UtilityRequest::new(grid, &sensor.intrinsics, &p, &utility.0).with_measure(objective);
        let gain = match out.evaluate_with(request.value_only()) {
            Ok(u) => u.gain_bits,
            Err(e) => {
                warn!("screened: probe {p:?} could not be evaluated: {e}");
                continue;
            }
        };
        out.candidates.push((p, gain));
        // The probe's predicted and measured change of I_s from the current view (bits).
        let fit = stay_gain.filter(|i| i.is_finite()).map(|i0| (predicted_gain(&gradient, &current, &p), gain - i0));
        if let (true, Some((predicted, measured))) = (params.curvature_model, fit) {
            state.trust.observe(predicted, measured, step_sq(&current, &p).sqrt());
        }
        let score = gain * (-params.travel_weight_per_m * (p.camera_m - current.camera_m).norm()).exp();
        if best.is_none_or(|(_, s)| score > s) {
            best = Some((p, score));
            best_fit = fit;
        }
    }
    if let (true, Some((p, s)), Some((predicted, measured))) = (params.line_search, best, best_fit) {
        let shorter = peak_fraction(predicted, measured).map(|f| blend(&current, &p, f, &constraints));
        if let Some(q) = shorter.filter(|q| out.reachable(&reach, q)) {
            best = Some((q, s));
        }
    }
    if let (true, Some(stay), Some((_, s))) = (params.stay_when_best, stay_gain, best) {
        if stay >= s {
            best = Some((current, stay));
        }
    }
    out.proposal = best.map(|(p, _)| p);
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn at(x: f64, y: f64) -> Viewpoint {
        Viewpoint::new(Vector3::new(x, y, 0.0), Vector3::new(1.0, 0.0, 0.0))
    }

    #[test]
    fn probes_are_the_best_then_the_best_in_another_direction() {
        let from = at(0.0, 0.0);
        // Ranked: two along +x, then one along +y, then one along −x.
        let ranked = [at(0.1, 0.0), at(0.09, 0.01), at(0.0, 0.1), at(-0.1, 0.0)];
        let p = pick_probes(&ranked, &from, 2, 60f64.to_radians(), |_| true);
        assert_eq!(p, vec![ranked[0], ranked[2]], "the near-duplicate of the first is skipped");
        // A refused candidate is passed over.
        let p = pick_probes(&ranked, &from, 2, 60f64.to_radians(), |c| *c != ranked[2]);
        assert_eq!(p, vec![ranked[0], ranked[3]]);
        // With no candidate far enough apart, the next best is taken.
        let p = pick_probes(&ranked[..2], &from, 2, 60f64.to_radians(), |_| true);
        assert_eq!(p, vec![ranked[0], ranked[1]]);
        // Nothing reachable: no probe, no proposal.
        assert!(pick_probes(&ranked, &from, 2, 1.0, |_| false).is_empty());
    }

    #[test]
    fn the_prediction_is_the_gradient_times_the_step() {
        let g = Vector6::new(1.0, 2.0, 0.0, 0.0, 0.0, -1.0);
        let from = Viewpoint::new(Vector3::zeros(), Vector3::new(1.0, 0.0, 0.0));
        let to = Viewpoint::new(Vector3::new(0.1, 0.1, 0.0), Vector3::new(1.0, 0.0, 0.2));
        assert!((predicted_gain(&g, &from, &to) - (0.1 + 0.2 - 0.2)).abs() < 1e-12);
        // A zero gradient against a step back along every axis predicts −0.0, as the ranking
        // has always seen it (`dot` would give +0.0, which `total_cmp` orders differently).
        let back = Viewpoint::new(Vector3::repeat(-0.1), Vector3::new(0.9, -0.1, -0.1));
        let zero = predicted_gain(&Vector6::zeros(), &from, &back);
        assert!(zero == 0.0 && zero.is_sign_negative());
        assert!(Vector6::<f64>::zeros().dot(&(back.xi() - from.xi())).is_sign_positive());
    }

    #[test]
    fn the_trust_length_is_where_the_fitted_quadratic_peaks() {
        let mut t = TrustLength::default();
        assert_eq!(t.median_m(), None);
        // I(s) = 300 s − ½ 6000 s² peaks at s = 0.05 m; probed 0.1 m out.
        let (a, kappa, d) = (300.0, 6000.0, 0.1);
        t.observe(a * d, a * d - 0.5 * kappa * d * d, d);
        assert!((t.median_m().unwrap() - 0.05).abs() < 1e-12);
        // A downhill probe says nothing; one whose gain beat the linear prediction peaks beyond.
        t.observe(-1.0, -5.0, 0.1);
        t.observe(10.0, 12.0, 0.1);
        assert_eq!(t.peaks_m.len(), 2);
        // The median of {0.05, ∞, 0.02}: one wild probe does not move it far.
        t.observe(a * d, a * d - 0.5 * 15000.0 * d * d, d);
        assert!((t.median_m().unwrap() - 0.05).abs() < 1e-12);
    }

    #[test]
    fn the_line_search_stops_where_the_fitted_quadratic_peaks() {
        // q(s) = 10 s − 8 s²: predicted 10, measured 2 at the step's end; peaks at s = 5/8.
        assert!((peak_fraction(10.0, 2.0).unwrap() - 0.625).abs() < 1e-12);
        // The gain kept rising (peak beyond the step), or rose faster than predicted: keep it.
        assert_eq!(peak_fraction(10.0, 6.0), None);
        assert_eq!(peak_fraction(10.0, 12.0), None);
        // Downhill by the gradient: nothing to fit.
        assert_eq!(peak_fraction(-1.0, -3.0), None);
        // A probe far worse than the current view still keeps half the step.
        assert_eq!(peak_fraction(10.0, -50.0), Some(0.5));
    }

    #[test]
    fn the_solid_angle_ratio_grows_as_the_camera_nears_the_current_target() {
        let from = Viewpoint::new(Vector3::zeros(), Vector3::new(0.3, 0.0, 0.0));
        // Half the distance: four times the solid angle; the candidate's own p_t does not count.
        let nearer = Viewpoint::new(Vector3::new(0.15, 0.0, 0.0), Vector3::new(0.3, 0.1, 0.0));
        assert!((solid_angle_ratio(&from, &nearer) - 4.0).abs() < 1e-12);
        // Sideways on the sphere around p_t: unchanged.
        let (c, s) = (0.3 * 0.5f64.cos(), 0.3 * 0.5f64.sin());
        let around = Viewpoint::new(Vector3::new(0.3 - c, s, 0.0), from.target_m);
        assert!((solid_angle_ratio(&from, &around) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn parameters_are_checked_by_name() {
        assert!(ScreenedParams::default().validate().is_ok());
        let bad = ScreenedParams { candidates: 4, probes: 5, ..ScreenedParams::default() };
        assert!(bad.validate().unwrap_err().to_string().starts_with("probes:"));
    }
}
