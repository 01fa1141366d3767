"""Evaluates a trained policy on the full node experiment beside the built-in planners.

    pip install "./python[train]"
    python python/examples/evaluate_policy.py python/examples/policies/ppo_nodes --seeds 0 1 --jobs 2

The policy (``.zip``, with its card ``.json`` from ``train_ppo.py``) plans every view of the
node experiment's 288 trials through ``TargetedNodeEnv.as_planner``, at the preset and with the
action settings it was trained with, for each experiment seed; GradientNBV, SamplingNBV,
ScreenedNBV and Random run the same trials at the same preset. Every results line goes to
``--out`` (resumable, and ``nbv report`` reads it); the script then prints, per planner, the
last view's ROI coverage, F1 and camera path (mean ± SE over the pooled trials) and the
policy's paired difference to each planner (mean ± paired SE), as a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

try:
    import torch
    from stable_baselines3 import PPO
except ImportError:  # pragma: no cover - an extra of its own
    sys.exit('error: this example needs Stable-Baselines3: pip install "./python[train]"')

import gradient_nbv as nbv
from gradient_nbv.envs import TargetedNodeEnv

BUILTIN = ("gradient", "sampling", "screened", "random")
NAMES = {"gradient": "GradientNBV", "sampling": "SamplingNBV", "screened": "ScreenedNBV", "random": "Random"}


def mean_se(x: np.ndarray) -> str:
    return f"{x.mean():.1f} ± {x.std(ddof=1) / len(x) ** 0.5:.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("policy", type=Path, help="the policy's path without suffix (its .zip and .json)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="experiment seeds (training used none of them)")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--name", default="ppo", help="the policy's name in the results")
    parser.add_argument("--quick", action="store_true", help="the quick subset's 18 trials instead of 288")
    parser.add_argument("--out", type=Path, default=Path("results/nodes-learning-policy.jsonl"))
    args = parser.parse_args()
    card = json.loads(args.policy.with_suffix(".json").read_text())
    settings = dict(card["env"])
    settings["step_m"] = tuple(settings["step_m"])
    torch.set_num_threads(1)
    model = PPO.load(args.policy.with_suffix(".zip"), device="cpu")
    env = TargetedNodeEnv(**settings)

    def policy(obs):
        action, _ = model.predict(obs, deterministic=True)
        return action

    fidelity = settings["fidelity"]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    for seed in args.seeds:
        print(f"seed {seed}: the built-in planners", flush=True)
        nbv.run_experiment("nodes", list(BUILTIN), quick=args.quick, seed=seed, jobs=args.jobs, out=args.out, fidelity=fidelity)
        print(f"seed {seed}: the policy {args.name}", flush=True)
        nbv.run_experiment("nodes", env.as_planner(policy), name=args.name, quick=args.quick, seed=seed, jobs=args.jobs, out=args.out, fidelity=fidelity)
    env.close()

    last = defaultdict(dict)  # planner -> (seed, trial) -> (coverage, f1, path)
    for text in args.out.read_text().splitlines():
        line = json.loads(text)
        if line["seed"] in args.seeds and line.get("fidelity") == fidelity and line["quick"] == args.quick:
            v = line["views"][-1]
            last[line["planner"]][(line["seed"], line["trial"])] = (v["roi_coverage"], v["f1"], v["trajectory_m"])
    keys = sorted(last[args.name])
    table = ["| planner | trials | coverage % @5 | F1 % @5 | path m @5 | policy − planner: coverage | F1 | path m |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
    ours = np.array([last[args.name][k] for k in keys])
    for planner in (args.name, *BUILTIN):
        theirs = np.array([last[planner][k] for k in keys])
        row = f"| {NAMES.get(planner, planner)} | {len(keys)} | {mean_se(theirs[:, 0])} | {mean_se(theirs[:, 1])} | {theirs[:, 2].mean():.3f} |"
        if planner == args.name:
            row += " – | – | – |"
        else:
            d = ours - theirs
            se = d.std(axis=0, ddof=1) / len(d) ** 0.5
            row += f" {d[:, 0].mean():+.1f} ± {se[0]:.1f} | {d[:, 1].mean():+.1f} ± {se[1]:.1f} | {d[:, 2].mean():+.3f} ± {se[2]:.3f} |"
        table.append(row)
    print(f"\nexperiment seeds {args.seeds}, fidelity {fidelity}, last view; mean ± SE, differences paired per trial\n")
    print("\n".join(table))


if __name__ == "__main__":
    main()
