"""Gymnasium environments for targeted view planning on the node and occlusion experiments' scenes.

``gymnasium.make("gradient_nbv/TargetedNode-v0")`` (the node experiment's plants, targets and
rotations) and ``gymnasium.make("gradient_nbv/Occlusion-v0")`` (a target behind a box) run a
stepwise :class:`gradient_nbv.Trial` per episode: the same Bevy app and systems as ``nbv run``.
:class:`TargetedNodeVectorEnv` steps N worlds at once, each on its own thread inside Rust.
Every observation, action and info field is described in docs/gymnasium.md.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import FIDELITIES, OBJECTIVES, State, Trial, Viewpoint, _native, experiment_config, experiment_trials

__all__ = ["TargetedNodeEnv", "TargetedNodeVectorEnv", "ACTION_MODES", "REWARDS", "EPISODE_ORDERS"]

#: How an action names the next viewpoint.
ACTION_MODES: Tuple[str, ...] = ("step", "absolute", "viewpoint")
#: What a step's reward is the gain of.
REWARDS: Tuple[str, ...] = ("coverage", "f1", "target_found")
#: How reset picks an episode's trial.
EPISODE_ORDERS: Tuple[str, ...] = ("random", "sequential")

_RESET_OPTIONS = ("trial", "experiment_seed")
#: Bound of every position in the observations and the viewpoint action, metres (the scenes
#: lie within 2 m of the arm's base).
WORLD_M = 10.0


class _World:
    """One world's episode: its trial, the settings that shape its observations, and its counters."""

    def __init__(
        self,
        experiment: str,
        *,
        quick: bool,
        episodes: str,
        experiment_seed: int,
        experiment_seeds: Tuple[int, int],
        fidelity: str,
        action: str,
        step_m: Tuple[float, float],
        reward: str,
        path_cost_per_m: float,
        map_voxels: int,
        images: bool,
        views: Optional[int],
        name: str,
        objective: str,
        record_dir: Optional[str],
        score_views: Optional[bool],
    ):
        if experiment not in ("nodes", "occlusion"):
            raise ValueError(f"experiment: unknown experiment {experiment!r} (expected 'nodes' or 'occlusion')")
        for what, value, allowed in (
            ("episodes", episodes, EPISODE_ORDERS),
            ("fidelity", fidelity, FIDELITIES),
            ("action", action, ACTION_MODES),
            ("reward", reward, REWARDS),
            ("objective", objective, OBJECTIVES),
        ):
            if value not in allowed:
                raise ValueError(f"{what}: unknown value {value!r} (expected one of {', '.join(allowed)})")
        if len(step_m) != 2 or not all(isinstance(x, (int, float)) and math.isfinite(x) and x > 0 for x in step_m):
            raise ValueError(f"step_m: expected two positive step sizes (camera, target) in metres, got {step_m!r}")
        if not isinstance(path_cost_per_m, (int, float)) or not math.isfinite(path_cost_per_m) or path_cost_per_m < 0:
            raise ValueError(f"path_cost_per_m: expected a finite number ≥ 0 (reward units per metre), got {path_cost_per_m!r}")
        if score_views is not None and not isinstance(score_views, bool):
            raise TypeError(f"score_views: expected True, False or None, got {score_views!r}")
        lo_hi = tuple(experiment_seeds)
        if len(lo_hi) != 2 or not all(isinstance(x, (int, np.integer)) for x in lo_hi) or not 0 <= lo_hi[0] < lo_hi[1] <= 1 << 20:
            raise ValueError(f"experiment_seeds: expected (lo, hi) with 0 ≤ lo < hi ≤ 2**20, got {experiment_seeds!r}")
        self.experiment_seeds = (int(lo_hi[0]), int(lo_hi[1]))
        if views is not None and (not isinstance(views, int) or views < 1):
            raise ValueError(f"views: expected a whole number ≥ 1, got {views!r}")
        self.experiment, self.quick, self.episodes = experiment, quick, episodes
        self.experiment_seed, self.fidelity, self.action = experiment_seed, fidelity, action
        self.step_m, self.reward, self.images, self.views = (float(step_m[0]), float(step_m[1])), reward, images, views
        self.name, self.objective, self.record_dir = name, objective, record_dir
        self.path_cost_per_m = float(path_cost_per_m)
        # Each view's recorded utility (info["utility"]) costs a utility evaluation that no
        # observation or reward reads: kept at the paper's fidelity, skipped at the learning
        # preset unless asked for.
        self.score_views = (fidelity == "paper") if score_views is None else score_views
        self.trials = experiment_trials(experiment, quick=quick)
        self.trial: Optional[Trial] = None
        self.episode = 0
        self.next_trial = 0
        # The observation's shapes come from a trial's configuration (the ROI's voxels, the image).
        probe = experiment_config(experiment, 0, seed=experiment_seed, quick=quick)
        probe = _native.apply_fidelity(probe, fidelity)
        roi_voxels = round(probe["roi_edge_m"] / probe["grid_resolution_m"])
        if not isinstance(map_voxels, int) or map_voxels < 1 or roi_voxels % map_voxels != 0:
            raise ValueError(
                f"map_voxels: must divide the ROI's {roi_voxels} voxels at fidelity {fidelity!r}, got {map_voxels!r}"
            )
        self.map_voxels, self.pool = map_voxels, roi_voxels // map_voxels
        self.image_shape = (probe["camera"]["height"], probe["camera"]["width"])
        self.max_views = views if views is not None else probe["views"]

    # Spaces -----------------------------------------------------------------------------------

    def observation_space(self) -> spaces.Dict:
        d = self.map_voxels
        grid = (d, d, d)
        fields: Dict[str, spaces.Space] = {
            "viewpoint": spaces.Box(-WORLD_M, WORLD_M, (6,), np.float64),
            "position": spaces.Box(-1.0, 1.0, (6,), np.float64),
            "view": spaces.Discrete(self.max_views + 1),
            "occupancy": spaces.Box(0.0, 1.0, grid, np.float32),
            "semantic": spaces.Box(0.0, 1.0, grid, np.float32),
            "observed": spaces.Box(0.0, 1.0, grid, np.float32),
            "target_known": spaces.Discrete(2),
            "target_m": spaces.Box(-WORLD_M, WORLD_M, (3,), np.float64),
        }
        if self.images:
            h, w = self.image_shape
            fields["rgb"] = spaces.Box(0, 255, (h, w, 3), np.uint8)
            fields["depth_m"] = spaces.Box(-1.0, np.inf, (h, w), np.float32)
            fields["nodes"] = spaces.Box(0, 2, (h, w), np.uint8)
        return spaces.Dict(fields)

    def action_space(self) -> spaces.Box:
        if self.action == "viewpoint":
            return spaces.Box(-WORLD_M, WORLD_M, (6,), np.float64)
        return spaces.Box(-1.0, 1.0, (6,), np.float64)

    # Episodes ---------------------------------------------------------------------------------

    def start(self, rng: np.random.Generator, options: Optional[Dict[str, Any]]) -> State:
        options = dict(options or {})
        unknown = sorted(set(options) - set(_RESET_OPTIONS))
        if unknown:
            raise ValueError(f"options: unknown option {unknown[0]!r} (expected {', '.join(_RESET_OPTIONS)})")
        if "trial" in options:
            trial = options["trial"]
            if not isinstance(trial, (int, np.integer)) or not 0 <= trial < self.trials:
                raise ValueError(f"options['trial']: expected a trial in 0..{self.trials}, got {trial!r}")
        elif self.episodes == "sequential":
            trial = self.next_trial % self.trials
            self.next_trial += 1
        else:
            trial = int(rng.integers(self.trials))
        if "experiment_seed" in options:
            seed = options["experiment_seed"]
        elif self.episodes == "sequential":
            seed = self.experiment_seed
        else:
            seed = int(rng.integers(*self.experiment_seeds))
        self.close()
        fields: Dict[str, Any] = {} if self.views is None else {"views": self.views}
        record = None
        if self.record_dir is not None:
            os.makedirs(self.record_dir, exist_ok=True)
            record = os.path.join(self.record_dir, f"episode-{self.episode:05}.rrd")
        self.trial = Trial(
            experiment=self.experiment,
            trial=int(trial),
            experiment_seed=int(seed),
            quick=self.quick,
            name=self.name,
            objective=self.objective,
            fidelity=self.fidelity,
            images=self.images,
            record=record,
            score_views=self.score_views,
            **fields,
        )
        self.episode += 1
        self.trial_index, self.trial_seed = int(trial), int(seed)
        assert self.trial.state is not None
        return self.trial.state

    def close(self) -> None:
        if self.trial is not None and not self.trial.done:
            self.trial.stop()
        self.trial = None

    # Steps ------------------------------------------------------------------------------------

    def proposal(self, action: Any, state: Optional[State] = None) -> Tuple[Tuple[float, float, float], Tuple[float, float, float]]:
        """The viewpoint an action names in `state` (default: the episode's; checked: shape, dtype, finiteness)."""
        a = np.asarray(action)
        if a.dtype == object or not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
            raise TypeError(f"action: expected real numbers, got dtype {a.dtype}")
        if a.shape != (6,):
            raise ValueError(f"action: expected shape (6,), got {a.shape}")
        a = a.astype(np.float64)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action: must be finite, got {a.tolist()}")
        state = self.state() if state is None else state
        c = state.constraints
        if self.action == "viewpoint":
            return tuple(a[:3]), tuple(a[3:])  # type: ignore[return-value]
        a = np.clip(a, -1.0, 1.0)
        if self.action == "step":
            xi = state.viewpoint.as_array()
            scale = np.array([self.step_m[0]] * 3 + [self.step_m[1]] * 3)
            v = c.project(Viewpoint.from_array(xi + a * scale))
        else:
            lo, hi = np.array(c.camera_min_m), np.array(c.camera_max_m)
            camera = lo + (a[:3] + 1.0) / 2.0 * (hi - lo)
            target = np.array(c.roi_centre_m) + a[3:] * (c.roi_edge_m / 2.0)
            v = c.project(Viewpoint(tuple(camera), tuple(target)))  # type: ignore[arg-type]
        return v.camera_m, v.target_m

    def state(self) -> State:
        if self.trial is None or self.trial.state is None:
            raise gym.error.ResetNeeded("the episode is over: call reset() before step()")
        return self.trial.state

    def metrics(self) -> List[Any]:
        assert self.trial is not None
        if self.trial.state is not None:
            return self.trial.state.metrics
        assert self.trial.result is not None
        return self.trial.result.views

    def observe(self) -> Dict[str, Any]:
        """The observation of the view just taken (the last view's when the episode is over)."""
        assert self.trial is not None
        state = self.trial.state if self.trial.state is not None else self.trial.final_state
        assert state is not None, "a stopped trial has no last view to observe"
        return self.observation_of(state, self.metrics()[-1])

    def observation_of(self, state: State, last: Any) -> Dict[str, Any]:
        """The observation of a state whose last view's metrics are `last`."""
        c = state.constraints
        xi = np.array(last.camera_m + last.target_m, dtype=np.float64)
        lo = np.array(c.camera_min_m + tuple(x - c.roi_edge_m / 2.0 for x in c.roi_centre_m))
        hi = np.array(c.camera_max_m + tuple(x + c.roi_edge_m / 2.0 for x in c.roi_centre_m))
        span = np.where(hi > lo, hi - lo, 1.0)
        position = np.clip(2.0 * (xi - lo) / span - 1.0, -1.0, 1.0)
        m = state.map
        track = state.target_track
        obs: Dict[str, Any] = {
            "viewpoint": xi,
            "position": position,
            "view": int(last.view),
            "occupancy": self._pool(m.occupancy),
            "semantic": self._pool(m.semantic),
            "observed": self._pool(m.observed.astype(np.float32)),
            "target_known": int(track is not None),
            "target_m": np.zeros(3) if track is None else np.array(track.mean_m, dtype=np.float64),
        }
        if self.images:
            im = state.images
            assert im is not None
            depth = np.where(np.isnan(im["depth_m"]), np.float32(-1.0), im["depth_m"]).astype(np.float32)
            obs.update(rgb=im["rgb"].copy(), depth_m=depth, nodes=im["nodes"].copy())
        return obs

    def _pool(self, a: np.ndarray) -> np.ndarray:
        p, d = self.pool, self.map_voxels
        if p == 1:
            return np.array(a, dtype=np.float32, copy=True)
        return a.reshape(d, p, d, p, d, p).mean(axis=(1, 3, 5), dtype=np.float64).astype(np.float32)

    def outcome(self, before: Any) -> Tuple[float, bool, Dict[str, Any]]:
        """The reward, termination and info of the view just taken; `before` is the last view's metrics."""
        assert self.trial is not None
        now = self.metrics()[-1]
        if self.reward == "coverage":
            reward = now.roi_coverage - before.roi_coverage
        elif self.reward == "f1":
            reward = now.f1 - before.f1
        else:
            reward = float(now.target_detected and not before.target_detected)
        if self.path_cost_per_m:
            reward -= self.path_cost_per_m * (now.trajectory_m - before.trajectory_m)
        return float(reward), self.trial.done, self.info(now)

    def info(self, now: Any) -> Dict[str, Any]:
        assert self.trial is not None
        info = asdict(now)
        info.update(
            trial=self.trial_index,
            experiment_seed=self.trial_seed,
            refused=self.trial.last_refusal,
        )
        return info


