//! The supervisor: the views the scan takes itself (the sweep, global next-best views, each node's start view) and the hand-over to the local planner.

use bevy::prelude::*;
use nalgebra::Vector3;

use nbv_core::camera::{CameraIntrinsics, Viewpoint};
use nbv_core::detection::label_image;
use nbv_core::grid::{GridSpec, Roi, VoxelGrid};
use nbv_core::scan::{next_node, stem_gaps, sweep_views, viewing_probes, FrameLog};
use nbv_core::utility::UtilityRequest;
use nbv_sim::planner::{target_track, PlannerOutput, PlannerSuspended, Reachability, RoiChanged, ViewConstraints};
use nbv_sim::scene::Scene;
use nbv_sim::MapLayout;
use nbv_sim::{
    CurrentView, DetectionsThisView, Perception, SensorCamera, SensorFrame, TrackedNodes, TrialWarning, ViewScoring,
};

use crate::*;

/// During the sweep, V^C is the box of the sweep's cameras and the "ROI" the region's cube (the
/// coarse map's), so that every sweep view passes the sim's constraint check.
pub(crate) fn sweep_constraints(
    state: Res<ScanState>,
    perception: Res<Perception>,
    mut constraints: ResMut<ViewConstraints>,
) {
    let standoff_m = state.settings.sweep_standoff_m;
    *constraints = sweep_region_constraints(&state.sweep, standoff_m, &state.candidates, perception.grid.roi());
}

/// V^C as the box of the global phase's cameras (the sweep's with their alternatives, and the
/// candidates'), the region's cube as the ROI.
pub(crate) fn sweep_region_constraints(
    sweep: &[Viewpoint],
    standoff_m: f64,
    candidates: &[Viewpoint],
    region_roi: &Roi,
) -> ViewConstraints {
    let alternatives: Vec<Viewpoint> = sweep.iter().flat_map(|v| sweep_alternatives(v, standoff_m)).collect();
    let cameras = sweep.iter().chain(&alternatives).chain(candidates).map(|v| v.camera_m);
    let lo = cameras.clone().fold(Vector3::repeat(f64::INFINITY), |a, c| a.inf(&c));
    let hi = cameras.fold(Vector3::repeat(f64::NEG_INFINITY), |a, c| a.sup(&c));
    ViewConstraints { camera_min_m: lo, camera_max_m: hi, roi: *region_roi }
}

/// Keeps every fused frame (after fusion) for the nodes' fine grids.
pub(crate) fn log_frame(
    sensor: Single<&SensorCamera>,
    frame: Res<SensorFrame>,
    detections: Res<DetectionsThisView>,
    mut state: ResMut<ScanState>,
    mut warnings: MessageWriter<TrialWarning>,
) {
    let Some(f) = frame.0.as_ref() else { return };
    let camera = sensor.intrinsics;
    let labels = label_image(camera.pixel_count(), &detections.masks);
    let log = state.frames.get_or_insert_with(|| FrameLog::new(camera));
    if let Err(e) = log.push(f.pose, f.depth.clone(), &labels) {
        warnings.write(TrialWarning::Plugin { plugin: "scan", message: format!("frame not logged: {e}") });
    }
}

/// What the supervisor changes when it moves to a node: the map, the constraints, the planner's
/// turn and output.
#[derive(bevy::ecs::system::SystemParam)]
pub(crate) struct SupervisorOutputs<'w, 's> {
    perception: ResMut<'w, Perception>,
    tracked: TrackedNodes<'w, 's>,
    constraints: ResMut<'w, ViewConstraints>,
    out: ResMut<'w, PlannerOutput>,
    suspended: ResMut<'w, PlannerSuspended>,
    scoring: ResMut<'w, ViewScoring>,
    roi_changed: MessageWriter<'w, RoiChanged>,
    warnings: MessageWriter<'w, TrialWarning>,
}

