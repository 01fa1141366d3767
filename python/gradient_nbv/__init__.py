"""gradient_nbv: the gradient-nbv-rs simulator from Python.

Targeted next-best-view planning for tomato-plant nodes: a headless simulation of a robot arm
with an RGB-D camera, the paper's exact utility I_s (and the voxel gain G) with its gradient,
and the paper's experiments, as the ``nbv`` command line runs them.

- :func:`run_trial` runs one trial with a built-in planner, as ``nbv run`` does.
- :class:`Trial` is a stepwise trial whose planner is you: read its :class:`State` after each
  view, evaluate :meth:`Trial.utility` on its map, and hand it the next :class:`Viewpoint`.
- :func:`run_experiment` runs the node or occlusion experiment's trials with a built-in planner
  or a Python callable, writing the results lines that ``nbv report`` reads.

Every call runs the same Bevy app and systems as the command line; results are bit-identical
to it for the same configuration and viewpoints.
"""

from __future__ import annotations

import copy
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from . import _native

__all__ = [
    "Constraints",
    "FIDELITIES",
    "OBJECTIVES",
    "RoiMap",
    "State",
    "Track",
    "Trial",
    "TrialResult",
    "TrialWarning",
    "Utility",
    "ViewMetrics",
    "Viewpoint",
    "config_fields",
    "default_config",
    "experiment_config",
    "experiment_trials",
    "load_config",
    "run_experiment",
    "run_trial",
]

__version__: str = _native.__version__

#: The fidelities a trial can run at: the paper's camera and 2 mm voxels, or the learning
#: preset (a quarter of the image's pixels and 4 mm voxels; see docs/gymnasium.md).
FIDELITIES: Tuple[str, ...] = tuple(_native.FIDELITIES)

#: The gain measures a utility can count: the paper's ray sum I_s, and the voxel gain G (each
#: ROI voxel counted once), with trilinear or chord-length visits.
OBJECTIVES: Tuple[str, ...] = tuple(_native.OBJECTIVES)

Vector3 = Tuple[float, float, float]
ConfigLike = Union[Mapping[str, Any], str, os.PathLike, None]


def _vector3(name: str, value: Any) -> Vector3:
    if isinstance(value, (str, bytes)):
        raise TypeError(f"{name}: expected 3 floats, got {type(value).__name__}")
    arr = np.asarray(value)
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise TypeError(f"{name}: expected 3 real numbers, got dtype {arr.dtype}")
    if arr.shape != (3,):
        raise ValueError(f"{name}: expected shape (3,), got {arr.shape}")
    out = tuple(float(v) for v in arr)
    if not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name}: coordinates must be finite, got {out}")
    return out  # type: ignore[return-value]


@dataclass(frozen=True)
class Viewpoint:
    """A viewpoint ξ = (p_c, p_t): the camera's position and the point it looks at, metres."""

    camera_m: Vector3
    target_m: Vector3

    def __post_init__(self) -> None:
        object.__setattr__(self, "camera_m", _vector3("camera_m", self.camera_m))
        object.__setattr__(self, "target_m", _vector3("target_m", self.target_m))

    def as_array(self) -> np.ndarray:
        """ξ as six float64 numbers (p_c, p_t)."""
        return np.array(self.camera_m + self.target_m, dtype=np.float64)

    @staticmethod
    def from_array(xi: Any) -> "Viewpoint":
        """The viewpoint of six numbers (p_c, p_t)."""
        arr = np.asarray(xi)
        if arr.dtype == object or not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
            raise TypeError(f"xi: expected 6 real numbers, got dtype {arr.dtype}")
        if arr.shape != (6,):
            raise ValueError(f"xi: expected shape (6,), got {arr.shape}")
        return Viewpoint(tuple(arr[:3]), tuple(arr[3:]))  # type: ignore[arg-type]


