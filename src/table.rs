//! Plain-text tables of trial results.

use nbv_sim::TrialResult;

/// The per-view table printed at the end of `nbv run`.
pub fn per_view_table(result: &TrialResult) -> String {
    let mut out = String::new();
    out.push_str(&format!(
        "{} · planner {} · seed {} · camera {}\n",
        result.trial.scene.short_name(),
        result.trial.planner.name(),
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
