"""Steps per second of the Gymnasium environment, one world and a vector of worlds.

    python python/benchmarks/throughput.py [--fidelity learning] [--steps 200] [--worlds 2]

Random actions (step mode) on the node experiment's trials, resets included (each episode is a
new trial: its scene, arm and first view). One world runs its app on one core; the vector
environment steps its worlds at once, each on its own thread, with same-step resets (the
Stable-Baselines3 adapter, `gradient_nbv.sb3.SB3VecEnv`, as training uses it). Every counted
step takes a view; a reset is part of the step that ends an episode. (Gymnasium's own vector
interface, `TargetedNodeVectorEnv.step`, resets at the next step instead: that step takes no
view, and is not a step here.) Prints steps per second and the ratio of the vector's rate to
one world's.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from gradient_nbv.envs import TargetedNodeEnv
from gradient_nbv.sb3 import SB3VecEnv


def single(fidelity: str, steps: int, seed: int) -> float:
    env = TargetedNodeEnv(fidelity=fidelity)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    started = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, _, _ = env.step(rng.uniform(-1, 1, 6))
        if terminated:
            env.reset()
    elapsed = time.perf_counter() - started
    env.close()
    return steps / elapsed


def vector(fidelity: str, steps: int, worlds: int, seed: int) -> float:
    env = SB3VecEnv(worlds, fidelity=fidelity)
    rng = np.random.default_rng(seed)
    env.seed(seed)
    env.reset()
    started = time.perf_counter()
    for _ in range(steps // worlds):
        env.step(rng.uniform(-1, 1, (worlds, 6)))
    elapsed = time.perf_counter() - started
    env.close()
    return (steps // worlds) * worlds / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--fidelity", default="learning", choices=["paper", "learning"])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--worlds", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    one, many = [], []
    for r in range(args.rounds):
        one.append(single(args.fidelity, args.steps, r))
        many.append(vector(args.fidelity, args.steps, args.worlds, r))
        print(f"round {r}: one world {one[-1]:.1f} steps/s, {args.worlds} worlds {many[-1]:.1f} steps/s", flush=True)
    cpu = next((l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name")), platform.processor())
    print(f"\nhost: {cpu}, {os.cpu_count()} cores; fidelity {args.fidelity}; {args.steps} steps a run, resets included")
    print(f"one world: {np.mean(one):.1f} steps/s; {args.worlds} worlds: {np.mean(many):.1f} steps/s; ratio {np.mean(many) / np.mean(one):.2f}")


if __name__ == "__main__":
    main()
