"""Draws where the environment's `"step"` and `"absolute"` actions put the camera, as one PNG:
the camera region V^C (gray outline) and the ROI (red square) seen from above (x right, y up)
and from the side (x right, z up), the start camera (black), and p_c of 400 uniformly random
actions of each mode from the start: `"step"` (blue, within `step_m` of the camera, projected
onto V^C) and `"absolute"` (green, anywhere in V^C). `"viewpoint"` actions are ξ itself.

    python python/examples/action_modes_figure.py --out assets/figures/gym-action-modes.png

Only numpy and the package (the PNG is written as `observation_figure` writes it).
"""

import argparse
from pathlib import Path

import numpy as np

from observation_figure import write_png

PX_PER_M = 900
MARGIN_M = 0.03


def canvas(lo, hi):
    """A white image covering [lo, hi] (two axes) with a margin, and a metres→pixel function."""
    lo, hi = np.asarray(lo) - MARGIN_M, np.asarray(hi) + MARGIN_M
    w, h = ((hi - lo) * PX_PER_M).astype(int) + 1
    image = np.full((h, w, 3), 255, np.uint8)

    def px(p):
        x, y = (np.asarray(p) - lo) * PX_PER_M
        return int(x), int(h - 1 - y)

    return image, px


def rectangle(image, px, a, b, colour):
    (x0, y1), (x1, y0) = px(a), px(b)
    h, w, _ = image.shape
    for x in range(max(x0, 0), min(x1, w - 1) + 1):
        for y in (y0, y1):
            if 0 <= y < h:
                image[y, x] = colour
    for y in range(max(y0, 0), min(y1, h - 1) + 1):
        for x in (x0, x1):
            if 0 <= x < w:
                image[y, x] = colour


def dot(image, px, p, colour, r=2):
    x, y = px(p)
    h, w, _ = image.shape
    image[max(y - r, 0) : min(y + r + 1, h), max(x - r, 0) : min(x + r + 1, w)] = colour


def view(c, start, points, axes):
    """One projection (`axes`: (0, 1) from above, (0, 2) from the side)."""
    i, j = axes
    roi_lo = [x - c.roi_edge_m / 2 for x in c.roi_centre_m]
    roi_hi = [x + c.roi_edge_m / 2 for x in c.roi_centre_m]
    lo = [min(c.camera_min_m[k], roi_lo[k]) for k in (i, j)]
    hi = [max(c.camera_max_m[k], roi_hi[k]) for k in (i, j)]
    image, px = canvas(lo, hi)
    rectangle(image, px, [c.camera_min_m[i], c.camera_min_m[j]], [c.camera_max_m[i], c.camera_max_m[j]], (120, 120, 120))
    rectangle(image, px, [roi_lo[i], roi_lo[j]], [roi_hi[i], roi_hi[j]], (214, 39, 40))
    for colour, ps in points:
        for p in ps:
            dot(image, px, [p[i], p[j]], colour)
    dot(image, px, [start[i], start[j]], (0, 0, 0), r=4)
    return image


def main() -> None:
    import gymnasium as gym

    import gradient_nbv  # noqa: F401 - registers the environments

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("gym-action-modes.png"), help="the PNG to write")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    modes = {}
    for mode in ("step", "absolute"):
        env = gym.make("gradient_nbv/TargetedNode-v0", quick=True, episodes="sequential", action=mode, fidelity="learning")
        env.reset(options={"trial": 7})
        modes[mode] = [env.unwrapped.proposal(rng.uniform(-1, 1, 6)).camera_m for _ in range(400)]
        state = env.unwrapped.trial.state
        c, start = state.constraints, state.viewpoint.camera_m
        env.close()
    points = [((44, 160, 44), modes["absolute"]), ((31, 119, 180), modes["step"])]
    top, side = view(c, start, points, (0, 1)), view(c, start, points, (0, 2))
    height = max(top.shape[0], side.shape[0])
    figure = np.full((height, top.shape[1] + 12 + side.shape[1], 3), 255, np.uint8)
    figure[: top.shape[0], : top.shape[1]] = top
    figure[: side.shape[0], top.shape[1] + 12 :] = side
    write_png(args.out, figure)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