/// The trial's settings the supervisor plans with: its view budget, the utility's settings and
/// how each node's map is laid out.
#[derive(bevy::ecs::system::SystemParam)]
pub(crate) struct ScanSettingsParam<'w> {
    budget: Res<'w, nbv_sim::ViewBudget>,
    utility: Res<'w, nbv_sim::UtilitySettings>,
    layout: Res<'w, MapLayout>,
}

/// Plans the views the scan takes itself (the sweep, each node's start view) and hands the rest
/// to the planner plugin.
pub(crate) fn supervise(
    settings: ScanSettingsParam,
    truth: Res<Scene>,
    camera: Single<(&SensorCamera, &CurrentView)>,
    reach: Res<Reachability>,
    mut state: ResMut<ScanState>,
    mut outputs: SupervisorOutputs,
) {
    let ScanSettingsParam { budget, utility, layout } = settings;
    let (sensor, view) = *camera;
    // The view just taken belongs to the phase that chose it, before this tick changes it.
    state.phase_of_view = state.phase();
    outputs.suspended.0 = true;
    if view.index >= budget.0 {
        return;
    }
    loop {
        match state.stage {
            ScanStage::Finished => return,
            stage @ (ScanStage::Global | ScanStage::SecondPass) => {
                if propose_sweep(&mut state, &reach, &mut outputs.out) {
                    return;
                }
                if propose_global_nbv(
                    &utility.0,
                    &sensor.intrinsics,
                    &mut state,
                    &outputs.perception.grid,
                    &reach,
                    &mut outputs.out,
                ) {
                    return;
                }
                state.stage = if state.settings.local_views == 0 {
                    ScanStage::Finished
                } else if stage == ScanStage::Global {
                    ScanStage::Visiting
                } else {
                    ScanStage::VisitingAfterSecondPass
                };
                continue;
            }
            ScanStage::Visiting | ScanStage::VisitingAfterSecondPass => {
                if visit_next(&layout, view, &reach, &mut state, &mut outputs) {
                    return;
                }
            }
        }
        // Nothing left to visit: the rest of the budget goes to a second global pass, on the
        // region's coarse map rebuilt from every frame (once; the views the pass's own tracks
        // would want are past the budget by then).
        let remaining = budget.0 - view.index;
        if state.stage == ScanStage::VisitingAfterSecondPass || remaining == 0 {
            state.stage = ScanStage::Finished;
            return;
        }
        state.stage = ScanStage::SecondPass;
        if state.candidates.is_empty() {
            state.sweep = sweep_views(
                &state.region,
                state.plane_x_m,
                state.settings.sweep_standoff_m,
                remaining,
                &sensor.intrinsics,
            );
        } else {
            state.sweep.clear();
            state.global_left = remaining;
        }
        state.next_sweep = 0;
        let mut map = match VoxelGrid::new(truth.grid, truth.roi, layout.fusion) {
            Ok(m) => m,
            Err(e) => {
                outputs.warnings.write(TrialWarning::Plugin { plugin: "scan", message: format!("no coarse map: {e}") });
                state.stage = ScanStage::Finished;
                return;
            }
        };
        if let Some(log) = &state.frames {
            if let Err(e) = log.replay_into(&mut map) {
                outputs.warnings.write(TrialWarning::Plugin {
                    plugin: "scan",
                    message: format!("replay into the coarse map failed: {e}"),
                });
            }
        }
        outputs.perception.grid = map;
        outputs.scoring.0 = false;
        let standoff_m = state.settings.sweep_standoff_m;
        *outputs.constraints = sweep_region_constraints(&state.sweep, standoff_m, &state.candidates, &truth.roi);
    }
}