@dataclass(frozen=True)
class ViewMetrics:
    """One view's metrics, as results lines and ``--metrics`` files record them."""

    view: int
    roi_coverage: float
    f1: float
    precision: float
    recall: float
    utility_calls: int
    trajectory_m: float
    target_detected: bool
    target_sigma_m: Optional[float]
    utility: Optional[float]
    camera_m: Vector3
    target_m: Vector3
    detections: int
    target_visible_fraction: float
    motion_failures: int
    scene_contact_ticks: Optional[int] = None
    scene_parts_touched: Optional[int] = None

    @staticmethod
    def from_dict(d: Mapping[str, Any]) -> "ViewMetrics":
        """Reads a record of a results line."""
        d = dict(d)
        d["camera_m"] = tuple(d["camera_m"])
        d["target_m"] = tuple(d["target_m"])
        return ViewMetrics(**d)


@dataclass(frozen=True)
class Track:
    """A tracked node: the tracker's estimate of one plant node (its class and σ as the tracker decides them)."""

    id: int
    #: ``"fruit"`` or ``"leaf"``: the majority of the detections' votes, ties to the fruit node.
    node_class: str
    mean_m: np.ndarray
    covariance_m2: np.ndarray
    votes: Tuple[int, int]
    updates: int
    #: σ of the position estimate, metres: √(trace Σ / 3), as the tracker computes it (the view
    #: records' ``target_sigma_m``).
    sigma_m: float

    @staticmethod
    def _from_native(d: Mapping[str, Any]) -> "Track":
        return Track(
            d["id"],
            d["class"],
            np.array(d["mean_m"], dtype=np.float64),
            np.array(d["covariance_m2"], dtype=np.float64),
            tuple(d["votes"]),  # type: ignore[arg-type]
            d["updates"],
            d["sigma_m"],
        )


@dataclass(frozen=True)
class Constraints:
    """Where viewpoints may go: p_c inside the camera region V^C, p_t inside the ROI cube."""

    camera_min_m: Vector3
    camera_max_m: Vector3
    roi_centre_m: Vector3
    roi_edge_m: float

    def project(self, viewpoint: Viewpoint) -> Viewpoint:
        """The viewpoint with p_c clamped into V^C and p_t into the ROI (the built-in planners' projection)."""
        viewpoint = _as_viewpoint(viewpoint)
        camera, target = _native.project_viewpoint(
            self.camera_min_m, self.camera_max_m, self.roi_centre_m, self.roi_edge_m, viewpoint.camera_m, viewpoint.target_m
        )
        return Viewpoint(tuple(camera), tuple(target))  # type: ignore[arg-type]


@dataclass(frozen=True)
class RoiMap:
    """The map around the ROI: the voxels of its box (grown by ``map_margin``), indexed ``[x, y, z]``."""

    #: Centre of voxel [0, 0, 0], metres.
    origin_m: Vector3
    #: Voxel edge, metres.
    resolution_m: float
    #: Occupancy probability p_o, float32 (0.5: never observed).
    occupancy: np.ndarray
    #: Semantic probability p_s, float32 (the probability the utility's entropy reads; 1 outside the ROI).
    semantic: np.ndarray
    #: Whether each voxel has been observed, bool.
    observed: np.ndarray
    #: Whether each voxel belongs to the ROI, bool.
    in_roi: np.ndarray


@dataclass(frozen=True)
class Utility:
    """One utility evaluation: I_s (or G) at a viewpoint and, when asked, its exact gradient ∂/∂ξ."""

    #: The objective's value (I_s or G in bits for the sum objective).
    value: float
    #: The gain in bits.
    gain_bits: float
    #: ∂value/∂ξ for ξ = (p_c, p_t), per metre, float64 of shape (6,); ``None`` when not asked.
    gradient: Optional[np.ndarray]
    #: Rays in the evaluation.
    rays: int
    #: Rays actually marched (the others provably add nothing).
    rays_marched: int
    #: Rays inside the image rectangle bounding the ROI's projection.
    roi_rays: int
    #: Samples evaluated.
    samples: int


