"""Candidate pools and their feasibility filters (book section 12.III: the candidate list A).

Pools come from a grid within the joint limits (the book's 45 to 135 degrees in 5-degree steps gives
19 values per joint), from uniform random draws within the limits, or from a cell's candidate rows (the
technician's taught poses). Filters, each optional and reported with what it removed:

- joint limits: readings outside the robot's limits;
- self-collision: the URDF's collision geometry (`SelfCollision`);
- hand camera: the fixed board fully in the hand camera's view, with a margin, not too oblique;
- fixed camera: the robot's target in the fixed camera's view.

A verification set can be drawn from the filtered pool at random and set aside, so that it stays
disjoint from whatever the search selects.

Cell planning inputs live under "planning" in cell.json (all optional; SI units, transforms as 4x4
row-major lists; camera intrinsics from "K" with "image_size_px", or "fov_deg" [horizontal, vertical]
with "image_size_px" (default [1280, 1024]), or else camera.json's "K" and "image_size_px"):

    "planning": {
      "T_world_base": 4x4,        robot base in the world (default: the nominal model's BASE as is)
      "T_tool_measured": 4x4,     measured frame in the nominal tool frame (default identity)
      "self_collision": {"enabled": true, "padding_m": 0.0, "ignore_pairs": [["link1", "link3"]]},
      "hand_camera": {"T_tool_camera": 4x4, "K": 3x3, "image_size_px": [w, h], "margin_px": 20,
                      "max_obliquity_deg": 60, "distance_m": [near, far]},
      "board": {"T_world_board": 4x4, "size_m": [w, h]},
      "fixed_camera": {"T_world_camera": 4x4, "fov_deg": [60, 45], "image_size_px": [w, h], "margin_px": 20,
                       "max_obliquity_deg": 60, "distance_m": [near, far]},
      "target": {"T_tool_target": 4x4, "size_m": [w, h]}
    }

The hand-camera filter needs "hand_camera" and "board"; the fixed-camera one "fixed_camera" (and
"target", default a point at the measured frame's origin).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from calib.models import KinematicModel
from calib.select._collision import SelfCollision, check_pairs, load_collision_urdf
from calib.select._measures import SelectionError
from calib.select._problem import reference_configurations
from calib.select._visibility import (
    FixedCamera,
    HandCamera,
    PinholeCamera,
    ViewLimits,
    check_transform,
    fixed_camera_visibility,
    hand_camera_visibility,
)

if TYPE_CHECKING:
    from calib.cell import Cell

Array = npt.NDArray[np.float64]
FILTERS: tuple[str, ...] = ("limits", "collision", "hand-camera", "fixed-camera")


@dataclass(frozen=True)
class FilterStep:
    """What one feasibility filter did.

    Attributes:
        name: "joint limits", "self-collision", "hand camera" or "fixed camera".
        before: candidates it was given.
        removed: candidates it removed.
        reasons: removed candidates per reason (a candidate may count under several).
        note: how it checked, or why it was skipped.
    """

    name: str
    before: int
    removed: int
    reasons: dict[str, int] = field(default_factory=dict)
    note: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "before": self.before, "removed": self.removed, "kept": self.before - self.removed,
                "reasons": dict(self.reasons), "note": self.note}


@dataclass(frozen=True, eq=False)
class CandidatePool:
    """Candidate configurations.

    Attributes:
        ids: (g,) candidate ids.
        qs: (g, n) joint readings, rad or m.
        source: "grid", "random" or "cell".
        steps: the filters applied so far, in order.
    """

    ids: tuple[str, ...]
    qs: Array
    source: str
    steps: tuple[FilterStep, ...] = ()

    def __post_init__(self) -> None:
        q = np.atleast_2d(np.asarray(self.qs, dtype=np.float64))
        object.__setattr__(self, "qs", q)
        object.__setattr__(self, "ids", tuple(self.ids))
        if len(self.ids) != q.shape[0]:
            raise SelectionError(f"{len(self.ids)} ids for {q.shape[0]} candidate configurations")

    def __len__(self) -> int:
        return len(self.ids)

    def take(self, idx: npt.ArrayLike, step: FilterStep | None = None) -> CandidatePool:
        """The candidates `idx` (indices or mask), with `step` appended to the record."""
        key = np.asarray(idx)
        i = np.arange(len(self))[key if key.dtype == bool else key.astype(np.intp)]  # [] arrives as float64
        steps = self.steps if step is None else (*self.steps, step)
        return CandidatePool(tuple(self.ids[k] for k in i), self.qs[i], self.source, steps)

    def report(self) -> list[dict[str, Any]]:
        return [s.as_dict() for s in self.steps]


def grid_pool(model: KinematicModel, step: float | Sequence[float]) -> CandidatePool:
    """Every combination of readings `step` apart (rad or m, per joint or one for all) within the limits.

    Each joint gets round((upper - lower) / step) + 1 evenly spaced values from its lower to its upper
    limit (exactly `step` apart when it divides the range, as 5 degrees does 45..135 degrees: 19 values).
    """
    from calib.sim import grid_configurations

    steps = np.broadcast_to(np.asarray(step, dtype=np.float64), (model.n_joints,))
    if np.any(steps <= 0):
        raise SelectionError(f"grid steps must be positive, got {step}")
    span = model.joint_limits[:, 1] - model.joint_limits[:, 0]
    counts = np.rint(span / steps).astype(int) + 1
    if np.prod(counts.astype(float)) > 5e6:
        raise SelectionError(f"a grid of {' x '.join(map(str, counts))} configurations is too large; use a coarser "
                             "step or a random pool")
    qs = grid_configurations(model, counts)
    return CandidatePool(tuple(f"g{i:05d}" for i in range(qs.shape[0])), qs, "grid")


def random_pool(model: KinematicModel, n: int, rng: np.random.Generator) -> CandidatePool:
    """n configurations uniform within the joint limits."""
    from calib.models import random_configurations

    if n < 1:
        raise SelectionError(f"a random pool needs at least one configuration, got {n}")
    return CandidatePool(tuple(f"r{i:05d}" for i in range(n)), random_configurations(model, n, rng), "random")


def cell_pool(cell: Cell) -> CandidatePool:
    """The cell's candidate rows (configurations with no measurement yet, or measured candidates)."""
    rows = cell.indices("candidate")
    if rows.size == 0:
        raise SelectionError(f"cell {cell.name!r} has no candidate rows; add candidate configurations (split "
                             "'candidate') or simulate a cell with --candidates")
    return CandidatePool(tuple(cell.ids[i] for i in rows), cell.q[rows], "cell")


