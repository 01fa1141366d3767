"""The stepwise trial: the same simulation as `nbv run`, the utility on its map, bad input."""

import math

import numpy as np
import pytest

import gradient_nbv as nbv

QUICK_TRIALS = [0, 7]


def viewpoints_of(result):
    return [nbv.Viewpoint(v.camera_m, v.target_m) for v in result.views]


@pytest.mark.parametrize("trial", QUICK_TRIALS)
def test_the_viewpoints_sampling_took_give_its_metrics_bit_for_bit(trial):
    config = nbv.experiment_config("nodes", trial, quick=True)
    config["planner"] = "sampling"
    reference = nbv.run_trial(config)
    config["planner"] = "scripted"
    stepwise = nbv.Trial(config)
    for view in viewpoints_of(reference)[1:]:
        stepwise.step(view)
    assert stepwise.done and stepwise.result.completed
    ours, theirs = stepwise.result.views, reference.views
    assert len(ours) == len(theirs)
    for a, b in zip(ours, theirs):
        assert (a.roi_coverage, a.f1, a.recall, a.precision) == (b.roi_coverage, b.f1, b.recall, b.precision)
        assert (a.camera_m, a.target_m, a.trajectory_m) == (b.camera_m, b.target_m, b.trajectory_m)


def test_the_state_after_each_view():
    trial = nbv.Trial(experiment="nodes", trial=0, quick=True, map_margin=2)
    state = trial.state
    assert state.index == 0 and len(state.metrics) == 1
    m = state.map
    assert m.occupancy.dtype == np.float32 and m.semantic.dtype == np.float32 and m.observed.dtype == np.bool_
    assert m.occupancy.shape == m.semantic.shape == m.observed.shape == m.in_roi.shape
    # The ROI box is 30 voxels of 2 mm, grown by 2 on each side.
    assert m.occupancy.shape == (34, 34, 34)
    assert int(m.in_roi.sum()) == 30**3
    assert 0.0 < m.observed[m.in_roi].mean() * 100 == pytest.approx(state.metrics[0].roi_coverage, abs=1e-9)
    assert state.constraints.project(state.viewpoint) == state.viewpoint
    while not trial.done:
        state = trial.step(None)
    assert trial.result.completed and len(trial.result.views) == 6
    assert trial.result.config["planner"] == {"external": {"label": "python", "objective": "ray_sum"}}


def test_the_utility_on_the_map_is_what_the_next_view_records():
    # A view's recorded utility is its value on the map before its frame is fused: the map the
    # state of the view before holds. Asked from Python, it must be the same bits.
    trial = nbv.Trial(experiment="nodes", trial=3, quick=True)
    ahead = []
    while not trial.done:
        state = trial.state
        nxt = state.constraints.project(
            nbv.Viewpoint(np.add(state.viewpoint.camera_m, (0.0, 0.02, 0.01)), state.viewpoint.target_m)
        )
        value = trial.utility(nxt, gradient=False)
        with_gradient = trial.utility(nxt, gradient=True)
        assert with_gradient.value == value.value and with_gradient.gradient.shape == (6,)
        assert value.gradient is None
        ahead.append(value.gain_bits)
        trial.step(nxt)
    recorded = [v.utility for v in trial.result.views[1:]]
    assert recorded == ahead
    calls = [v.utility_calls for v in trial.result.views]
    assert calls == [0, 2, 4, 6, 8, 10], "each utility call is counted"


def test_refused_moves_are_counted_not_raised():
    trial = nbv.Trial(experiment="nodes", trial=0, quick=True)
    state = trial.state
    far = nbv.Viewpoint(np.add(state.viewpoint.camera_m, (0.5, 0.0, 0.0)), state.viewpoint.target_m)
    assert trial.reachable(far) is not None
    trial.step(far)
    assert trial.last_refusal is not None
    assert trial.state.viewpoint == state.viewpoint, "the camera stays"
    assert trial.state.metrics[-1].motion_failures == 2, "the check and the proposal"
    trial.stop()
    assert not trial.result.completed and len(trial.result.views) == 2


def test_bad_input_raises_and_the_interpreter_survives():
    trial = nbv.Trial(views=1)
    with pytest.raises(ValueError, match="finite"):
        trial.step((np.array([math.inf, 0.0, 1.0]), (0.6, 0.0, 1.0)))
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        trial.step(np.zeros(5))
    with pytest.raises(TypeError):
        trial.step("left")
    with pytest.raises(ValueError, match="objective"):
        trial.utility(trial.state.viewpoint, objective="voxel_gian")
    with pytest.raises(TypeError, match="dtype"):
        trial.step(np.array(["x"] * 6))
    assert trial.state is not None, "a refused call changes nothing"
    trial.step(None)
    assert trial.done
    with pytest.raises(RuntimeError, match="over"):
        trial.step(None)
    with pytest.raises(RuntimeError, match="over"):
        trial.utility(nbv.Viewpoint((0.3, 0.0, 1.0), (0.6, 0.0, 1.0)))
    with pytest.raises(TypeError, match="experiment"):
        nbv.Trial(trial=3)
    with pytest.raises(TypeError, match="viewz"):
        nbv.Trial(viewz=2)