@dataclass(frozen=True)
class TrialWarning:
    """A problem a trial met, as its result keeps it: its kind, the view it concerns and its text."""

    #: ``"refused"``, ``"detector"``, ``"utility"``, ``"fusion"``, ``"tracker"``,
    #: ``"start_in_collision"``, ``"plugin"``, ``"recording"``, or ``"unclassified"`` (read
    #: from a results file written before warnings had kinds).
    kind: str
    #: The view it concerns, when it concerns one.
    view: Optional[int]
    #: The warning as the command line prints it.
    message: str

    def __str__(self) -> str:
        return self.message

    @staticmethod
    def _from_native(d: Any) -> "TrialWarning":
        if isinstance(d, str):
            return TrialWarning("unclassified", None, d)
        return TrialWarning(d["kind"], d.get("view"), d["message"])


@dataclass(frozen=True)
class TrialResult:
    """A finished (or stopped) trial: its configuration, per-view metrics and warnings."""

    config: Dict[str, Any]
    views: List[ViewMetrics]
    warnings: List[TrialWarning]
    completed: bool
    #: The result as the library gave it (plain dicts and lists), for files that ``nbv`` reads
    #: (``json.dumps`` it).
    raw: Dict[str, Any] = field(repr=False, default_factory=dict)

    @property
    def json(self) -> str:
        """The result as JSON text: the fields and values ``nbv run --metrics`` writes (every float's bits kept), in Python's layout."""
        return json.dumps(self.raw, allow_nan=False)

    @staticmethod
    def _from_native(d: Dict[str, Any]) -> "TrialResult":
        warnings = [TrialWarning._from_native(w) for w in d["warnings"]]
        return TrialResult(d["trial"], [ViewMetrics.from_dict(v) for v in d["views"]], warnings, d["completed"], d)


class State:
    """A stepwise trial after view k: what a planner reads, and the utility and reachability it can ask."""

    def __init__(self, native: Any, snapshot: Mapping[str, Any]):
        self._native = native
        #: The view index k (0: the predefined start view).
        self.index: int = snapshot["index"]
        camera, target = snapshot["viewpoint"]
        #: The view just taken, ξ_k.
        self.viewpoint: Viewpoint = Viewpoint(tuple(camera), tuple(target))  # type: ignore[arg-type]
        #: Metrics of views 0 ..= k.
        self.metrics: List[ViewMetrics] = [ViewMetrics.from_dict(r) for r in snapshot["records"]]
        #: The node tracker's tracks.
        self.tracks: List[Track] = [Track._from_native(t) for t in snapshot["tracks"]]
        target_id = snapshot["target_track"]
        #: The track the planners take for the target (nearest the ROI centre, inside the ROI).
        self.target_track: Optional[Track] = next((t for t in self.tracks if t.id == target_id), None)
        cmin, cmax, centre, edge = snapshot["constraints"]
        #: V^C and the ROI.
        self.constraints: Constraints = Constraints(tuple(cmin), tuple(cmax), tuple(centre), edge)  # type: ignore[arg-type]
        m = snapshot["map"]
        #: The map around the ROI.
        self.map: RoiMap = RoiMap(tuple(m["origin_m"]), m["resolution_m"], m["occupancy"], m["semantic"], m["observed"], m["in_roi"])  # type: ignore[arg-type]
        #: Utility calls so far.
        self.utility_calls: int = snapshot["utility_calls"]
        #: Refused proposals so far.
        self.motion_failures: int = snapshot["motion_failures"]
        images = snapshot.get("images")
        #: The view's images when the trial was asked for them (``images=True``): ``rgb`` uint8
        #: (H, W, 3), ``depth_m`` float32 (H, W; 0 no return, NaN nearer than the minimum range)
        #: and ``nodes`` uint8 (H, W; the detector's masks: 0 none, 1 fruit node, 2 leaf node).
        self.images: Optional[Dict[str, np.ndarray]] = None if images is None else dict(images)

    def __repr__(self) -> str:
        last = self.metrics[-1]
        return f"State(view={self.index}, roi_coverage={last.roi_coverage:.2f}, f1={last.f1:.2f}, tracks={len(self.tracks)})"

    def utility(
        self,
        viewpoint: Viewpoint,
        objective: str = "ray_sum",
        gradient: bool = True,
        prior_margin_m: float = 0.0,
    ) -> Utility:
        """Evaluates the utility at ``viewpoint`` on this view's map (counted in ``utility_calls``).

        ``objective`` is ``"ray_sum"`` (the paper's I_s) or ``"voxel_gain"``/``"voxel_gain_chord"``
        (G); ``gradient=True`` also returns ∂/∂ξ (the value is the same bits either way). The
        request is the built-in planners': the trial's utility settings, this measure and prior margin.
        """
        viewpoint = _as_viewpoint(viewpoint)
        _check_objective(objective)
        if not isinstance(gradient, bool):
            raise TypeError(f"gradient: expected a bool, got {type(gradient).__name__}")
        u = self._native.utility(viewpoint.camera_m, viewpoint.target_m, objective, gradient, float(prior_margin_m))
        grad = np.array(u["gradient"], dtype=np.float64) if gradient else None
        return Utility(u["value"], u["gain_bits"], grad, u["rays"], u["rays_marched"], u["roi_rays"], u["samples"])

    def reachable(self, viewpoint: Viewpoint) -> Optional[str]:
        """``None`` when the camera can move to ``viewpoint`` now, else why not (counted as a motion failure)."""
        viewpoint = _as_viewpoint(viewpoint)
        return self._native.reachable(viewpoint.camera_m, viewpoint.target_m)