def draw_verification(pool: CandidatePool, n: int, rng: np.random.Generator) -> tuple[CandidatePool, CandidatePool]:
    """(search pool, verification set): n candidates drawn uniformly and set aside, disjoint by construction."""
    if n < 0 or n >= len(pool):
        raise SelectionError(f"cannot set {n} of {len(pool)} candidates aside for verification: choose fewer")
    pick = np.zeros(len(pool), dtype=bool)
    pick[rng.choice(len(pool), size=n, replace=False)] = True
    return pool.take(~pick), pool.take(pick)


def within_limits(model: KinematicModel, qs: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """(N,) True for readings within every joint's limits."""
    q = np.atleast_2d(np.asarray(qs, dtype=np.float64))
    lim = model.joint_limits
    return np.all((q >= lim[:, 0]) & (q <= lim[:, 1]), axis=1)


@dataclass(frozen=True, eq=False)
class Feasibility:
    """The feasibility filters to apply (each None or False when not wanted).

    Attributes:
        limits: drop readings outside the joint limits.
        collision: the self-collision check.
        hand_camera: the hand-camera visibility check.
        fixed_camera: the fixed-camera visibility check.
        skipped: filters asked for but not possible, each with the reason.
    """

    limits: bool = True
    collision: SelfCollision | None = None
    hand_camera: HandCamera | None = None
    fixed_camera: FixedCamera | None = None
    skipped: dict[str, str] = field(default_factory=dict)


def apply_filters(pool: CandidatePool, model: KinematicModel, params: npt.ArrayLike,
                  feasibility: Feasibility) -> CandidatePool:
    """The candidates that pass every filter, with a `FilterStep` per filter.

    Args:
        pool: the candidates.
        model: the nominal model (its FK, with `params`, gives the measured frame in the world).
        params: (P,) the parameters the planning uses (BASE/TOOL as given).
        feasibility: which filters to apply.

    Raises:
        SelectionError: every candidate was removed (naming what each filter removed).
    """
    p = np.asarray(params, dtype=np.float64)
    out = pool
    if feasibility.limits:
        ok = within_limits(model, out.qs)
        out = out.take(ok, FilterStep("joint limits", len(ok), int((~ok).sum())))
    if feasibility.collision is not None and len(out):
        hit, per_pair = feasibility.collision.colliding(out.qs)
        skipped = "; ".join(f"{k}: {v}" for k, v in feasibility.collision.skipped.items())
        note = feasibility.collision.method + (f"; not checked: {skipped}" if skipped else "")
        out = out.take(~hit, FilterStep("self-collision", len(hit), int(hit.sum()), per_pair, note))
    for name, check in (("hand camera", feasibility.hand_camera), ("fixed camera", feasibility.fixed_camera)):
        if check is None or not len(out):
            continue
        T = model.fk(p, out.qs)
        masks = hand_camera_visibility(check, T) if isinstance(check, HandCamera) else \
            fixed_camera_visibility(check, T)
        ok = masks.pop("visible")
        reasons = {k: int(v.sum()) for k, v in masks.items() if v.any()}
        out = out.take(ok, FilterStep(name, len(ok), int((~ok).sum()), reasons))
    for name, why in feasibility.skipped.items():
        out = CandidatePool(out.ids, out.qs, out.source, (*out.steps, FilterStep(name, len(out), 0, note=why)))
    if not len(out):
        parts = []
        for s in out.steps:
            if s.removed:
                why = f" ({', '.join(f'{k} {v}' for k, v in s.reasons.items())})" if s.reasons else ""
                parts.append(f"{s.name} removed {s.removed} of {s.before}{why}")
        raise SelectionError(f"the filters removed all {len(pool)} candidates: {'; '.join(parts)}; widen the pool, "
                             "or check the planning placement of the cameras and board in cell.json (or turn a "
                             "filter off with --filters)")
    return out


# --------------------------------------------------------------------------------------------------
# Cell planning inputs.


def _get(spec: Mapping[str, Any], key: str, where: str) -> Any:
    if key not in spec:
        raise SelectionError(f"cell.json {where}: missing {key!r}")
    return spec[key]


def _pair(value: Any, what: str) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in value)
    except (TypeError, ValueError):
        raise SelectionError(f"{what}: expected two numbers, got {value!r}") from None
    return a, b


