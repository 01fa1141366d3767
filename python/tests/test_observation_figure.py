"""The Gymnasium docs' figures come from `python/examples/observation_figure.py` (six panels of
one reset's observation) and `action_modes_figure.py` (where the action modes put the camera),
and `proposal` names the viewpoint an action takes."""

import pytest

pytest.importorskip("gymnasium")

import observation_figure  # noqa: E402 - python/examples, on the path by conftest


def test_the_observation_figure_draws_six_panels(tmp_path, monkeypatch):
    monkeypatch.setattr("sys.argv", ["observation_figure.py", "--out", str(tmp_path / "obs.png")])
    observation_figure.main()
    data = (tmp_path / "obs.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    # Three camera panels (960 × 540 shrunk to 320 × 180), three 180-pixel map slices, 6-pixel gaps.
    assert (width, height) == (3 * 320 + 3 * 180 + 5 * 6, 180)


def test_the_action_modes_figure_and_proposal(tmp_path, monkeypatch):
    import action_modes_figure
    import gymnasium as gym
    import numpy as np

    monkeypatch.setattr("sys.argv", ["action_modes_figure.py", "--out", str(tmp_path / "modes.png")])
    action_modes_figure.main()
    assert (tmp_path / "modes.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # `proposal` names the viewpoint that `step` then takes (the arm accepts this small move).
    env = gym.make("gradient_nbv/TargetedNode-v0", quick=True, episodes="sequential", fidelity="learning")
    env.reset(options={"trial": 7})
    action = np.array([0.3, -0.2, 0.1, 0.0, 0.0, 0.0])
    proposed = env.unwrapped.proposal(action)
    _, _, _, _, info = env.step(action)
    assert not info["refused"]
    assert np.allclose(info["camera_m"], proposed.camera_m) and np.allclose(info["target_m"], proposed.target_m)
    env.close()