/// Proposes the global next-best view: the candidate of greatest voxel gain G on the coarse map
/// (ties to the earlier candidate) that the arm can take, tried in order of G; false when no
/// global view is left to take.
pub(crate) fn propose_global_nbv(
    settings: &nbv_core::utility::UtilityConfig,
    intrinsics: &CameraIntrinsics,
    state: &mut ScanState,
    map: &VoxelGrid,
    reach: &Reachability,
    out: &mut PlannerOutput,
) -> bool {
    let GlobalPhase::NextBestView { stride, measure, .. } = state.settings.global else { return false };
    let utility = nbv_core::utility::UtilityConfig { stride, ..*settings };
    while state.global_left > 0 {
        state.global_left -= 1;
        let mut scored: Vec<(f64, usize)> = Vec::with_capacity(state.candidates.len());
        for (i, c) in state.candidates.iter().enumerate() {
            let request = UtilityRequest::new(map, intrinsics, c, &utility).value_only().with_measure(measure);
            // A candidate whose utility cannot be evaluated is not taken.
            let gain = out.evaluate_with(request).map_or(f64::NAN, |u| u.value);
            out.candidates.push((*c, gain));
            if gain.is_finite() {
                scored.push((gain, i));
            }
        }
        scored.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        for (_, i) in scored {
            let v = state.candidates[i];
            if out.reachable(reach, &v) {
                out.proposal = Some(v);
                return true;
            }
        }
    }
    false
}

/// Proposes the sweep's next view the arm can take; false when the sweep is over.
pub(crate) fn propose_sweep(state: &mut ScanState, reach: &Reachability, out: &mut PlannerOutput) -> bool {
    while state.next_sweep < state.sweep.len() {
        let v = state.sweep[state.next_sweep];
        state.next_sweep += 1;
        if out.reachable(reach, &v) {
            out.proposal = Some(v);
            return true;
        }
        // A sweep view the arm cannot take (counted once as a motion failure) gives way to the
        // first of its alternatives that it can, so the sweep keeps its budget where the
        // region's top or bottom rows are out of the arm's reach; one with none is skipped.
        let standoff_m = state.settings.sweep_standoff_m;
        if let Some(a) = sweep_alternatives(&v, standoff_m).into_iter().find(|a| reach.0.check(a).is_ok()) {
            out.proposal = Some(a);
            return true;
        }
    }
    false
}

/// What the sweep takes in place of its view `v` when the arm cannot take it: the same point
/// seen from `standoff_m` and from the visits' 0.35 m, tilted by 20° either way and turned about
/// the vertical by up to 40° (the [`arm_can_view`] probes' angles), in [`viewing_probes`]' order
/// (tilts before turns), `v` itself left out.
pub fn sweep_alternatives(v: &Viewpoint, standoff_m: f64) -> Vec<Viewpoint> {
    let standoffs_m = [standoff_m, VIEW_PROBE_STANDOFFS_M[0]];
    let mut probes = viewing_probes(&v.target_m, &standoffs_m, &VIEW_PROBE_YAWS_DEG, &VIEW_PROBE_PITCHES_DEG);
    // The first probe is `v`: straight along +x from the sweep's standoff.
    probes.remove(0);
    probes
}