def _camera(spec: Mapping[str, Any], fallback: Mapping[str, Any] | None, where: str) -> PinholeCamera:
    size = spec.get("image_size_px") or (fallback or {}).get("image_size_px")
    w, h = _pair(size, f"cell.json {where}.image_size_px") if size is not None else (1280.0, 1024.0)
    if "K" in spec:
        return PinholeCamera(np.asarray(spec["K"], dtype=np.float64), int(w), int(h))
    if "fov_deg" in spec:
        return PinholeCamera.from_fov(_pair(spec["fov_deg"], f"cell.json {where}.fov_deg"), int(w), int(h))
    if fallback is not None and "K" in fallback and size is not None:
        return PinholeCamera(np.asarray(fallback["K"], dtype=np.float64), int(w), int(h))
    raise SelectionError(f"cell.json {where}: give the camera's 'K' with 'image_size_px', or 'fov_deg' "
                         "[horizontal, vertical]")


def _limits(spec: Mapping[str, Any], where: str, *, obliquity_default: float | None) -> ViewLimits:
    obl = spec.get("max_obliquity_deg", obliquity_default)
    dist = spec.get("distance_m")
    return ViewLimits(margin_px=float(spec.get("margin_px", 0.0)),
                      max_obliquity_rad=None if obl is None else float(np.radians(float(obl))),
                      distance_m=None if dist is None else _pair(dist, f"cell.json {where}.distance_m"))


@dataclass(frozen=True, eq=False)
class PlanningInputs:
    """The "planning" block of a cell, parsed.

    Attributes:
        T_world_base: (4, 4) or None: the robot base in the world for the planning model.
        T_tool_measured: (4, 4) or None: the measured frame in the nominal tool frame.
        feasibility: the filters the block (and the robot file) make possible.
    """

    T_world_base: Array | None
    T_tool_measured: Array | None
    feasibility: Feasibility


