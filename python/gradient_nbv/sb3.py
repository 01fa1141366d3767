"""Stable-Baselines3's vectorised training on the Rust worlds: :class:`SB3VecEnv`.

Stable-Baselines3 (and its JAX port, SBX) drives environments through its own ``VecEnv``
interface, not Gymnasium's: ``reset()`` returns the observations alone, ``step_async`` /
``step_wait`` return ``(obs, rewards, dones, infos)`` with one info dict per world, and a world
whose episode ends is reset in the same step, its last observation kept in
``infos[i]["terminal_observation"]``. :class:`SB3VecEnv` gives that interface over
:class:`gradient_nbv.envs.TargetedNodeVectorEnv`'s worlds, so every step runs all worlds at
once, each on its own thread inside Rust::

    from stable_baselines3 import PPO
    from gradient_nbv.sb3 import SB3VecEnv

    env = SB3VecEnv(2, fidelity="learning")
    PPO("MultiInputPolicy", env).learn(100_000)

The Dict observation goes straight to SB3's ``MultiInputPolicy`` (its ``CombinedExtractor``
flattens the map's grids and one-hot encodes the discrete fields). Stable-Baselines3 itself is
optional: without it the class keeps the same methods on a plain base (the test suite checks it
that way), and with it the class is a real ``stable_baselines3.common.vec_env.VecEnv``, which
``PPO`` and the other algorithms accept. ``pip install "./python[train]"`` installs it.
"""

from __future__ import annotations

from typing import Any, Dict, List, Optional, Sequence, Union

import numpy as np

from .envs import TargetedNodeVectorEnv

__all__ = ["SB3VecEnv", "HAVE_SB3"]

try:  # pragma: no cover - which branch runs depends on the installed extras
    from stable_baselines3.common.vec_env import VecEnv as _Base

    #: True when Stable-Baselines3 is installed and :class:`SB3VecEnv` is one of its ``VecEnv``\ s.
    HAVE_SB3 = True
except ImportError:  # pragma: no cover
    HAVE_SB3 = False

    class _Base:  # type: ignore[no-redef]
        """The part of SB3's ``VecEnv`` that the adapter relies on, for use without SB3."""

        def __init__(self, num_envs: int, observation_space: Any, action_space: Any):
            self.num_envs = num_envs
            self.observation_space = observation_space
            self.action_space = action_space
            self._seeds: List[Optional[int]] = [None] * num_envs
            self._options: List[Dict[str, Any]] = [{} for _ in range(num_envs)]

        def step(self, actions: np.ndarray):
            self.step_async(actions)
            return self.step_wait()

        def seed(self, seed: Optional[int] = None) -> Sequence[Optional[int]]:
            if seed is None:
                seed = int(np.random.randint(0, 2**32 - 1, dtype=np.uint32))
            self._seeds = [seed + i for i in range(self.num_envs)]
            return self._seeds

        def set_options(self, options: Optional[Union[List[Dict], Dict]] = None) -> None:
            if options is None:
                options = {}
            self._options = list(options) if isinstance(options, list) else [dict(options)] * self.num_envs

        def _reset_seeds(self) -> None:
            self._seeds = [None] * self.num_envs

        def _reset_options(self) -> None:
            self._options = [{} for _ in range(self.num_envs)]


class SB3VecEnv(_Base):
    """``num_envs`` worlds of :class:`~gradient_nbv.envs.TargetedNodeVectorEnv` behind SB3's ``VecEnv``.

    Takes the environment's parameters (``experiment``, ``fidelity``, ``action``, ``step_m``,
    ``reward``, ``path_cost_per_m``, ...). Seeding follows SB3: ``seed(s)`` seeds world i with
    ``s + i`` at the next ``reset()``, as ``TargetedNodeVectorEnv.reset(seed=s)`` does; later
    episodes draw their trials from each world's own generator, so a run is the same bits for
    the same seed. ``dones[i]`` is true on the step that took world i's last view; the
    observation returned for it is already the next episode's first.
    """

    def __init__(self, num_envs: int = 2, **settings: Any):
        self.venv = TargetedNodeVectorEnv(num_envs, **settings)
        super().__init__(num_envs, self.venv.single_observation_space, self.venv.single_action_space)
        self._actions: Optional[np.ndarray] = None

    def reset(self) -> Dict[str, np.ndarray]:
        obs, _ = self.venv.reset(seed=list(self._seeds), options=[o or None for o in self._options])
        # SB3 resets its seeds and options after each reset: the next one is unseeded.
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        actions, self._actions = self._actions, None
        obs, rewards, dones, infos = self.venv._step_same_reset(actions)
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    # The methods SB3 uses to reach into its worlds -------------------------------------------

    def _indices(self, indices: Any) -> List[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def get_attr(self, attr_name: str, indices: Any = None) -> List[Any]:
        if attr_name == "render_mode":
            return [None for _ in self._indices(indices)]
        return [getattr(self.venv._envs[i], attr_name) for i in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        for i in self._indices(indices):
            setattr(self.venv._envs[i], attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any) -> List[Any]:
        return [getattr(self.venv._envs[i], method_name)(*method_args, **method_kwargs) for i in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> List[bool]:
        return [False for _ in self._indices(indices)]

    def get_images(self) -> Sequence[Optional[np.ndarray]]:
        return [None for _ in range(self.num_envs)]