/// Goes on with the current node, or moves to the next one (its ROI, fine grid, constraints and
/// start view); false when nothing is left to visit.
pub(crate) fn visit_next(
    layout: &MapLayout,
    view: &CurrentView,
    reach: &Reachability,
    state: &mut ScanState,
    outputs: &mut SupervisorOutputs,
) -> bool {
    if let Some(mut visit) = state.current.take() {
        visit.views = view.index + 1 - visit.first_view;
        let roi = *outputs.perception.grid.roi();
        visit.sigma_m = target_track(&outputs.tracked.tracks(), &roi).map(|t| t.sigma_m());
        let sharp = visit.sigma_m.is_some_and(|s| s <= state.settings.local_sigma_m);
        if !sharp && visit.views <= state.settings.local_views {
            state.current = Some(visit);
            outputs.suspended.0 = false;
            return true;
        }
        visit.end = if sharp { VisitEnd::Sigma } else { VisitEnd::Views };
        state.visits.push(visit);
    }
    let offset = layout.start_camera_offset_m;
    let visited_radius = layout.roi_edge_m / 2.0;
    loop {
        let tracks = outputs.tracked.tracks();
        // A track already as sharp as a visit would make it needs no visit.
        let unsettled = state.queued(&tracks, visited_radius);
        let next = next_node(&unsettled, &state.visited_m, visited_radius, &state.region, &view.view.camera_m, &offset)
            .map(|t| (t.mean_m, Some((t.id, t.class(), t.sigma_m()))));
        let next = next.or_else(|| {
            if !state.settings.stem_gaps {
                return None;
            }
            let nodes: Vec<Vector3<f64>> =
                tracks.iter().map(|t| t.mean_m).filter(|m| state.region.contains(m)).collect();
            let band = (state.region.min_m.z, state.region.max_m.z);
            stem_gaps(&nodes, band, STEM_SPACING_BOUNDS_M)
                .into_iter()
                .filter(|g| state.visited_m.iter().all(|v| (v - g).norm() > visited_radius))
                .min_by(|a, b| {
                    let d = |g: &Vector3<f64>| (g + offset - view.view.camera_m).norm();
                    d(a).total_cmp(&d(b))
                })
                .map(|g| (g, None))
        });
        let Some((centre_m, track)) = next else {
            return false;
        };
        state.visited_m.push(centre_m);
        let roi = Roi { centre_m, edge_m: layout.roi_edge_m };
        let start = Viewpoint::new(centre_m + offset, centre_m);
        let mut visit = NodeVisit {
            track: track.map(|t| t.0),
            class: track.map(|t| t.1),
            roi_centre_m: centre_m.into(),
            first_view: view.index + 1,
            views: 0,
            sigma_m: track.map(|t| t.2),
            end: VisitEnd::Views,
        };
        let spec = match GridSpec::centred(roi.centre_m, Vector3::from(layout.grid_size_m), layout.grid_resolution_m) {
            Ok(s) if s.voxel_of(&start.camera_m).is_none() => s,
            Ok(_) => {
                visit.end = VisitEnd::StartInsideGrid;
                state.visits.push(visit);
                continue;
            }
            Err(e) => {
                // The settings were validated at load, so this is no visit's end but a bug's.
                outputs
                    .warnings
                    .write(TrialWarning::Plugin { plugin: "scan", message: format!("no grid at {centre_m:?}: {e}") });
                continue;
            }
        };
        if let Err(failure) = outputs.out.reach(reach, &start) {
            visit.end = VisitEnd::Unreachable(failure);
            state.visits.push(visit);
            continue;
        }
        let started = std::time::Instant::now();
        let mut grid = match VoxelGrid::new(spec, roi, layout.fusion) {
            Ok(g) => g,
            Err(e) => {
                outputs
                    .warnings
                    .write(TrialWarning::Plugin { plugin: "scan", message: format!("no grid at {centre_m:?}: {e}") });
                continue;
            }
        };
        if let Some(log) = &state.frames {
            if let Err(e) = log.replay_into(&mut grid) {
                outputs.warnings.write(TrialWarning::Plugin {
                    plugin: "scan",
                    message: format!("replay at {centre_m:?} failed: {e}"),
                });
            }
        }
        state.replay_s += started.elapsed().as_secs_f64();
        let previous = std::mem::replace(&mut outputs.perception.grid, grid);
        if state.global_map.is_none() {
            state.global_map = Some(previous);
        }
        let half = Vector3::from(state.settings.local_camera_half_m);
        *outputs.constraints = ViewConstraints::around_start_within(&start, &spec, roi, half);
        outputs.roi_changed.write(RoiChanged { roi });
        outputs.scoring.0 = true;
        outputs.out.proposal = Some(start);
        state.current = Some(visit);
        return true;
    }
}
