"""The API reference builds from the docstrings (pdoc) and has a page entry for every public
name of the package."""

import sys
from pathlib import Path

import gradient_nbv

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
import api_reference  # noqa: E402


def test_the_api_reference_covers_every_public_name(tmp_path, monkeypatch):
    # Outside the source tree, so pdoc documents the installed package without asking which.
    monkeypatch.chdir(tmp_path)
    index = api_reference.write(tmp_path)
    assert index.exists()
    page = (tmp_path / "gradient_nbv.html").read_text()
    missing = [name for name in gradient_nbv.__all__ if f'id="{name}"' not in page]
    assert not missing, f"not in the reference: {missing}"
    for module in ("envs", "sb3"):
        assert (tmp_path / "gradient_nbv" / f"{module}.html").exists()
