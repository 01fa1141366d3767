"""The package: configuration, trials, bad input."""

import json
import math

import numpy as np
import pytest

import gradient_nbv as nbv


def test_the_default_configuration_round_trips_and_names_its_fields():
    config = nbv.default_config()
    assert config["views"] == 5 and config["planner"] == "scripted"
    assert "grid_resolution_m" in nbv.config_fields()


def test_a_configuration_error_names_the_fields_path():
    with pytest.raises(ValueError, match=r"^robot\.speed_fraction"):
        nbv.run_trial(robot={"speed_fraction": -1.0})
    with pytest.raises(ValueError, match=r"planner\.gradient\.step_sise"):
        nbv.run_trial(planner={"gradient": {"step_sise": 0.5}})
    with pytest.raises(ValueError, match=r"^planner: unknown planner"):
        nbv.run_trial(planner="gradiant")


def test_unknown_keyword_arguments_and_bad_values_raise_the_right_errors():
    with pytest.raises(TypeError, match="viewz"):
        nbv.run_trial(viewz=3)
    with pytest.raises(ValueError, match="NaN"):
        nbv.run_trial(roi_edge_m=float("nan"))
    with pytest.raises(TypeError):
        nbv.run_trial(config=42)
    with pytest.raises(ValueError, match="experiment"):
        nbv.experiment_config("plants", 0)
    with pytest.raises(ValueError, match="trial"):
        nbv.experiment_config("nodes", 18, quick=True)
    with pytest.raises(ValueError, match="seed"):
        nbv.experiment_config("nodes", 0, seed=1 << 20)


def test_a_trial_runs_as_nbv_run_does_and_records(tmp_path):
    record = tmp_path / "trial.rrd"
    result = nbv.run_trial(views=2, record=record)
    assert result.completed and len(result.views) == 3
    assert [v.view for v in result.views] == [0, 1, 2]
    assert 0.0 < result.views[-1].roi_coverage <= 100.0
    assert record.stat().st_size > 1000
    again = nbv.run_trial(views=2)
    assert again.views == result.views, "the same configuration gives the same bits"


def test_viewpoints_are_checked():
    with pytest.raises(ValueError, match="finite"):
        nbv.Viewpoint((math.nan, 0.0, 1.0), (0.6, 0.0, 1.0))
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        nbv.Viewpoint((0.0, 1.0), (0.6, 0.0, 1.0))
    with pytest.raises(TypeError, match="dtype"):
        nbv.Viewpoint(np.array(["a", "b", "c"]), (0.6, 0.0, 1.0))
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        nbv.Viewpoint.from_array(np.zeros((2, 3)))