def _as_viewpoint(viewpoint: Any) -> Viewpoint:
    if isinstance(viewpoint, Viewpoint):
        return viewpoint
    if isinstance(viewpoint, tuple) and len(viewpoint) == 2:
        return Viewpoint(*viewpoint)
    if isinstance(viewpoint, np.ndarray) or isinstance(viewpoint, (list, tuple)):
        return Viewpoint.from_array(viewpoint)
    raise TypeError(f"expected a Viewpoint, a (camera_m, target_m) pair or 6 numbers, got {type(viewpoint).__name__}")


def _check_objective(objective: str) -> None:
    if objective not in OBJECTIVES:
        raise ValueError(f"objective: unknown gain measure {objective!r} (expected one of {', '.join(OBJECTIVES)})")


def default_config() -> Dict[str, Any]:
    """The embedded default trial's configuration (``cargo run --release``'s), as a dict."""
    return _native.default_config()


def config_fields() -> Tuple[str, ...]:
    """The trial configuration's fields: what :class:`Trial` and :func:`run_trial` take as keyword arguments."""
    return tuple(default_config().keys())


def load_config(path: Union[str, os.PathLike]) -> Dict[str, Any]:
    """Reads a configuration file as ``nbv run --config`` does (a configuration, ``--metrics`` file or results line)."""
    return _native.load_config(os.fspath(path))


def experiment_config(
    experiment: str,
    trial: int,
    *,
    seed: int = 0,
    quick: bool = False,
    target_radius_m: Optional[float] = None,
    plants: Optional[Union[str, os.PathLike]] = None,
) -> Dict[str, Any]:
    """The configuration of trial ``trial`` of the ``"nodes"`` or ``"occlusion"`` experiment (experiment seed ``seed``)."""
    return _native.experiment_config(experiment, trial, seed, quick, target_radius_m, None if plants is None else os.fspath(plants))


def experiment_trials(experiment: str, *, quick: bool = False, plants: Optional[Union[str, os.PathLike]] = None) -> int:
    """How many trials the experiment has per planner."""
    return _native.experiment_trials(experiment, quick, None if plants is None else os.fspath(plants))


