"""Python planners in the experiments, and the examples."""

import json
import subprocess
from pathlib import Path

import pytest

import gradient_nbv as nbv
from gradient_ascent import GradientAscent
from random_planner import RandomPlanner


def lines(path):
    return [json.loads(l) for l in path.read_text().splitlines() if l.strip()]


def test_the_gradient_ascent_example_reproduces_gradientnbv_bit_for_bit(tmp_path):
    out = tmp_path / "nodes.jsonl"
    nbv.run_experiment("nodes", "gradient", quick=True, shard=(1, 9), out=out)
    nbv.run_experiment("nodes", GradientAscent(), name="py-gradient", quick=True, shard=(1, 9), out=out)
    by_planner = {}
    for line in lines(out):
        by_planner.setdefault(line["planner"], {})[line["trial"]] = line
    assert sorted(by_planner) == ["gradient", "py-gradient"]
    assert sorted(by_planner["gradient"]) == sorted(by_planner["py-gradient"]) == [0, 9]
    for trial, builtin in by_planner["gradient"].items():
        ours = by_planner["py-gradient"][trial]
        assert ours["views"] == builtin["views"], f"trial {trial}"
    # nbv report puts the Python planner's row beside the built-in one.
    nbv_bin = Path(__file__).resolve().parents[2] / "target" / "release" / "nbv"
    if nbv_bin.exists():
        report = subprocess.run([str(nbv_bin), "report", str(out), "--out", str(tmp_path / "report")], capture_output=True, text=True)
        assert report.returncode == 0, report.stderr
        table = (tmp_path / "report" / "nodes.md").read_text() if (tmp_path / "report" / "nodes.md").exists() else report.stdout
        assert "py-gradient" in table and "GradientNBV" in table, table


def test_the_random_example_runs_two_trials_resumes_and_shards(tmp_path):
    out = tmp_path / "nodes.jsonl"
    nbv.run_experiment("nodes", RandomPlanner(), name="py-random", quick=True, shard=(1, 9), out=out)
    first = lines(out)
    assert [(l["planner"], l["trial"]) for l in first] == [("py-random", 0), ("py-random", 9)]
    assert all(len(l["views"]) == 6 and l["config"]["planner"]["external"]["label"] == "py-random" for l in first)
    nbv.run_experiment("nodes", RandomPlanner(), name="py-random", quick=True, shard=(1, 9), out=out)
    assert lines(out) == first, "a finished trial is not run again"
    parallel = tmp_path / "parallel.jsonl"
    nbv.run_experiment("nodes", RandomPlanner(), name="py-random", quick=True, shard=(1, 9), jobs=2, out=parallel)
    by_trial = {l["trial"]: l["views"] for l in lines(parallel)}
    assert by_trial == {l["trial"]: l["views"] for l in first}, "two jobs give the same trials"


def test_an_exception_in_a_planner_ends_its_trial_with_the_traceback_and_keeps_the_others(tmp_path):
    out = tmp_path / "nodes.jsonl"

    probe = nbv.Trial(experiment="nodes", trial=9, quick=True)
    start_of_trial_9 = probe.state.viewpoint.camera_m
    probe.stop()

    def flaky(state):
        if state.metrics[0].camera_m == start_of_trial_9 and state.index == 2:
            raise ZeroDivisionError("the planner's own bug")
        return None

    with pytest.raises(RuntimeError) as raised:
        nbv.run_experiment("nodes", flaky, name="flaky", quick=True, shard=(1, 9), out=out)
    text = str(raised.value)
    assert "ZeroDivisionError: the planner's own bug" in text and "Traceback" in text and "trial 9" in text
    assert [l["trial"] for l in lines(out)] == [0], "the trial before it is kept"


def test_names_and_arguments_are_checked(tmp_path):
    with pytest.raises(TypeError, match="name"):
        nbv.run_experiment("nodes", lambda s: None, quick=True, out=tmp_path / "x.jsonl")
    with pytest.raises(ValueError, match="name"):
        nbv.run_experiment("nodes", lambda s: None, name="my planner", quick=True, out=tmp_path / "x.jsonl")
    with pytest.raises(ValueError, match="name"):
        nbv.run_experiment("nodes", lambda s: None, name="gradient", quick=True, out=tmp_path / "x.jsonl")
    with pytest.raises(ValueError, match="shard"):
        nbv.run_experiment("nodes", "random", quick=True, shard=(3, 2), out=tmp_path / "x.jsonl")
    with pytest.raises(ValueError, match="planner"):
        nbv.run_experiment("nodes", "gradiant", quick=True, out=tmp_path / "x.jsonl")
    assert not (tmp_path / "x.jsonl").exists()


def test_ctrl_c_returns_promptly_and_keeps_the_results_written(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "nodes.jsonl"
    # A shell's background job starts with SIGINT ignored, and Python then installs no
    # KeyboardInterrupt handler: restore it, so the test holds however pytest was started.
    script = (
        "import gradient_nbv as nbv, signal, sys\n"
        "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
        "try:\n"
        f"    nbv.run_experiment('nodes', lambda s: None, name='idle', quick=True, out={str(out)!r})\n"
        "except KeyboardInterrupt:\n"
        "    sys.exit(42)\n"
    )
    # From a directory outside the source tree: `python -c` puts its working directory first on
    # the path, and python/ holds the package's source without its native module.
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=tmp_path)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (out.exists() and out.read_text().count("\n") >= 1):
        time.sleep(0.05)
    assert out.exists(), "no trial finished within two minutes"
    proc.send_signal(signal.SIGINT)
    sent = time.monotonic()
    assert proc.wait(timeout=60) == 42, "KeyboardInterrupt reaches the caller"
    waited = time.monotonic() - sent
    assert waited < 30, f"it took {waited:.1f} s to stop"
    kept = lines(out)
    assert 1 <= len(kept) < 18, "the running trial finished, the rest did not start"
    assert all(len(l["views"]) == 6 for l in kept)


def test_every_runner_writes_lines_at_the_fidelity_asked_for(tmp_path):
    out = tmp_path / "nodes.jsonl"
    nbv.run_experiment("nodes", "random", quick=True, shard=(1, 18), out=out, fidelity="learning")
    nbv.run_experiment("nodes", RandomPlanner(), name="py-random", quick=True, shard=(1, 18), out=out, fidelity="learning")
    # The same file at the paper's fidelity: its own trials, not taken for the learning ones.
    nbv.run_experiment("nodes", "random", quick=True, shard=(1, 18), out=out)
    seen = [(l["planner"], l["fidelity"], l["config"]["camera"]["width"], l["config"]["grid_resolution_m"]) for l in lines(out)]
    assert seen == [("random", "learning", 240, 0.004), ("py-random", "learning", 240, 0.004), ("random", "paper", 960, 0.002)]


def test_a_negative_trial_index_names_the_field():
    with pytest.raises(ValueError, match="trial"):
        nbv.Trial(experiment="nodes", trial=-3)
    with pytest.raises(ValueError, match="seed"):
        nbv.experiment_config("nodes", 0, seed=-1)
