"""The native module's stub (`_native.pyi`) cannot drift from the module: mypy's stubtest compares
every name, signature and default of the installed extension with the stub; and the package
reads Rust's logic and name tables instead of copying them."""

import dataclasses
import json
import subprocess
import sys
import tempfile

import numpy as np
import pytest

import gradient_nbv as nbv
from gradient_nbv import _native


def test_the_stub_matches_the_native_module():
    # From a scratch directory, so the installed wheel is what stubtest imports.
    with tempfile.TemporaryDirectory() as cwd:
        done = subprocess.run(
            [sys.executable, "-m", "mypy.stubtest", "gradient_nbv._native", "--ignore-disjoint-bases"],
            cwd=cwd,
            capture_output=True,
            text=True,
        )
    assert done.returncode == 0, done.stdout + done.stderr


def test_the_name_lists_are_rusts():
    assert nbv.FIDELITIES == ("paper", "learning")
    assert nbv.OBJECTIVES == ("ray_sum", "voxel_gain", "voxel_gain_chord")


def test_the_projection_is_the_planners_one():
    constraints = nbv.Constraints((0.0, -0.2, 0.9), (0.3, 0.2, 1.3), (0.6, 0.0, 1.1), 0.06)
    p = constraints.project(nbv.Viewpoint((-1.0, 0.1, 2.0), (0.7, -0.02, 1.1)))
    assert p.camera_m == (0.0, 0.1, 1.3)
    assert p.target_m == (0.63, -0.02, 1.1)


def test_a_trials_records_and_tracks_read_as_rust_writes_them():
    trial = nbv.Trial(experiment="nodes", trial=0, quick=True)
    state = trial.state
    # Every field of Rust's view record, and no other, is a field of ViewMetrics.
    names = {f.name for f in dataclasses.fields(nbv.ViewMetrics)}
    snapshot_keys = set(trial._native.snapshot()["records"][0])
    assert names == snapshot_keys
    for _ in range(3):
        if trial.done:
            break
        trial.step(state.constraints.project(nbv.Viewpoint.from_array(state.viewpoint.as_array() + 0.03)))
        state = trial.state if not trial.done else state
    for t in state.tracks:
        # The class and σ are the tracker's: majority vote (ties to fruit), √(trace Σ / 3).
        assert t.node_class == ("leaf" if t.votes[1] > t.votes[0] else "fruit")
        assert t.sigma_m == float(np.sqrt(np.trace(t.covariance_m2) / 3.0))
    assert state.tracks, "the trial tracked no node in four views: the check above checked nothing"


def test_a_results_warning_reads_with_its_kind_and_old_texts_still_read():
    new = nbv.TrialWarning._from_native({"kind": "refused", "view": 3, "message": "view 3: planner x proposed …"})
    assert (new.kind, new.view, str(new)) == ("refused", 3, "view 3: planner x proposed …")
    assert nbv.TrialWarning._from_native("scan: no grid") == nbv.TrialWarning("unclassified", None, "scan: no grid")


def test_configurations_and_results_cross_as_python_objects_in_rusts_field_order():
    config = nbv.default_config()
    # Fields in the order Rust declares them (the order `nbv run --metrics` writes), lists for
    # arrays, so a configuration is edited in place.
    assert list(config)[:2] == ["seed", "views"]
    assert isinstance(config["grid_size_m"], list)
    config["grid_size_m"][2] = 0.5
    config["views"] = 1
    checked = nbv._native.check_config(config)
    assert checked["grid_size_m"][2] == 0.5 and checked == nbv._native.check_config(checked)
    result = nbv.run_trial(checked)
    assert result.raw["trial"] == checked
    # The JSON text reads back to the same values, bit for bit.
    assert json.loads(result.json) == result.raw
    assert [v.roi_coverage for v in result.views] == [v["roi_coverage"] for v in result.raw["views"]]


def test_nan_and_infinity_in_a_configuration_are_refused_by_path():
    config = nbv.default_config()
    config["grid_size_m"][1] = float("nan")
    with pytest.raises(ValueError, match=r"config\.grid_size_m\[1\]: NaN \(NaN and infinity"):
        nbv.run_trial(config)
    # A value of the wrong type is named by its path too.
    with pytest.raises(ValueError, match=r"^views: .*'str'"):
        nbv.run_trial(views="three")
