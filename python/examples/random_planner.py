"""A random planner in Python: each view, a viewpoint drawn uniformly within 10 cm of the current
one (p_c and p_t each), projected onto the constraints, redrawn when the arm cannot take it.

    python random_planner.py            # the quick node subset, results in results/nodes-quick.jsonl
    nbv report results/nodes-quick.jsonl

It is the built-in Random planner's rule with numpy's generator, so its draws (and results)
differ from the built-in's; its row sits beside the built-in planners' in the report.
"""

from __future__ import annotations

import argparse

import numpy as np

import gradient_nbv as nbv

RADIUS_M = 0.10
MAX_TRIES = 5


def in_ball(rng: np.random.Generator, centre, radius_m: float) -> np.ndarray:
    """A point uniform in the ball of ``radius_m`` around ``centre``."""
    while True:
        v = rng.uniform(-1.0, 1.0, size=3)
        if v @ v <= 1.0:
            return np.asarray(centre) + v * radius_m


class RandomPlanner:
    """Draws the next viewpoint at random near the current one."""

    def __init__(self, seed: int = 0):
        self.seed = seed

    def __call__(self, state: nbv.State):
        # One stream per trial and view, so the draws do not depend on the order trials run in.
        first = state.metrics[0]
        rng = np.random.default_rng([self.seed, state.index, *np.frombuffer(np.array(first.camera_m).tobytes(), np.uint32)])
        for _ in range(MAX_TRIES):
            candidate = nbv.Viewpoint(
                in_ball(rng, state.viewpoint.camera_m, RADIUS_M), in_ball(rng, state.viewpoint.target_m, RADIUS_M)
            )
            candidate = state.constraints.project(candidate)
            if state.reachable(candidate) is None:
                return candidate
        return None  # keep the current viewpoint


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--experiment", default="nodes", choices=["nodes", "occlusion"])
    parser.add_argument("--full", action="store_true", help="the whole experiment instead of the quick subset")
    parser.add_argument("--out", default=None, help="results file (default: the experiment's)")
    parser.add_argument("--jobs", type=int, default=1)
    args = parser.parse_args()
    path = nbv.run_experiment(
        args.experiment, RandomPlanner(), name="py-random", quick=not args.full, out=args.out, jobs=args.jobs
    )
    print(f"results in {path}")


if __name__ == "__main__":
    main()
