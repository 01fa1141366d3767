"""Draws what `TargetedNode-v0` observes at view 0 of one trial, as one PNG: the camera's RGB
image, its depth (near light, far dark, no return black), the detector's node masks (fruit
nodes red, leaf nodes blue), and the map observation's three channels (`occupancy`,
`semantic`, `observed`) as their middle z-slice, each of the D × D blocks a square.

    python python/examples/observation_figure.py --out assets/figures/gym-observation.png

Only numpy and the package: the PNG is written with zlib, so no plotting library is needed.
"""

import argparse
import struct
import zlib
from pathlib import Path

import numpy as np


def write_png(path: Path, rgb: np.ndarray) -> None:
    """Writes an (H, W, 3) uint8 image as an 8-bit RGB PNG."""
    h, w, _ = rgb.shape
    raw = b"".join(b"\x00" + rgb[y].tobytes() for y in range(h))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b"")
    path.write_bytes(png)


def gray(x: np.ndarray) -> np.ndarray:
    """A [0, 1] array as a gray RGB image."""
    v = (np.clip(x, 0.0, 1.0) * 255).astype(np.uint8)
    return np.repeat(v[..., None], 3, axis=-1)


def panels(obs: dict, tile: int) -> list:
    """The figure's panels, each `tile` pixels high."""
    rgb = obs["rgb"]
    h, w, _ = rgb.shape
    step = max(1, h // tile)
    shrink = lambda a: a[::step, ::step]  # noqa: E731 - one line, used four times
    depth = obs["depth_m"]
    near, far = 0.1, 0.75
    shade = np.where(depth > 0, 1.0 - (np.clip(depth, near, far) - near) / (far - near), 0.0)
    nodes = np.zeros((h, w, 3), np.uint8)
    nodes[obs["nodes"] == 1] = (220, 40, 30)
    nodes[obs["nodes"] == 2] = (60, 140, 230)
    out = [shrink(rgb), shrink(gray(shade)), shrink(nodes)]
    size = out[0].shape[0]
    for key in ("occupancy", "semantic", "observed"):
        grid = obs[key]
        z = grid.shape[2] // 2
        # x across, y down: the slice as the camera roughly sees the ROI from its start.
        block = np.kron(grid[:, :, z].T, np.ones((size // grid.shape[0], size // grid.shape[1])))
        pad = np.zeros((size, size))
        pad[: block.shape[0], : block.shape[1]] = block
        out.append(gray(pad))
    return out


def figure(obs: dict, tile: int = 180, gap: int = 6) -> np.ndarray:
    """The panels side by side on white, `gap` pixels apart."""
    ps = panels(obs, tile)
    height = max(p.shape[0] for p in ps)
    width = sum(p.shape[1] for p in ps) + gap * (len(ps) - 1)
    canvas = np.full((height, width, 3), 255, np.uint8)
    x = 0
    for p in ps:
        canvas[: p.shape[0], x : x + p.shape[1]] = p
        x += p.shape[1] + gap
    return canvas


def main() -> None:
    import gymnasium as gym

    import gradient_nbv  # noqa: F401 - registers the environments

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("gym-observation.png"), help="the PNG to write")
    parser.add_argument("--trial", type=int, default=7, help="the node experiment's trial (quick subset)")
    args = parser.parse_args()
    env = gym.make("gradient_nbv/TargetedNode-v0", quick=True, episodes="sequential", images=True)
    obs, _ = env.reset(options={"trial": args.trial})
    write_png(args.out, figure(obs))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
