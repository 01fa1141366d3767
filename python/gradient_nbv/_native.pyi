"""Type stubs of the native module (``gradient_nbv._native``); use the package's typed API instead."""

from os import PathLike
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple, Union, final

import numpy as np

__all__ = [
    "default_config",
    "check_config",
    "load_config",
    "experiment_config",
    "experiment_trials",
    "run_trial",
    "apply_fidelity",
    "step_all",
    "run_experiment",
    "run_external_experiment",
    "project_viewpoint",
    "Session",
    "FIDELITIES",
    "OBJECTIVES",
    "__version__",
]

__version__: str
#: The fidelities' names (``nbv_sim::config::Fidelity``), in declaration order.
FIDELITIES: List[str]
#: The gain measures' names (``nbv_core::utility::GainMeasure``), in declaration order.
OBJECTIVES: List[str]

_Path = Union[str, PathLike]
_Vec3 = Sequence[float]

def default_config() -> Dict[str, Any]:
    """The embedded default trial's configuration, as a dict."""

def check_config(config: Mapping[str, Any]) -> Dict[str, Any]:
    """Checks a configuration and gives it back in full; ``ValueError`` names the bad field."""

def load_config(path: _Path) -> Dict[str, Any]:
    """Reads a configuration file as ``nbv run --config`` does, as a dict."""

def experiment_config(
    experiment: str, trial: int, seed: int = 0, quick: bool = False, target_radius_m: Optional[float] = None, plants: Optional[_Path] = None
) -> Dict[str, Any]:
    """An experiment trial's configuration, as a dict."""

def experiment_trials(experiment: str, quick: bool = False, plants: Optional[_Path] = None) -> int:
    """The number of trials of an experiment (per planner)."""

def run_trial(
    config: Mapping[str, Any], record: Optional[_Path] = None, connect: Optional[str] = None, log_images: bool = False
) -> Dict[str, Any]:
    """Runs one trial as ``nbv run`` does; its result as a dict."""

def run_experiment(
    experiment: str,
    planners: List[str],
    planner_params: Optional[Mapping[str, Any]] = None,
    quick: bool = False,
    seed: int = 0,
    shard: Optional[Tuple[int, int]] = None,
    jobs: int = 1,
    out: Optional[_Path] = None,
    target_radius_m: Optional[float] = None,
    plants: Optional[_Path] = None,
    fidelity: str = "paper",
) -> str:
    """Runs an experiment's trials for built-in planners; the results file's path."""

def run_external_experiment(
    experiment: str,
    plan: Callable[["Session", Dict[str, Any]], Any],
    label: str,
    objective: str = "ray_sum",
    map_margin: int = 0,
    quick: bool = False,
    seed: int = 0,
    shard: Optional[Tuple[int, int]] = None,
    jobs: int = 1,
    out: Optional[_Path] = None,
    target_radius_m: Optional[float] = None,
    plants: Optional[_Path] = None,
    fidelity: str = "paper",
) -> str:
    """Runs an experiment's trials with a Python planner; the results file's path."""

@final
class Session:
    """A stepwise trial waiting at each planned view for its owner's answer."""

    def __new__(
        cls,
        config: Mapping[str, Any],
        label: str = "python",
        objective: str = "ray_sum",
        map_margin: int = 0,
        record: Optional[_Path] = None,
        connect: Optional[str] = None,
        log_images: bool = False,
        images: bool = False,
        score_views: bool = True,
    ) -> "Session": ...
    @property
    def done(self) -> bool:
        """True once the trial is over."""
    def snapshot(self) -> Optional[Dict[str, Any]]:
        """The view waiting for a plan (dicts of its records and tracks, numpy arrays of its map); ``None`` once over."""
    def result(self) -> Optional[Dict[str, Any]]:
        """The trial's result as a dict once it is over."""
    def utility(
        self, camera_m: _Vec3, target_m: _Vec3, objective: str = "ray_sum", gradient: bool = True, prior_margin_m: float = 0.0
    ) -> Dict[str, Any]:
        """The utility at a viewpoint on the current map, as a dict (counted)."""
    def reachable(self, camera_m: _Vec3, target_m: _Vec3) -> Optional[str]:
        """``None`` when the camera can move there now, else the refusal's reason (counted)."""
    def propose(self, answer: Union[None, str, Tuple[_Vec3, _Vec3]]) -> None:
        """Answers the planned view and runs to the next one."""
    def stop(self) -> None:
        """Ends the trial now, keeping its views."""
    def last_view(self) -> Optional[Dict[str, Any]]:
        """The trial's last view, as ``snapshot`` gives views, once it is taken."""

def project_viewpoint(
    camera_min_m: _Vec3, camera_max_m: _Vec3, roi_centre_m: _Vec3, roi_edge_m: float, camera_m: _Vec3, target_m: _Vec3
) -> Tuple[Tuple[float, float, float], Tuple[float, float, float]]:
    """A viewpoint projected onto view constraints as the built-in planners project: (p_c, p_t)."""

def apply_fidelity(config: Mapping[str, Any], fidelity: str) -> Dict[str, Any]:
    """A configuration at the ``"paper"`` or ``"learning"`` fidelity."""

def step_all(sessions: List[Session], answers: List[Any]) -> None:
    """Answers every session's planned view and runs them to their next views at the same time."""
