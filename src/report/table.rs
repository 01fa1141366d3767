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
            v.utility.unwrap_or(f64::NAN),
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

#[cfg(test)]
mod tests {
    use super::*;

    fn view(view: usize, sigma_m: Option<f64>, detected: bool) -> nbv_sim::ViewRecord {
        serde_json::from_value(serde_json::json!({
            "view": view, "roi_coverage": 12.345, "f1": 50.0, "precision": 60.0, "recall": 40.0,
            "utility_calls": 3, "trajectory_m": 0.1234, "target_detected": detected,
            "target_sigma_m": sigma_m, "utility": 1234.4, "camera_m": [0.0, 0.0, 0.0],
            "target_m": [0.0, 0.0, 1.0], "detections": 1, "target_visible_fraction": 0.5,
            "motion_failures": 2
        }))
        .unwrap()
    }

    #[test]
    fn the_per_view_table_has_a_row_per_view_under_its_header() {
        let result = TrialResult {
            trial: nbv_sim::config::TrialConfig::default_plant(),
            views: vec![view(0, None, false), view(1, Some(0.0042), true)],
            warnings: Vec::new(),
            completed: true,
        };
        let table = per_view_table(&result);
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(lines.len(), 4, "{table}");
        assert_eq!(lines[0], "stage4 · planner scripted · seed 0 · camera on the arm");
        let header: Vec<&str> = lines[1].split_whitespace().collect();
        let rows: Vec<Vec<&str>> = lines[2..].iter().map(|l| l.split_whitespace().collect()).collect();
        assert!(rows.iter().all(|r| r.len() == header.len()), "a value under every column: {table}");
        assert_eq!(rows[0], ["0", "12.3", "50.0", "60.0", "40.0", "3", "0.123", "no", "-", "1234", "2"]);
        assert_eq!(rows[1][7..9], ["yes", "4.2"]);
    }
}