class TargetedNodeEnv(gym.Env):
    """Targeted view planning on the node experiment's plants (or the occlusion experiment's box).

    Each episode is one experiment trial: ``reset`` draws the trial (plant, target node and
    rotation) and an experiment seed (the start's offsets) from its generator, or walks through
    the trials in order (``episodes="sequential"``, the experiment's own seed), or takes them from
    ``options={"trial": ..., "experiment_seed": ...}``. View 0 is the predefined view; each step
    takes one view; the episode ends after the trial's last view.

    Parameters: ``experiment`` (``"nodes"`` or ``"occlusion"``), ``quick`` (the quick subset's
    trials), ``episodes``, ``experiment_seed`` (the sequential episodes'), ``experiment_seeds``
    (``(lo, hi)``: the range random episodes draw their experiment seed from, so that training
    can leave out the seeds a policy is evaluated on), ``fidelity`` (``"paper"`` or ``"learning"``),
    ``action`` (``"step"``, ``"absolute"`` or ``"viewpoint"``), ``step_m`` (the step mode's largest
    move of p_c and of p_t, metres), ``reward`` (``"coverage"``, ``"f1"`` or ``"target_found"``),
    ``path_cost_per_m`` (λ: each step's reward less λ × the metres the camera moved),
    ``map_voxels`` (the map observation's edge in voxels), ``images`` (add the RGB, depth and node
    images), ``views`` (views per episode, default the experiment's), ``name``, ``objective`` (the
    measure views' recorded utility is scored in), ``record_dir`` (a Rerun recording per episode)
    ``score_views`` (score each view's utility into ``info["utility"]``; default: at the paper's
    fidelity only, since nothing else reads it) and ``render_mode`` (``"rgb_array"``: the
    camera's image).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(
        self,
        experiment: str = "nodes",
        *,
        quick: bool = False,
        episodes: str = "random",
        experiment_seed: int = 0,
        experiment_seeds: Sequence[int] = (0, 1 << 20),
        fidelity: str = "paper",
        action: str = "step",
        step_m: Sequence[float] = (0.05, 0.03),
        reward: str = "coverage",
        path_cost_per_m: float = 0.0,
        map_voxels: int = 15,
        images: bool = False,
        views: Optional[int] = None,
        name: str = "gym",
        objective: str = "ray_sum",
        record_dir: Optional[str] = None,
        score_views: Optional[bool] = None,
        render_mode: Optional[str] = None,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: unknown mode {render_mode!r} (expected None or 'rgb_array')")
        self.render_mode = render_mode
        self._world = _World(
            experiment,
            quick=quick,
            episodes=episodes,
            experiment_seed=experiment_seed,
            experiment_seeds=tuple(experiment_seeds),  # type: ignore[arg-type]
            fidelity=fidelity,
            action=action,
            step_m=tuple(step_m),  # type: ignore[arg-type]
            reward=reward,
            path_cost_per_m=path_cost_per_m,
            map_voxels=map_voxels,
            images=images or render_mode == "rgb_array",
            views=views,
            name=name,
            objective=objective,
            record_dir=record_dir,
            score_views=score_views,
        )
        self._images_in_obs = images
        space = self._world.observation_space()
        if not images:
            space = spaces.Dict({k: v for k, v in space.spaces.items() if k not in ("rgb", "depth_m", "nodes")})
        self.observation_space = space
        self.action_space = self._world.action_space()
        self._last_rgb: Optional[np.ndarray] = None

    def _obs(self) -> Dict[str, Any]:
        obs = self._world.observe()
        if "rgb" in obs:
            self._last_rgb = obs["rgb"]
            if not self._images_in_obs:
                for k in ("rgb", "depth_m", "nodes"):
                    obs.pop(k)
        return obs

    def reset(self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None):
        super().reset(seed=seed)
        self._world.start(self.np_random, options)
        obs = self._obs()
        return obs, self._world.info(self._world.metrics()[-1])

    def step(self, action: Any):
        world = self._world
        proposal = world.proposal(action)
        before = world.metrics()[-1]
        assert world.trial is not None
        world.trial.step(Viewpoint(*proposal))
        reward, terminated, info = world.outcome(before)
        return self._obs(), reward, terminated, False, info

    def render(self) -> Optional[np.ndarray]:
        """The camera's RGB image of the view just taken (``render_mode="rgb_array"``)."""
        if self.render_mode != "rgb_array":
            return None
        return self._last_rgb

    def utility(self, viewpoint: Any, objective: Optional[str] = None, gradient: bool = True, prior_margin_m: float = 0.0):
        """The exact utility (and gradient) at ``viewpoint`` on the current map; see :meth:`gradient_nbv.Trial.utility`."""
        if self._world.trial is None:
            raise gym.error.ResetNeeded("call reset() first")
        return self._world.trial.utility(viewpoint, objective, gradient, prior_margin_m)

    def proposal(self, action: Any) -> Viewpoint:
        """The viewpoint ``action`` names at the view just taken, without taking it (checked as
        :meth:`step` checks it: shape, dtype, finiteness)."""
        if self._world.trial is None or self._world.trial.state is None:
            raise gym.error.ResetNeeded("call reset() first")
        camera, target = self._world.proposal(action)
        return Viewpoint(tuple(camera), tuple(target))  # type: ignore[arg-type]

    def as_planner(self, policy: Any) -> Any:
        """A planner for :func:`gradient_nbv.run_experiment` that asks ``policy(observation) -> action``.

        The observation and the action mean what they mean in this environment, so a policy's
        evaluation over an experiment's trials gives results lines that ``nbv report`` puts beside
        the built-in planners. (The experiment runs its own trials, with this environment's
        fidelity passed as ``run_experiment(..., fidelity=...)``.)
        """
        world = self._world
        if world.images:
            raise ValueError("as_planner: a policy over images needs the trials run with images; use the environment itself")

        def plan(state: State) -> Viewpoint:
            obs = world.observation_of(state, state.metrics[-1])
            return Viewpoint(*world.proposal(policy(obs), state))

        return plan

    @property
    def trial(self) -> Optional[Trial]:
        """The episode's stepwise trial (its state, result and configuration)."""
        return self._world.trial

    def close(self) -> None:
        self._world.close()


class TargetedNodeVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` worlds stepped at once, each world's trial on its own thread inside Rust.

    Takes the :class:`TargetedNodeEnv` parameters (without ``render_mode``). World i's generator
    is seeded with ``seed + i`` at ``reset(seed=...)``, so world i follows the same episodes as a
    :class:`TargetedNodeEnv` reset with ``seed + i``. A world whose episode ended is reset at its
    next step (Gymnasium's next-step autoreset): that step ignores its action and returns the new
    episode's first observation, reward 0.
    """

    metadata = {"autoreset_mode": gym.vector.AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 2, **settings: Any):
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs: expected a whole number ≥ 1, got {num_envs!r}")
        if "render_mode" in settings:
            raise TypeError("render_mode: the vector environment does not render; use TargetedNodeEnv")
        self._envs = [TargetedNodeEnv(**settings) for _ in range(num_envs)]
        self.num_envs = num_envs
        self.single_observation_space = self._envs[0].observation_space
        self.single_action_space = self._envs[0].action_space
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self._needs_reset = [True] * num_envs
        self._pool: Optional[ThreadPoolExecutor] = None

    def _stack(self, observations: List[Dict[str, Any]]) -> Dict[str, np.ndarray]:
        return {k: np.stack([np.asarray(o[k]) for o in observations]) for k in observations[0]}

    def _infos(self, infos: List[Dict[str, Any]]) -> Dict[str, Any]:
        out: Dict[str, Any] = {}
        for i, info in enumerate(infos):
            out = self._add_info(out, info, i)
        return out

    def reset(
        self,
        *,
        seed: Optional[Union[int, Sequence[Optional[int]]]] = None,
        options: Optional[Union[Dict[str, Any], Sequence[Optional[Dict[str, Any]]]]] = None,
    ):
        """Resets every world: ``seed`` is one seed (world i gets ``seed + i``) or one per world
        (``None`` keeps that world's generator); ``options`` is one dict for all worlds or one per
        world (``None`` for none)."""
        seeds = self._per_world("seed", seed, lambda s, i: None if s is None else s + i)
        per_world = self._per_world("options", options, lambda o, i: o)
        started = self._reset_worlds(list(range(self.num_envs)), seeds, per_world)
        self._needs_reset = [False] * self.num_envs
        return self._stack([started[i][0] for i in range(self.num_envs)]), self._infos([started[i][1] for i in range(self.num_envs)])

    def _reset_worlds(self, indices: List[int], seeds: Optional[List[Any]] = None, options: Optional[List[Any]] = None) -> Dict[int, Any]:
        """Resets the worlds `indices` at once, each on a thread of its own (a reset builds its
        trial's scene and arm and takes view 0 in Rust, without the GIL); returns each one's
        observation and info. Each world draws from its own generator, so the order is free."""
        seeds = seeds if seeds is not None else [None] * self.num_envs
        options = options if options is not None else [None] * self.num_envs
        reset = lambda i: self._envs[i].reset(seed=seeds[i], options=options[i])  # noqa: E731
        if len(indices) < 2:
            return {i: reset(i) for i in indices}
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=self.num_envs, thread_name_prefix="nbv-reset")
        futures = {i: self._pool.submit(reset, i) for i in indices}
        return {i: f.result() for i, f in futures.items()}

    def _per_world(self, what: str, value: Any, spread: Any) -> List[Any]:
        """One value per world: `value` as given for each world (a list or tuple), or `spread(value, i)`."""
        if isinstance(value, (list, tuple)):
            if len(value) != self.num_envs:
                raise ValueError(f"{what}: expected one per world ({self.num_envs}), got {len(value)}")
            return list(value)
        return [spread(value, i) for i in range(self.num_envs)]

    def _move(self, actions: Any) -> Tuple[List[int], Dict[int, Any]]:
        """Steps the worlds whose episode goes on with their actions, all at once; returns them
        and each one's metrics before the step."""
        actions = np.asarray(actions)
        if actions.shape[:1] != (self.num_envs,):
            raise ValueError(f"actions: expected a first axis of {self.num_envs} worlds, got shape {actions.shape}")
        moving = [i for i in range(self.num_envs) if not self._needs_reset[i]]
        proposals = {i: self._envs[i]._world.proposal(actions[i]) for i in moving}
        before = {i: self._envs[i]._world.metrics()[-1] for i in moving}
        trials = [self._envs[i]._world.trial for i in moving]
        _native.step_all([t._native for t in trials], [proposals[i] for i in moving])  # type: ignore[union-attr]
        for i, trial in zip(moving, trials):
            trial._after_step(Viewpoint(*proposals[i]))  # type: ignore[union-attr]
        return moving, before

    def _step_same_reset(self, actions: Any):
        """A step with same-step autoreset (Stable-Baselines3's convention): a world whose
        episode ends is reset at once; its last observation is ``infos[i]["terminal_observation"]``.
        Returns the observations, rewards, dones and one info dict per world."""
        moving, before = self._move(actions)
        assert len(moving) == self.num_envs, "same-step autoreset leaves no world waiting for a reset"
        observations, rewards, dones, infos = [], np.zeros(self.num_envs), np.zeros(self.num_envs, bool), []
        for i, env in enumerate(self._envs):
            reward, done, info = env._world.outcome(before[i])
            obs = env._obs()
            rewards[i], dones[i] = reward, done
            if done:
                info["terminal_observation"] = obs
                info["TimeLimit.truncated"] = False
            observations.append(obs)
            infos.append(info)
        for i, (obs, _) in self._reset_worlds([i for i in range(self.num_envs) if dones[i]]).items():
            observations[i] = obs
        return self._stack(observations), rewards, dones, infos

    def step(self, actions: Any):
        moving, before = self._move(actions)
        started = self._reset_worlds([i for i in range(self.num_envs) if i not in before])
        observations, rewards, terminated, infos = [], np.zeros(self.num_envs), np.zeros(self.num_envs, bool), []
        for i, env in enumerate(self._envs):
            if i in before:
                reward, done, info = env._world.outcome(before[i])
                observations.append(env._obs())
                rewards[i], terminated[i] = reward, done
                infos.append(info)
                self._needs_reset[i] = done
            else:
                obs, info = started[i]
                observations.append(obs)
                infos.append(info)
                self._needs_reset[i] = False
        return self._stack(observations), rewards, terminated, np.zeros(self.num_envs, bool), self._infos(infos)

    def utility(self, index: int, viewpoint: Any, objective: Optional[str] = None, gradient: bool = True):
        """The exact utility at ``viewpoint`` on world ``index``'s current map."""
        return self._envs[index].utility(viewpoint, objective, gradient)

    def close_extras(self, **kwargs: Any) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
        for env in self._envs:
            env.close()


def register() -> None:
    """Registers the environments with Gymnasium (done when ``gradient_nbv`` is imported)."""
    for env_id, experiment in (("gradient_nbv/TargetedNode-v0", "nodes"), ("gradient_nbv/Occlusion-v0", "occlusion")):
        if env_id not in gym.registry:
            gym.register(
                id=env_id,
                entry_point="gradient_nbv.envs:TargetedNodeEnv",
                kwargs={"experiment": experiment},
                vector_entry_point="gradient_nbv.envs:TargetedNodeVectorEnv",
            )
