//! Plain-text tables of trial results.

use nbv_sim::TrialResult;

/// The per-view table printed at the end of `nbv run`.
pub fn per_view_table(result: &TrialResult) -> String {
    let mut out = String::new();
    out.push_str(&format!(
        "{} · planner {} · seed {} · camera {}\n",
        result.trial.scene.short_name(),
        result.trial.planner.name,
        result.trial.seed,
        if result.trial.robot.enabled { "on the arm" } else { "free" }
    ));
    out.push_str("view  coverage%   F1%  prec%  rec%  calls  traj_m  detected  sigma_mm  gain_bits  refused\n");
    for v in &result.views {
        out.push_str(&format!(
            "{:>4}  {:>9.1} {:>5.1} {:>6.1} {:>5.1} {:>6} {:>7.3}  {:>8}  {:>8}  {:>9.0}  {:>7}\n",
            v.view,
            v.roi_coverage,
            v.f1,
            v.precision,
            v.recall,
            v.utility_calls,
            v.trajectory_m,
            if v.target_detected { "yes" } else { "no" },
            v.target_sigma_m.map_or("-".to_string(), |s| format!("{:.1}", s * 1000.0)),
            v.utility,
            v.motion_failures
        ));
    }
    out
}

/// The per-stage profile printed by `nbv run --profile`: each stage's time, its share of the
/// trial and its time per view taken. `set_up` is the trial's preparation before the app runs
/// (growing the plant, building the scene, the arm and the plugins).
pub fn stage_profile_table(
    set_up: std::time::Duration,
    profile: &nbv_sim::profile::StageProfile,
    views: usize,
) -> String {
    let total = set_up + profile.sum();
    let ms = |d: std::time::Duration| d.as_secs_f64() * 1e3;
    let share = |d: std::time::Duration| 100.0 * d.as_secs_f64() / total.as_secs_f64().max(1e-12);
    let mut out = format!("stage            total_ms  share%  per_view_ms   ({views} views, one core)\n");
    let mut row = |name: &str, d: std::time::Duration| {
        out.push_str(&format!("{name:<15} {:>9.1} {:>7.1} {:>12.1}\n", ms(d), share(d), ms(d) / views.max(1) as f64));
    };
    row("set-up", set_up);
    for (stage, d) in profile.stages() {
        row(stage.name(), d);
    }
    row("total", total);
    out
}
