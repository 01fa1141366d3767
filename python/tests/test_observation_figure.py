"""The Gymnasium docs' observation figure comes from `python/examples/observation_figure.py`:
it draws six panels of one reset's observation into a PNG."""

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