def _check_fidelity(fidelity: str) -> None:
    if fidelity not in FIDELITIES:
        raise ValueError(f"fidelity: unknown fidelity {fidelity!r} (expected one of {', '.join(FIDELITIES)})")


def _checked_config(
    config: ConfigLike, fields: Mapping[str, Any], base: Optional[Dict[str, Any]] = None, fidelity: str = "paper"
) -> Dict[str, Any]:
    """The configuration, checked and written out in full: ``config`` (a dict, a JSON text or a file) or the default, with ``fields`` set."""
    if base is not None:
        doc = base
    elif config is None:
        doc = default_config()
    elif isinstance(config, Mapping):
        doc = copy.deepcopy(dict(config))
    elif isinstance(config, (str, os.PathLike)) and not (isinstance(config, str) and config.lstrip().startswith("{")):
        doc = load_config(config)
    elif isinstance(config, str):
        try:
            doc = json.loads(config)
        except json.JSONDecodeError as e:
            raise ValueError(f"config: not JSON: {e}") from None
    else:
        raise TypeError(f"config: expected a dict, a JSON text or a path, got {type(config).__name__}")
    known = config_fields()
    for name, value in fields.items():
        if name not in known:
            raise TypeError(f"unexpected keyword argument {name!r}: not a trial configuration field (fields: {', '.join(known)})")
        doc[name] = value
    _check_fidelity(fidelity)
    checked = _native.check_config(doc)
    return checked if fidelity == "paper" else _native.apply_fidelity(checked, fidelity)


def run_trial(
    config: ConfigLike = None,
    *,
    record: Optional[Union[str, os.PathLike]] = None,
    connect: Optional[str] = None,
    log_images: bool = False,
    fidelity: str = "paper",
    **fields: Any,
) -> TrialResult:
    """Runs one trial to its last view, as ``nbv run`` does, and returns its result.

    ``config`` is a configuration dict, its JSON, or a file ``nbv run --config`` reads (default:
    the embedded default trial); keyword arguments set its top-level fields (``views=3``,
    ``planner="sampling"``). ``record`` writes a Rerun ``.rrd`` file; ``connect`` streams to a
    viewer. ``fidelity="learning"`` runs it at the learning preset's camera and voxels. A
    configuration error raises ``ValueError`` naming the field's path.
    """
    checked = _checked_config(config, fields, fidelity=fidelity)
    return TrialResult._from_native(
        _native.run_trial(checked, None if record is None else os.fspath(record), connect, bool(log_images))
    )


