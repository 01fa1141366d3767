"""Trains a PPO view planner on the node experiment's scenes at the learning preset.

    pip install "./python[train]"                       # Stable-Baselines3 (and PyTorch)
    python python/examples/train_ppo.py --timesteps 100000 --out python/examples/policies/ppo_nodes

Stable-Baselines3's PPO drives the Rust worlds through :class:`gradient_nbv.sb3.SB3VecEnv`, every
world on its own thread, with ``MultiInputPolicy`` on the Dict observation. The policy moves the
camera in the step mode: each view's p_c and p_t move by at most 9 cm (the step box's
diagonal), under the 10 cm SamplingNBV, ScreenedNBV and Random may move, so that a learned lead
cannot come from moving farther than they do; the reward is the coverage gained less
``--path-cost`` points per metre moved.

Seeds: training episodes draw their experiment seed from 3 .. 2^20, the periodic validation runs
the quick subset's trials at experiment seed 2, and the evaluation (``evaluate_policy.py``) uses
experiment seeds 0 and 1, which training never sees. Written next to ``--out``: the policy
(``.zip``), its card (``.json``: the command, budget, seeds, host, wall time and the learning
curve's points: the training episodes' mean return per 2000 steps and every validation) and the
learning curve (``.svg`` and ``.png``; ``--replot`` redraws it from the card).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

try:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
except ImportError:  # pragma: no cover - an extra of its own
    sys.exit('error: this example needs Stable-Baselines3: pip install "./python[train]"')

from gradient_nbv.envs import TargetedNodeEnv
from gradient_nbv.sb3 import SB3VecEnv

#: The environment the policy is trained, validated and evaluated in (evaluate_policy.py reads
#: it back from the policy's card).
ENV_SETTINGS = {
    "experiment": "nodes",
    "fidelity": "learning",
    "action": "step",
    # At most 9 cm per view for p_c and for p_t (the step box's diagonal): under the 10 cm that
    # SamplingNBV, ScreenedNBV and Random may move, and five such views stay within 1.2 times
    # Random's mean path (0.38 m).
    "step_m": (0.09 / 3**0.5, 0.09 / 3**0.5),
    "reward": "coverage",
    "map_voxels": 5,
}
TRAIN_SEEDS = (3, 1 << 20)
VALIDATION_SEED = 2


def cpu_name() -> str:
    try:
        return next(l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or "unknown CPU"


def validate(model: "PPO", settings: dict) -> dict:
    """The deterministic policy on the quick subset's trials at the validation seed: the mean
    return (the reward's sum, the path cost included), the coverage gained, and the path."""
    env = TargetedNodeEnv(quick=True, episodes="sequential", experiment_seed=VALIDATION_SEED, **settings)
    returns, gains, paths = [], [], []
    for trial in range(env._world.trials):
        obs, info = env.reset(options={"trial": trial, "experiment_seed": VALIDATION_SEED})
        first, total, done = info["roi_coverage"], 0.0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, done, _, info = env.step(action)
            total += reward
        returns.append(total)
        gains.append(info["roi_coverage"] - first)
        paths.append(info["trajectory_m"])
    env.close()
    se = lambda x: float(np.std(x, ddof=1) / len(x) ** 0.5)  # noqa: E731
    return {"return": float(np.mean(returns)), "return_se": se(returns), "coverage_gain": float(np.mean(gains)), "coverage_gain_se": se(gains), "path_m": float(np.mean(paths))}


class Curve(BaseCallback):
    """Keeps the training episodes' returns and validates every `every` steps."""

    def __init__(self, every: int, settings: dict, max_s: float):
        super().__init__()
        self.every, self.settings, self.max_s = every, settings, max_s
        self.train: list = []
        self.validation: list = []
        self.next = 0
        self.started = time.perf_counter()
        self.running = np.zeros(0)

    def _on_training_start(self) -> None:
        self.running = np.zeros(self.training_env.num_envs)

    def _on_step(self) -> bool:
        self.running += self.locals["rewards"]
        for i, done in enumerate(self.locals["dones"]):
            if done:
                self.train.append((self.num_timesteps, float(self.running[i])))
                self.running[i] = 0.0
        if self.num_timesteps >= self.next:
            v = validate(self.model, self.settings)
            v.update(steps=self.num_timesteps, wall_s=time.perf_counter() - self.started)
            self.validation.append(v)
            print(f"\nsteps {self.num_timesteps}: validation return {v['return']:.2f} ± {v['return_se']:.2f}, path {v['path_m']:.3f} m", flush=True)
            self.next += self.every
        # The wall-time budget ends training (at a step boundary; the policy is saved).
        return time.perf_counter() - self.started < self.max_s


def binned(train: list, width: int = 2000) -> list:
    """The training episodes' returns as (bin's last step, mean return, episodes) per `width` steps."""
    bins: dict = {}
    for step, ret in train:
        b = bins.setdefault(int(step) // width, [0, 0.0, 0])
        b[0], b[1], b[2] = max(b[0], int(step)), b[1] + ret, b[2] + 1
    return [[last, round(total / n, 4), n] for _, (last, total, n) in sorted(bins.items())]


def plot(train: list, validation: list, out: Path, title: str, path_cost: float) -> None:
    """The learning curve: the training episodes' returns and the validation's, to .svg and .png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=150)
    if train:
        steps, ret, _ = np.array(train).T
        ax.plot(steps, ret, color="tab:blue", lw=1.2, label="training episodes, mean per 2000 steps")
    if validation:
        v = validation
        s = [x["steps"] for x in v]
        m = np.array([x["return"] for x in v])
        e = np.array([x["return_se"] for x in v])
        ax.errorbar(s, m, yerr=e, color="tab:red", marker="o", ms=3, lw=1.2, capsize=2, label="validation (seed 2, quick trials)")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("return, points" if not path_cost else f"return: coverage gained − {path_cost:g}/m × path", fontsize=8)
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(out.with_suffix(".svg"))
    fig.savefig(out.with_suffix(".png"))
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=100_000, help="environment steps to train for")
    parser.add_argument("--worlds", type=int, default=2, help="worlds stepped at once, each on its own thread")
    parser.add_argument("--seed", type=int, default=0, help="the learner's and the worlds' seed")
    parser.add_argument("--eval-every", type=int, default=10_000, help="validate every this many steps")
    parser.add_argument("--path-cost", type=float, default=5.0, help="λ: reward less λ coverage points per metre moved")
    parser.add_argument("--n-steps", type=int, default=256, help="PPO's rollout per world")
    parser.add_argument("--max-minutes", type=float, default=55.0, help="wall-time budget: training stops there")
    parser.add_argument("--out", type=Path, default=Path("python/examples/policies/ppo_nodes"), help="path without suffix")
    parser.add_argument("--replot", action="store_true", help="only redraw the learning curve from --out's card")
    args = parser.parse_args()
    if args.replot:
        card = json.loads(args.out.with_suffix(".json").read_text())
        title = f"PPO on the node scenes, learning preset ({card['timesteps']} steps, {card['wall_s'] / 60:.0f} min)"
        plot(card["train_episodes"], card["validation"], args.out, title, card["env"].get("path_cost_per_m", 0.0))
        return
    torch.set_num_threads(1)  # the worlds take the cores; the network is small
    settings = dict(ENV_SETTINGS, path_cost_per_m=args.path_cost)
    env = SB3VecEnv(args.worlds, experiment_seeds=TRAIN_SEEDS, **settings)
    env.seed(args.seed)
    model = PPO(
        "MultiInputPolicy",
        env,
        n_steps=args.n_steps,
        batch_size=128,
        n_epochs=10,
        learning_rate=3e-4,
        gamma=0.95,
        ent_coef=0.0,
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    curve = Curve(args.eval_every, settings, args.max_minutes * 60.0)
    started = time.perf_counter()
    model.learn(total_timesteps=args.timesteps, callback=curve, progress_bar=True)
    wall_s = time.perf_counter() - started
    v = validate(model, settings)
    v.update(steps=model.num_timesteps, wall_s=wall_s)
    curve.validation.append(v)
    env.close()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    model.save(args.out.with_suffix(".zip"))
    card = {
        "command": "python python/examples/train_ppo.py " + " ".join(sys.argv[1:]),
        "timesteps": model.num_timesteps,
        "wall_s": round(wall_s, 1),
        "steps_per_s": round(model.num_timesteps / wall_s, 1),
        "worlds": args.worlds,
        "seed": args.seed,
        "train_experiment_seeds": list(TRAIN_SEEDS),
        "validation_seed": VALIDATION_SEED,
        "env": {k: list(v) if isinstance(v, tuple) else v for k, v in settings.items()},
        "ppo": {"n_steps": args.n_steps, "batch_size": 128, "n_epochs": 10, "learning_rate": 3e-4, "gamma": 0.95},
        "host": f"{cpu_name()}, {os.cpu_count()} cores, Python {platform.python_version()}, torch {torch.__version__}",
        "validation": curve.validation,
        "train_episodes": binned(curve.train),
    }
    args.out.with_suffix(".json").write_text(json.dumps(card, indent=1) + "\n")
    title = f"PPO on the node scenes, learning preset ({model.num_timesteps} steps, {wall_s / 60:.0f} min)"
    plot(card["train_episodes"], curve.validation, args.out, title, args.path_cost)
    print(f"saved {args.out.with_suffix('.zip')} after {model.num_timesteps} steps in {wall_s:.0f} s; validation return {v['return']:.2f}")


if __name__ == "__main__":
    main()
