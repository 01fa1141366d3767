"""Writes the Python package's API reference, generated from its docstrings by pdoc.

Use (with the package and pdoc installed, as the test environment has them):

    python python/tools/api_reference.py              # writes target/api/python/index.html
    python python/tools/api_reference.py --out DIR

The reference covers `gradient_nbv` (trials, experiments, the utility), `gradient_nbv.envs`
(the Gymnasium environments) and `gradient_nbv.sb3` (the Stable-Baselines3 vector
environment). `python/tests/test_api_reference.py` builds it, so a docstring pdoc cannot render
fails the suite.
"""

import argparse
from pathlib import Path

import pdoc
import pdoc.render

#: The modules the reference covers.
MODULES = ["gradient_nbv", "gradient_nbv.envs", "gradient_nbv.sb3"]


def write(out: Path) -> Path:
    """Renders the reference into `out`; returns its index page."""
    pdoc.render.configure(docformat="restructuredtext", show_source=False, footer_text="gradient-nbv-rs")
    pdoc.pdoc(*MODULES, output_directory=out)
    return out / "index.html"


def main() -> None:
    root = Path(__file__).resolve().parents[2]
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=root / "target" / "api" / "python", help="output directory")
    args = parser.parse_args()
    print(f"wrote {write(args.out)}")


if __name__ == "__main__":
    main()
