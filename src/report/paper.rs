//! The published results our tables are set beside: Burusa et al., "Gradient-based Local
//! Next-best-view Planning for Improved Perception of Targeted Plant Nodes", ICRA 2024, Tables I
//! and II (means over 16 and 288 simulated trials; view 0 is predefined).

use crate::experiments::ExperimentKind;
use crate::report::MetricKey;

/// One planner's published row: the metric's mean at each listed view (`None` where the paper
/// prints "–").
pub struct PaperRow {
    /// Planner name as in our results files (`gradient`, `sampling`, `random`).
    pub planner: &'static str,
    /// Values at the table's views.
    pub values: &'static [Option<f64>],
}

/// One metric of a published table.
pub struct PaperMetric {
    /// The metric.
    pub key: MetricKey,
    /// The views the paper reports.
    pub views: &'static [usize],
    /// The rows.
    pub rows: &'static [PaperRow],
}

const fn row(planner: &'static str, values: &'static [Option<f64>]) -> PaperRow {
    PaperRow { planner, values }
}

/// Table I (occlusion handling, 16 trials, views 0, 5, 10, 15, 20).
pub const TABLE_I: &[PaperMetric] = &[
    PaperMetric {
        key: MetricKey::RoiCoverage,
        views: &[0, 5, 10, 15, 20],
        rows: &[
            row("gradient", &[Some(10.2), Some(75.2), Some(89.7), Some(92.6), Some(93.8)]),
            row("sampling", &[Some(12.9), Some(72.3), Some(90.3), Some(93.7), Some(95.1)]),
            row("random", &[Some(7.3), Some(45.1), Some(58.0), Some(63.7), Some(70.4)]),
        ],
    },
    PaperMetric {
        key: MetricKey::UtilityCalls,
        views: &[0, 5, 10, 15, 20],
        rows: &[
            row("gradient", &[Some(0.0), Some(5.0), Some(10.0), Some(15.0), Some(20.0)]),
            row("sampling", &[Some(0.0), Some(50.0), Some(100.0), Some(150.0), Some(200.0)]),
            row("random", &[None, None, None, None, None]),
        ],
    },
    PaperMetric {
        key: MetricKey::TrajectoryM,
        views: &[0, 5, 10, 15, 20],
        rows: &[
            row("gradient", &[Some(0.0), Some(0.15), Some(0.23), Some(0.28), Some(0.31)]),
            row("sampling", &[Some(0.0), Some(0.45), Some(0.84), Some(1.25), Some(1.67)]),
            row("random", &[Some(0.0), Some(0.40), Some(0.85), Some(1.29), Some(1.70)]),
        ],
    },
];

const V5: &[usize] = &[0, 1, 2, 3, 4, 5];

/// Table II (node reconstruction and position estimation, 288 trials, views 0–5).
pub const TABLE_II: &[PaperMetric] = &[
    PaperMetric {
        key: MetricKey::RoiCoverage,
        views: V5,
        rows: &[
            row("gradient", &[Some(45.0), Some(65.2), Some(74.4), Some(79.6), Some(82.9), Some(84.8)]),
            row("sampling", &[Some(45.1), Some(64.1), Some(73.7), Some(79.5), Some(83.2), Some(86.1)]),
            row("random", &[Some(44.7), Some(58.0), Some(65.9), Some(70.3), Some(73.8), Some(76.0)]),
        ],
    },
    PaperMetric {
        key: MetricKey::F1,
        views: V5,
        rows: &[
            row("gradient", &[Some(72.1), Some(82.0), Some(84.6), Some(86.0), Some(86.8), Some(87.3)]),
            row("sampling", &[Some(71.9), Some(80.5), Some(84.1), Some(86.1), Some(87.4), Some(88.5)]),
            row("random", &[Some(71.9), Some(77.9), Some(80.6), Some(82.1), Some(83.0), Some(83.7)]),
        ],
    },
    PaperMetric {
        key: MetricKey::UtilityCalls,
        views: V5,
        rows: &[
            row("gradient", &[Some(0.0), Some(1.0), Some(2.0), Some(3.0), Some(4.0), Some(5.0)]),
            row("sampling", &[Some(0.0), Some(10.0), Some(20.0), Some(30.0), Some(40.0), Some(50.0)]),
            row("random", &[None, None, None, None, None, None]),
        ],
    },
    PaperMetric {
        key: MetricKey::TrajectoryM,
        views: V5,
        rows: &[
            row("gradient", &[Some(0.0), Some(0.11), Some(0.18), Some(0.23), Some(0.27), Some(0.31)]),
            row("sampling", &[Some(0.0), Some(0.10), Some(0.19), Some(0.28), Some(0.35), Some(0.43)]),
            row("random", &[Some(0.0), Some(0.10), Some(0.19), Some(0.28), Some(0.36), Some(0.44)]),
        ],
    },
    PaperMetric {
        key: MetricKey::Recall,
        views: V5,
        rows: &[
            row("gradient", &[Some(0.0), Some(18.2), Some(28.5), Some(35.2), Some(39.4), Some(41.8)]),
            row("sampling", &[Some(0.0), Some(7.5), Some(16.2), Some(20.6), Some(24.4), Some(29.4)]),
            row("random", &[Some(0.0), Some(8.4), Some(14.4), Some(16.3), Some(18.7), Some(20.5)]),
        ],
    },
    PaperMetric {
        key: MetricKey::Sigma,
        views: V5,
        rows: &[
            row("gradient", &[Some(1.7), Some(1.6), Some(1.4), Some(1.3), Some(1.3), Some(1.2)]),
            row("sampling", &[Some(1.7), Some(1.6), Some(1.5), Some(1.4), Some(1.4), Some(1.3)]),
            row("random", &[Some(1.7), Some(1.6), Some(1.5), Some(1.5), Some(1.5), Some(1.4)]),
        ],
    },
];

/// The published table of an experiment (`occlusion` → Table I, `nodes` → Table II).
pub fn table(experiment: ExperimentKind) -> &'static [PaperMetric] {
    match experiment {
        ExperimentKind::Occlusion => TABLE_I,
        ExperimentKind::Nodes => TABLE_II,
    }
}

/// Whether the paper's table of `experiment` has a row for `planner`.
pub fn has_planner(experiment: ExperimentKind, planner: &str) -> bool {
    table(experiment).iter().any(|m| m.rows.iter().any(|r| r.planner == planner))
}

/// The paper's value of `metric` for `planner` at `view`, when it reports one.
pub fn value(experiment: ExperimentKind, metric: MetricKey, planner: &str, view: usize) -> Option<f64> {
    let m = table(experiment).iter().find(|m| m.key == metric)?;
    let col = m.views.iter().position(|v| *v == view)?;
    m.rows.iter().find(|r| r.planner == planner)?.values[col]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_row_has_a_value_per_view() {
        for m in TABLE_I.iter().chain(TABLE_II) {
            for r in m.rows {
                assert_eq!(r.values.len(), m.views.len(), "{:?} {}", m.key, r.planner);
            }
        }
        assert_eq!(value(ExperimentKind::Nodes, MetricKey::Recall, "gradient", 5), Some(41.8));
        assert_eq!(value(ExperimentKind::Occlusion, MetricKey::RoiCoverage, "sampling", 20), Some(95.1));
        assert_eq!(value(ExperimentKind::Occlusion, MetricKey::UtilityCalls, "random", 5), None);
        assert_eq!(value(ExperimentKind::Nodes, MetricKey::F1, "trust", 5), None);
        assert!(has_planner(ExperimentKind::Nodes, "random") && !has_planner(ExperimentKind::Nodes, "trust"));
    }
}