class Trial:
    """A stepwise trial: the same app as ``nbv run`` with you in the planner's seat.

    After each view, :attr:`state` holds the view just taken, its metrics, the tracks and the map;
    :meth:`step` hands the trial the next viewpoint and runs it to the next view. The planners'
    constraints apply: a viewpoint outside V^C, p_t outside the ROI, or one the arm cannot take is
    refused, counted in ``motion_failures``, and the camera stays (see :attr:`last_refusal`).

    The configuration is ``config`` (as :func:`run_trial` takes it) or, with ``experiment`` and
    ``trial``, that experiment trial's (experiment seed ``experiment_seed``); keyword arguments
    set top-level fields. ``name`` is the planner's name in the result, ``objective`` the measure
    each view's recorded utility is scored in, ``map_margin`` the voxels of map around the ROI,
    ``fidelity`` the camera's and map's resolution, ``images=True`` adds each view's images to
    its state, and ``score_views=False`` skips scoring each view's utility into its metrics (its
    ``utility`` is then ``None``; a view costs one utility evaluation less).
    """

    def __init__(
        self,
        config: ConfigLike = None,
        *,
        experiment: Optional[str] = None,
        trial: Optional[int] = None,
        experiment_seed: int = 0,
        quick: bool = False,
        name: str = "python",
        objective: str = "ray_sum",
        map_margin: int = 0,
        record: Optional[Union[str, os.PathLike]] = None,
        connect: Optional[str] = None,
        log_images: bool = False,
        fidelity: str = "paper",
        images: bool = False,
        score_views: bool = True,
        **fields: Any,
    ):
        _check_objective(objective)
        if experiment is not None:
            if config is not None:
                raise TypeError("give either config or experiment and trial, not both")
            if trial is None:
                raise TypeError("experiment needs trial (the trial's index)")
            base = experiment_config(experiment, trial, seed=experiment_seed, quick=quick)
            checked = _checked_config(None, fields, base=base, fidelity=fidelity)
        elif trial is not None:
            raise TypeError("trial needs experiment (\"nodes\" or \"occlusion\")")
        else:
            checked = _checked_config(config, fields, fidelity=fidelity)
        if not isinstance(map_margin, int) or map_margin < 0:
            raise ValueError(f"map_margin: expected a whole number of voxels ≥ 0, got {map_margin!r}")
        self._native = _native.Session(
            checked,
            name,
            objective,
            map_margin,
            None if record is None else os.fspath(record),
            connect,
            bool(log_images),
            bool(images),
            bool(score_views),
        )
        self.objective = objective
        self._state: Optional[State] = None
        self._result: Optional[TrialResult] = None
        #: Why the last proposal was refused (``None`` when it was taken).
        self.last_refusal: Optional[str] = None
        self._refresh()

    def _refresh(self) -> None:
        snapshot = self._native.snapshot()
        self._state = None if snapshot is None else State(self._native, snapshot)
        if snapshot is None and self._result is None:
            self._result = TrialResult._from_native(self._native.result())
            last = self._native.last_view()
            self._final_state = None if last is None else State(self._native, last)

    @property
    def final_state(self) -> Optional[State]:
        """The trial's last view (its final map, tracks and metrics) once it is over, if it ran to
        its last view; nothing is planned from it, so its ``utility`` and ``reachable`` raise."""
        return getattr(self, "_final_state", None)

    @property
    def state(self) -> Optional[State]:
        """The view waiting for a plan; ``None`` once the trial is over."""
        return self._state

    @property
    def done(self) -> bool:
        """True once the last view is taken (or the trial was stopped)."""
        return self._state is None

    @property
    def result(self) -> Optional[TrialResult]:
        """The trial's result once it is over, else ``None``."""
        return self._result

    def _planning(self) -> State:
        if self._state is None:
            raise RuntimeError("the trial is over: no view waits for a plan")
        return self._state

    def utility(self, viewpoint: Viewpoint, objective: Optional[str] = None, gradient: bool = True, prior_margin_m: float = 0.0) -> Utility:
        """Evaluates the utility on the current map; see :meth:`State.utility` (``objective`` defaults to the trial's)."""
        return self._planning().utility(viewpoint, objective or self.objective, gradient, prior_margin_m)

    def reachable(self, viewpoint: Viewpoint) -> Optional[str]:
        """``None`` when the camera can move to ``viewpoint`` now, else why not (counted as a motion failure)."""
        return self._planning().reachable(viewpoint)

    def step(self, viewpoint: Optional[Viewpoint]) -> Optional[State]:
        """Takes ``viewpoint`` as the next view (``None`` keeps the current one) and returns the new state (``None`` at the end)."""
        state = self._planning()
        answer = None if viewpoint is None else _as_viewpoint(viewpoint)
        self._native.propose(None if answer is None else (answer.camera_m, answer.target_m))
        self._after_step(answer)
        return self._state

    def _after_step(self, proposed: Optional[Viewpoint]) -> None:
        """Reads the state the native session reached after proposing `proposed` (None: stay)."""
        self._refresh()
        views = self._state.metrics if self._state is not None else (self._result.views if self._result else [])
        # The carrier reaches a proposal it takes exactly; a refused one leaves the camera where it was.
        reached = None if not views else Viewpoint(views[-1].camera_m, views[-1].target_m)
        refused = proposed is not None and reached is not None and reached != proposed
        self.last_refusal = (
            "refused: the camera stayed (a constraint, the arm's reach or a collision); counted in motion_failures"
            if refused
            else None
        )

    def stop(self) -> TrialResult:
        """Ends the trial now, keeping the views taken so far (its result is marked incomplete)."""
        if self._result is None:
            self._native.stop()
            self._refresh()
        assert self._result is not None
        return self._result

    def __enter__(self) -> "Trial":
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._result is None:
            self.stop()