def planning_inputs(cell: Cell, model: KinematicModel, *, filters: Sequence[str] | str = "auto") -> PlanningInputs:
    """Parse cell.json "planning" and choose the filters.

    Args:
        cell: the cell.
        model: the planning model (its joints are the configurations' joints).
        filters: "auto" (every filter the cell has inputs for), "none", or names from FILTERS.
    """
    spec = cell.config.get("planning") or {}
    if not isinstance(spec, dict):
        raise SelectionError("cell.json planning: expected an object")
    wanted = set(FILTERS) if filters == "auto" else set() if filters == "none" else \
        {f.strip() for f in ([filters] if isinstance(filters, str) else filters) for f in f.split(",") if f.strip()}
    unknown = wanted - set(FILTERS)
    if unknown:
        raise SelectionError(f"unknown filters {sorted(unknown)}; choose from {', '.join(FILTERS)}, auto or none")
    explicit = filters != "auto"
    skipped: dict[str, str] = {}
    T_base = check_transform(spec["T_world_base"], "cell.json planning.T_world_base") if "T_world_base" in spec \
        else None
    T_tool = check_transform(spec["T_tool_measured"], "cell.json planning.T_tool_measured") \
        if "T_tool_measured" in spec else None

    collision = None
    sc_spec = spec.get("self_collision") or {}
    if "collision" in wanted and sc_spec.get("enabled", True):
        if "urdf" in cell.robot and cell.robot_text is not None:
            urdf = load_collision_urdf(cell.robot_text, str(cell.robot["urdf"]))
            mesh_dir = None if cell.path is None else Path(cell.path) / Path(str(cell.robot["urdf"])).parent
            collision = SelfCollision.from_urdf(
                urdf, model.joint_names, mesh_dir=mesh_dir, padding_m=float(sc_spec.get("padding_m", 0.0)),
                ignore_pairs=check_pairs(sc_spec.get("ignore_pairs"), "cell.json planning.self_collision.ignore_pairs"),
                reference_qs=reference_configurations(model))
            if collision is None:
                skipped["self-collision"] = "the URDF has no collision geometry"
        else:
            skipped["self-collision"] = "the robot is a kinematic table (model.json) without collision geometry"
    hand = None
    if "hand-camera" in wanted and "hand_camera" in spec:
        hc, board = spec["hand_camera"], spec.get("board")
        if not isinstance(board, dict):
            raise SelectionError("cell.json planning: a hand camera needs a 'board' with 'T_world_board' and 'size_m'")
        hand = HandCamera(
            check_transform(_get(hc, "T_tool_camera", "planning.hand_camera"), "cell.json planning.hand_camera"
                            ".T_tool_camera"),
            _camera(hc, cell.camera, "planning.hand_camera"),
            check_transform(_get(board, "T_world_board", "planning.board"), "cell.json planning.board.T_world_board"),
            _pair(_get(board, "size_m", "planning.board"), "cell.json planning.board.size_m"),
            _limits(hc, "planning.hand_camera", obliquity_default=60.0))
    elif "hand-camera" in wanted and explicit:
        skipped["hand camera"] = "cell.json has no planning.hand_camera"
    fixed = None
    if "fixed-camera" in wanted and "fixed_camera" in spec:
        fc, target = spec["fixed_camera"], spec.get("target") or {}
        size = _pair(target.get("size_m", (0.0, 0.0)), "cell.json planning.target.size_m")
        fixed = FixedCamera(
            check_transform(_get(fc, "T_world_camera", "planning.fixed_camera"),
                            "cell.json planning.fixed_camera.T_world_camera"),
            _camera(fc, cell.camera, "planning.fixed_camera"),
            check_transform(target.get("T_tool_target", np.eye(4)), "cell.json planning.target.T_tool_target"),
            size, _limits(fc, "planning.fixed_camera", obliquity_default=60.0 if size != (0.0, 0.0) else None))
    elif "fixed-camera" in wanted and explicit:
        skipped["fixed camera"] = "cell.json has no planning.fixed_camera"
    return PlanningInputs(T_base, T_tool, Feasibility("limits" in wanted, collision, hand, fixed, skipped))
