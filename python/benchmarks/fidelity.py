"""What the learning preset costs in fidelity: the built-in planners on the quick subset at both.

    python python/benchmarks/fidelity.py [--experiment nodes] [--jobs 2] [--out-dir results/fidelity]

Runs the node (or occlusion) experiment's quick subset with GradientNBV, SamplingNBV,
ScreenedNBV and Random at the paper's fidelity and at the learning preset (resuming files that
exist), then prints a Markdown table: each planner's last-view ROI coverage, F1 and target-found
rate, the environment's return (the coverage gained over the episode, reward="coverage") and the
camera path at both fidelities with standard errors, the paired difference (learning − paper, per
trial) with its SE, and the mean wall time per trial on one core.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import gradient_nbv as nbv

PLANNERS = ["gradient", "sampling", "screened", "random"]
NAMES = {"gradient": "GradientNBV", "sampling": "SamplingNBV", "screened": "ScreenedNBV", "random": "Random"}


def mean_se(xs):
    m = sum(xs) / len(xs)
    se = math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1) / len(xs)) if len(xs) > 1 else float("nan")
    return m, se


def read(path: Path):
    out = {}
    for line in path.read_text().splitlines():
        if line.strip():
            d = json.loads(line)
            out[(d["planner"], d["trial"])] = d
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--experiment", default="nodes", choices=["nodes", "occlusion"])
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out-dir", default="results/fidelity")
    args = parser.parse_args()
    out_dir = Path(args.out_dir)
    files = {}
    for fidelity in ("paper", "learning"):
        files[fidelity] = out_dir / f"{args.experiment}-quick-{fidelity}.jsonl"
        nbv.run_experiment(args.experiment, PLANNERS, quick=True, jobs=args.jobs, out=files[fidelity], fidelity=fidelity)
    paper, learning = read(files["paper"]), read(files["learning"])
    metrics = [("coverage %", lambda d: d["views"][-1]["roi_coverage"]), ("F1 %", lambda d: d["views"][-1]["f1"]),
               ("target found %", lambda d: 100.0 * d["views"][-1]["target_detected"]),
               # The environment's return with reward="coverage": the last view's coverage less view 0's.
               ("return (coverage gain, points)", lambda d: d["views"][-1]["roi_coverage"] - d["views"][0]["roi_coverage"]),
               ("path m", lambda d: d["views"][-1]["trajectory_m"])]
    print(f"| planner | metric | paper | learning | learning − paper (paired) |")
    print("|---|---|---:|---:|---:|")
    for p in PLANNERS:
        trials = sorted(t for (q, t) in paper if q == p and (q, t) in learning)
        for name, f in metrics:
            a = [f(paper[(p, t)]) for t in trials]
            b = [f(learning[(p, t)]) for t in trials]
            (ma, sa), (mb, sb), (md, sd) = mean_se(a), mean_se(b), mean_se([y - x for x, y in zip(a, b)])
            digits = 3 if name == "path m" else 1
            print(f"| {NAMES[p]} | {name} | {ma:.{digits}f} ± {sa:.{digits}f} | {mb:.{digits}f} ± {sb:.{digits}f} | {md:+.{digits}f} ± {sd:.{digits}f} |")
        ta = mean_se([paper[(p, t)]["elapsed_s"] for t in trials])[0]
        tb = mean_se([learning[(p, t)]["elapsed_s"] for t in trials])[0]
        print(f"| {NAMES[p]} | wall s / trial | {ta:.2f} | {tb:.2f} | {tb / ta:.2f}× |")
    print(f"\n{len(trials)} trials per planner ({args.experiment}, quick subset, experiment seed 0)")


if __name__ == "__main__":
    main()
