"""What driving a trial from Python costs: GradientNBV built in against the same rule in Python.

    python python/benchmarks/overhead.py [--rounds 2] [--experiment nodes]

Both run every trial of the quick subset at the paper's resolution on one core, with the same
views (the Python ascent reproduces the built-in planner's per-view results bit for bit, which
the script checks), so the difference is the Python side's cost: building each view's state
(the map around the ROI as numpy arrays, the metrics and tracks), the planner's Python code, and
the hand-offs between the app's thread and Python's. Runs are interleaved trial by trial, the
order alternating, so a drift in the host's load hits both alike. Prints the ratio of the Python
trial's wall time to the built-in trial's, per trial and pooled, with its standard error.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "examples"))

import gradient_nbv as nbv  # noqa: E402
from gradient_ascent import GradientAscent  # noqa: E402


def one(experiment: str, trial: int, n: int, python: bool, out: Path) -> dict:
    if out.exists():
        out.unlink()
    if python:
        nbv.run_experiment(experiment, GradientAscent(), name="py-gradient", quick=True, shard=(trial + 1, n), out=out)
    else:
        nbv.run_experiment(experiment, "gradient", quick=True, shard=(trial + 1, n), out=out)
    (line,) = [json.loads(l) for l in out.read_text().splitlines() if l.strip()]
    return line


def cpu_name() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--experiment", default="nodes", choices=["nodes", "occlusion"])
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    n = nbv.experiment_trials(args.experiment, quick=True)
    ratios, rust_total, py_total, views_total = [], 0.0, 0.0, 0
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "line.jsonl"
        for r in range(args.rounds):
            for t in range(n):
                order = [False, True] if (t + r) % 2 == 0 else [True, False]
                lines = {python: one(args.experiment, t, n, python, out) for python in order}
                rust, py = lines[False], lines[True]
                if rust["views"] != py["views"]:
                    raise SystemExit(f"trial {t}: the Python ascent's views differ from GradientNBV's")
                ratios.append(py["elapsed_s"] / rust["elapsed_s"])
                rust_total += rust["elapsed_s"]
                py_total += py["elapsed_s"]
                views_total += len(rust["views"])
                print(f"round {r} trial {t:2}: built-in {rust['elapsed_s']:.3f} s, Python {py['elapsed_s']:.3f} s, ratio {ratios[-1]:.3f}", flush=True)
    mean = sum(ratios) / len(ratios)
    se = math.sqrt(sum((x - mean) ** 2 for x in ratios) / (len(ratios) - 1) / len(ratios))
    print(f"\nhost: {cpu_name()}, {os.cpu_count()} cores; Python {platform.python_version()}")
    print(f"{len(ratios)} trials ({args.experiment}, quick, {args.rounds} rounds), every view identical")
    print(f"per view: built-in {1e3 * rust_total / views_total:.1f} ms, Python {1e3 * py_total / views_total:.1f} ms")
    print(f"ratio Python / built-in: mean {mean:.4f} ± {se:.4f} (SE over trials), pooled {py_total / rust_total:.4f}")


if __name__ == "__main__":
    main()