PlannerFn = Callable[[State], Optional[Viewpoint]]


def _adapter(planner: PlannerFn) -> Callable[[Any, Mapping[str, Any]], Any]:
    """The native experiment runner's callback: builds the :class:`State` and asks ``planner``."""

    def plan(native: Any, snapshot: Mapping[str, Any]) -> Any:
        answer = planner(State(native, snapshot))
        if answer is None:
            return None
        v = _as_viewpoint(answer)
        return (v.camera_m, v.target_m)

    return plan


def run_experiment(
    experiment: str,
    planner: Union[str, Sequence[str], PlannerFn],
    *,
    name: Optional[str] = None,
    quick: bool = False,
    seed: int = 0,
    shard: Optional[Tuple[int, int]] = None,
    jobs: int = 1,
    out: Optional[Union[str, os.PathLike]] = None,
    planner_params: Optional[Mapping[str, Any]] = None,
    objective: str = "ray_sum",
    map_margin: int = 0,
    target_radius_m: Optional[float] = None,
    plants: Optional[Union[str, os.PathLike]] = None,
    fidelity: str = "paper",
) -> Path:
    """Runs the ``"nodes"`` or ``"occlusion"`` experiment, appending one results line per trial; returns the file.

    ``planner`` is a built-in planner's name (or a list of them), run as ``nbv experiment
    --planners`` runs it, or a Python callable ``planner(state) -> Viewpoint | None`` run at every
    planned view of every trial under the name ``name``. Resuming (trials already in ``out`` are
    skipped), ``shard=(K, N)`` and ``jobs`` work as on the command line; ``nbv report`` puts the
    rows side by side. An exception in a callable ends that trial with its traceback in the error
    and keeps every result written; Ctrl-C lets the running trials finish and keeps theirs.
    ``fidelity="learning"`` runs the trials at the learning preset (results default to their own
    file, ``...-learning...jsonl``, since a results line's key does not hold the fidelity).
    """
    _check_fidelity(fidelity)
    out_s = None if out is None else os.fspath(out)
    plants_s = None if plants is None else os.fspath(plants)
    if shard is not None:
        shard = (int(shard[0]), int(shard[1]))
    if callable(planner):
        if name is None:
            raise TypeError("a Python planner needs name: its name in the results and the report")
        if planner_params is not None:
            raise TypeError("planner_params is for built-in planners; a Python planner keeps its own")
        _check_objective(objective)
        path = _native.run_external_experiment(
            experiment, _adapter(planner), name, objective, map_margin, quick, seed, shard, jobs, out_s, target_radius_m, plants_s, fidelity
        )
    else:
        names = [planner] if isinstance(planner, str) else list(planner)
        if name is not None:
            raise TypeError("name is for a Python planner; built-in planners keep theirs")
        params = None if planner_params is None else dict(planner_params)
        path = _native.run_experiment(
            experiment, names, params, quick, seed, shard, jobs, out_s, target_radius_m, plants_s, fidelity
        )
    return Path(path)


try:  # The Gymnasium environments register themselves when Gymnasium is installed.
    import gymnasium as _gymnasium  # noqa: F401
except ImportError:  # pragma: no cover - gymnasium is optional
    pass
else:
    from . import envs as _envs

    _envs.register()
