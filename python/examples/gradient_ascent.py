"""GradientNBV in Python: gradient ascent on the paper's utility I_s with its exact gradient.

    python gradient_ascent.py           # the quick node subset, results in results/nodes-quick.jsonl
    nbv report results/nodes-quick.jsonl

The rule is the built-in GradientNBV's with its defaults, operation for operation: p_t is moved
to the target track's estimate, one utility call gives I_s and ∂I_s/∂ξ, the step α·∂I_s/∂ξ/N_ROI
(α = 0.065, N_ROI the rays that can see the ROI) is halved whenever the camera's step turns back,
capped at 15 cm, and halved again on each refused move, up to five tries. Float64 arithmetic in
the same order gives the same bits, so its per-view results equal the built-in planner's.
"""

from __future__ import annotations

import argparse
import math
from typing import List, Optional

import gradient_nbv as nbv

MAX_TRIES = 5


class GradientAscent:
    """GradientNBV's plain ascent with the settling rule (fresh state per trial)."""

    def __init__(self, step_size: float = 0.065, max_step_m: float = 0.15, settle: bool = True):
        self.step_size = step_size
        self.max_step_m = max_step_m
        self.settle = settle
        self._trial_start: Optional[tuple] = None
        self._last_camera_step: Optional[List[float]] = None
        self._step_scale = 1.0

    def _new_trial(self, state: nbv.State) -> None:
        # View 0 starts a trial: the ascent's memory belongs to the last one.
        if state.index == 0:
            self._last_camera_step = None
            self._step_scale = 1.0

    def __call__(self, state: nbv.State) -> Optional[nbv.Viewpoint]:
        self._new_trial(state)
        c = state.constraints
        track = state.target_track
        here = state.viewpoint
        current = c.project(nbv.Viewpoint(here.camera_m, tuple(track.mean_m)) if track is not None else here)
        u = state.utility(current, objective="ray_sum", gradient=True)
        g = [float(x) for x in u.gradient]
        xi = list(current.camera_m + current.target_m)

        def stepped(s: List[float], scale: float) -> nbv.Viewpoint:
            return c.project(nbv.Viewpoint.from_array([xi[k] + scale * s[k] for k in range(6)]))

        step = [0.0] * 6
        if u.gain_bits > 0.0 and all(math.isfinite(x) for x in g):
            per_ray = 1.0 / max(u.roi_rays, 1)
            step = [self.step_size * g[k] * per_ray for k in range(6)]
            if self.settle:
                scaled = [s * self._step_scale for s in step]
                moved = stepped(scaled, 1.0).camera_m
                camera = [moved[k] - current.camera_m[k] for k in range(3)]
                if self._last_camera_step is not None:
                    dot = 0.0
                    for a, b in zip(camera, self._last_camera_step):
                        dot += a * b
                    if dot < 0.0:
                        self._step_scale *= 0.5
                self._last_camera_step = camera
                step = [s * self._step_scale for s in step]
            for part in (0, 3):
                n = math.sqrt(step[part] * step[part] + step[part + 1] * step[part + 1] + step[part + 2] * step[part + 2])
                if n > self.max_step_m:
                    for k in range(part, part + 3):
                        step[k] *= self.max_step_m / n
        scale = 1.0
        for _ in range(MAX_TRIES):
            nxt = stepped(step, scale)
            if state.reachable(nxt) is None:
                return nxt
            scale *= 0.5
        return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--experiment", default="nodes", choices=["nodes", "occlusion"])
    parser.add_argument("--full", action="store_true", help="the whole experiment instead of the quick subset")
    parser.add_argument("--out", default=None, help="results file (default: the experiment's)")
    parser.add_argument("--jobs", type=int, default=1)
    args = parser.parse_args()
    # One planner object per job would share the ascent's memory between trials run at once.
    if args.jobs != 1:
        parser.error("the ascent keeps state across a trial's views: run it with --jobs 1")
    path = nbv.run_experiment(
        args.experiment, GradientAscent(), name="py-gradient", quick=not args.full, out=args.out, jobs=args.jobs
    )
    print(f"results in {path}")


if __name__ == "__main__":
    main()
