"""What the wizard computes, as plain functions of a cell and the session's settings (no GUI here).

Each function composes the library (`calib.identify`, `calib.sim`, `calib.models`); the panels call
them from job threads and only format their results. Units are SI throughout; the panels convert to
mm and degrees for display.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from app.planning import chosen_ids
from app.steps import step_ref
from calib import se3
from calib.cell import Cell, joints_outside_limits, tool_points_from_config
from calib.errors import CalibrationError
from calib.identify import (
    cell_model_choice,
    frames_from_points,
    initial_from_poses,
    initial_from_positions,
    noise_from_cell,
    nominal_model,
    observability,
    select_parameters,
    whitened_jacobian,
)
from calib.models import KinematicModel, random_configurations, urdf_from_model, urdf_model_from_model

Array = npt.NDArray[np.float64]

#: Parameters held although the convention keeps them (a numerical dependency) make the model amber;
#: so does a condition number above this (unit column scaling).
COND_AMBER = 1e3
#: The default joint-limit margin, in each joint's own display unit: degrees for a revolute joint, mm for a
#: prismatic one. The planner leaves out configurations closer than this to a limit and the measure step
#: flags them, so that a pose the planner picks is never flagged for being near a limit.
LIMIT_MARGIN = 2.0
#: A measured row whose base/tool-fit residual exceeds this many times the median is flagged.
RESIDUAL_FACTOR = 4.0


# ----------------------------------------------------------------------------------------------
# Step 2: the identifiability check, before anything is measured.


def model_choice(cell: Cell, convention: str) -> dict[str, Any]:
    """What identification will use for `convention` on this cell and why (`ModelChoice.as_dict`).

    Raises:
        CalibrationError: the robot cannot be written in that convention.
    """
    return cell_model_choice(cell, convention).as_dict()


def identifiability_check(cell: Cell, convention: str, subset: str, *, seed: int = 0) -> dict[str, Any]:
    """Rank, spectrum and the named unobservable combinations of a parameter subset (notes 5, step 3).

    Uses every configuration of the cell (candidates included: nothing needs to be measured yet),
    topped up with random configurations to the book's int(bound / 2 + 0.5).

    Raises:
        CalibrationError: the convention cannot represent the robot, or no parameter is observable.
    """
    choice = cell_model_choice(cell, convention)
    model, notes = choice.model, list(choice.warnings)
    bound = model.complete_count()  # the book's 4N - 2P + 6 (section 13.2, Q2)
    needed = int(bound / 2 + 0.5)
    qs = np.asarray(cell.q, dtype=np.float64)
    if len(qs) < needed:
        qs = np.vstack([qs, random_configurations(model, needed - len(qs), np.random.default_rng(seed))])
    # an image of the board gives the full pose of the measured frame once measured (the Measure step)
    kind = "pose" if cell.kind == "image" else cell.kind
    tool_points = tool_points_from_config(cell.config) if kind == "points" else None
    J3 = whitened_jacobian(model, model.nominal, qs, kind, noise_from_cell(cell), points_tool=tool_points)
    J = J3.reshape(-1, model.n_params)
    sel = select_parameters(model, J, subset)
    names = [n for n, f in zip(model.param_names, sel.free, strict=True) if f]
    units = [u for u, f in zip(model.param_units, sel.free, strict=True) if f]
    obs_measures = observability(J[:, sel.free], names, units, scaling="unit")
    rule = model.redundant()
    by_rule = {n: why for n, why in sel.removed.items() if n in rule}
    numerical = {n: why for n, why in sel.removed.items() if n not in rule}
    problems = list(numerical.values()) + list(obs_measures.unobservable)
    if obs_measures.rank < sel.n_free:
        level = "red"
        summary = (f"rank {obs_measures.rank} of {sel.n_free}: the chosen parameters cannot all be identified; "
                   "choose a smaller subset or another convention")
    elif numerical:
        level = "amber"
        summary = (f"{len(numerical)} parameter(s) of the subset cannot be separated from the others and are held "
                   "at their nominal values (listed below); choose another convention (CPC/MCPC/Hayati) if they "
                   "matter")
    elif obs_measures.cond > COND_AMBER:
        level = "amber"
        summary = (f"identifiable but poorly conditioned (cond {obs_measures.cond:.3g}); select well-spread "
                   f"configurations in {step_ref('Plan poses')}")
    else:
        level = "green"
        summary = (f"all {sel.n_free} parameters are identifiable (rank {obs_measures.rank}, "
                   f"cond {obs_measures.cond:.3g})")
    per_row = J3.shape[1]
    return {
        "convention": model.convention, "subset": subset, "n_joints": model.n_joints,
        "n_prismatic": sum(1 for j in model.joints if j.kind == "prismatic"),
        "bound": bound, "configurations": len(qs), "equations_per_row": per_row,
        "min_poses": sel.n_free // per_row + 1,
        "n_parameters": model.n_params, "n_free": sel.n_free, "free": names,
        "rank": obs_measures.rank, "cond": obs_measures.cond, "O1": obs_measures.O1,
        "singular_values": obs_measures.singular_values.tolist(),
        "held_by_rule": by_rule, "held_numerically": numerical, "unobservable": problems,
        "notes": notes, "level": level, "summary": summary, "model_choice": choice.as_dict(),
    }


# ----------------------------------------------------------------------------------------------
# Step 3: the candidate pool.


def limit_margins(cell: Cell, margin: float) -> Array:
    """(n_joints,) the joint-limit margin `margin` (degrees for revolute joints, mm for prismatic ones)
    in the joints' reading units (rad, m)."""
    return np.array([margin * (1e-3 if k == "prismatic" else np.pi / 180.0) for k in cell.resolved_joint_kinds()])


def pool_rows(cell: Cell, pool: str, margin_deg: float) -> npt.NDArray[np.intp]:
    """Row indices of the selection pool: "candidate" rows, or "all" (candidates and calibration rows),
    without the configurations closer than `margin_deg` (mm for prismatic joints) to a joint limit."""
    splits = cell.splits_array
    mask = splits == "candidate"
    if pool == "all":
        mask |= splits == "calibration"
    if margin_deg > 0:
        margin = limit_margins(cell, margin_deg)
        lo, hi = cell.joint_limits[:, 0] + margin, cell.joint_limits[:, 1] - margin
        mask &= np.all((cell.q >= lo) & (cell.q <= hi), axis=1)
    return np.flatnonzero(mask)


# ----------------------------------------------------------------------------------------------
# Step 4: measuring (the digital twin) and per-pose quality flags.


def acquire_from_twin(cell: Cell, ids: list[str], rng: np.random.Generator) -> tuple[Cell, list[str]]:
    """The cell with rows `ids` measured by its digital twin (truth.json) and moved to "calibration".

    Rows already measured keep their measurement. Returns the new cell and the ids measured now.

    Raises:
        CalibrationError: the cell is not simulated, or an id is unknown.
    """
    from calib.cell import tool_points_from_config
    from calib.sim import measure_points_with_truth, measure_with_truth

    if cell.truth is None:
        raise CalibrationError("this cell has no digital twin (truth.json); import the measurements instead")
    if cell.kind not in ("pose", "position", "points"):
        raise CalibrationError(f"the digital twin measures poses, positions or points; this cell measures "
                               f"{cell.kind}s")
    unknown = [i for i in ids if i not in cell.row_of]
    if unknown:
        raise CalibrationError(f"rows {', '.join(unknown[:5])} are not in the cell; run the selection again")
    rows = cell.rows_of(ids)
    todo = rows[~cell.measured[rows]]
    positions = np.array(cell.positions)
    quats = None if cell.quaternions is None else np.array(cell.quaternions)
    points = None if cell.points is None else np.array(cell.points)
    splits = list(cell.splits)
    if len(todo) and quats is not None:
        T = measure_with_truth(cell.truth, cell.q[todo], rng)
        positions[todo] = T[:, :3, 3]
        quats[todo] = se3.quat_from_matrix(T)
    elif len(todo):
        tool = tool_points_from_config(cell.config) if points is not None else np.zeros((1, 3))
        measured = measure_points_with_truth(cell.truth, cell.q[todo], tool, rng)
        positions[todo] = measured[:, 0]
        if points is not None:
            points[todo] = measured
    for r in rows:
        if splits[r] == "candidate":
            splits[r] = "calibration"
    new = cell.replace(positions=positions, quaternions=quats, points=points, splits=tuple(splits))
    return new, [cell.ids[r] for r in todo]


def quality_flags(cell: Cell, ids: list[str], margin: float = LIMIT_MARGIN) -> dict[str, list[str]]:
    """Per-pose flags of the rows `ids`, in words ([] where the pose is fine).

    Flags: a joint outside its limits or closer than `margin` to one (degrees, mm for a prismatic joint:
    the planner's margin, see `pool_rows`); a configuration repeated in the set;
    not measured yet; and, among the measured rows, a residual of the nominal robot placed by a
    closed-form base/tool fit more than 4 times the median (a bumped fixture, a wrong row, a blunder).
    """
    rows = cell.rows_of(ids).tolist()
    flags: dict[str, list[str]] = {cell.ids[r]: [] for r in rows}
    if not rows:
        return flags
    outside = {(rid, joint) for rid, joint, _ in joints_outside_limits(cell)}
    lim = cell.joint_limits
    near = limit_margins(cell, margin)
    for r in rows:
        rid = cell.ids[r]
        for j, name in enumerate(cell.joint_names):
            if (rid, name) in outside:
                flags[rid].append(f"{name} outside its limits")
            elif min(cell.q[r, j] - lim[j, 0], lim[j, 1] - cell.q[r, j]) < near[j]:
                flags[rid].append(f"{name} near its limit")
        if not cell.measured[r]:
            flags[rid].append("not measured yet")
    q = cell.q[rows]
    for a in range(len(rows)):
        for b in range(a + 1, len(rows)):
            if np.max(np.abs(q[a] - q[b])) < 1e-4:
                flags[cell.ids[rows[b]]].append(f"same configuration as {cell.ids[rows[a]]}")
    measured = [r for r in rows if cell.measured[r]]
    frames = measured_frames(cell)
    fit = _fit_base_tool(cell, measured, frames) if len(measured) >= 4 else None
    if fit is not None:
        T_base, T_tool = fit
        pred = T_base @ cell.robot_model().fk(None, cell.q[measured]) @ T_tool
        target = frames[measured, :3, 3] if frames is not None else cell.positions[measured]
        err = np.linalg.norm(pred[:, :3, 3] - target, axis=1)
        median = float(np.median(err))
        for r, e in zip(measured, err, strict=True):
            if median > 0 and e > RESIDUAL_FACTOR * median and e > 1e-3:
                flags[cell.ids[r]].append(f"residual {1e3 * e:.2f} mm is {e / median:.1f}x the median: "
                                          "check this measurement")
    return flags


# ----------------------------------------------------------------------------------------------
# Step 5: which rows identify.


def identification_cell(cell: Cell, selection: dict[str, Any] | None, data: str) -> tuple[Cell, str]:
    """The cell to identify from, and the data set in words.

    data: "selection" (the selected poses, which must be measured), "all" (every measured calibration
    row) or "auto" (the selection when it is fully measured, else all).
    """
    rows = cell.rows_of(chosen_ids(selection)).tolist()
    measured_selection = bool(rows) and all(cell.measured[r] and cell.splits[r] == "calibration" for r in rows)
    if data == "auto":
        data = "selection" if measured_selection else "all"
    if data == "selection":
        if not rows:
            raise CalibrationError(f"there is no selection to identify from; run {step_ref('Plan poses')} or choose "
                                   "'all calibration rows'")
        if not measured_selection:
            raise CalibrationError(f"the selected poses are not all measured yet; run {step_ref('Measure')} first")
        keep = sorted(set(rows) | set(cell.indices("verification").tolist()))
        excluded = int(np.sum(cell.weights[rows] == 0))
        return cell.with_rows(keep), f"the {len(rows) - excluded} selected poses" + _excluded(excluded)
    calibration = (cell.splits_array == "calibration") & cell.measured
    excluded = int(np.sum(calibration & (cell.weights == 0)))
    return cell, f"all {int(np.sum(calibration)) - excluded} measured calibration rows" + _excluded(excluded)


def _excluded(n: int) -> str:
    return f" ({n} more excluded)" if n else ""


# ----------------------------------------------------------------------------------------------
# The scene: measured and predicted poses of every row.


@dataclass(frozen=True)
class ScenePoses:
    """What the 3-D scene draws per row, in the world (measurement) frame.

    Attributes:
        ids, splits: per row.
        q: (N, n) joint readings.
        measured: (N,) True where the row holds a measurement.
        T_meas: (N, 4, 4) measured poses (NaN where not measured; for position cells only the
            translation is meaningful).
        T_pred: (N, 4, 4) predicted poses of the measured frame: the calibrated model when there is a
            result, else the nominal robot placed by a closed-form base/tool fit (identity if impossible).
        error: (N, 6) [d; delta] measured minus predicted (NaN where not measured).
        source: which prediction, in words.
        T_world_model: (4, 4) pose of the cell robot's model frame (its URDF base_link) for drawing the
            nominal robot.
        T_tool_measured: (4, 4) the measured frame in the nominal robot's tool link (closed-form fit).
        oriented: the measured frames carry an orientation (pose cells, and points cells through the fit
            of their known points); position cells measure the origin only.
        excluded: (N,) True for the rows excluded from identification (weight 0), drawn greyed; None: none.
    """

    ids: tuple[str, ...]
    splits: tuple[str, ...]
    q: Array
    measured: npt.NDArray[np.bool_]
    T_meas: Array
    T_pred: Array
    error: Array
    source: str
    T_world_model: Array
    T_tool_measured: Array
    oriented: bool = True
    excluded: npt.NDArray[np.bool_] | None = None


def measured_frames(cell: Cell) -> Array | None:
    """(N, 4, 4) the measured frame of each row in the world (NaN where not measured): a pose cell's poses,
    or a points cell's frames fitted to its known points (three or more, not on one line); else None."""
    if cell.kind == "pose":
        return cell.Ts_world_measured()
    if cell.kind == "points" and cell.points is not None:
        return frames_from_points(tool_points_from_config(cell.config), cell.points)
    return None


def _fit_base_tool(cell: Cell, rows: npt.ArrayLike, frames: Array | None) -> tuple[Array, Array] | None:
    """Closed-form (T_world_base, T_tool_measured) of the nominal robot from the measured `rows` (`frames`:
    the cell's `measured_frames`), or None when they cannot place it (too few, degenerate, no positions)."""
    r = np.asarray(rows, dtype=np.intp)
    if len(r) < 3 or (frames is None and cell.kind != "position"):
        return None
    F = cell.robot_model().fk(None, cell.q[r])
    try:
        g = initial_from_poses(F, frames[r]) if frames is not None else initial_from_positions(F, cell.positions[r])
    except CalibrationError:
        return None
    return g.T_world_base, g.T_tool_measured


def _placement(cell: Cell, frames: Array | None) -> tuple[Array, Array, str]:
    """The nominal robot's base and tool from the measured calibration and verification rows that are not
    excluded (weight 0); else where cell.json's planning block designed them (an image cell, whose rows hold
    no poses until measured); else identities. Also the words for where they came from."""
    rows = np.flatnonzero(cell.measured & (cell.splits_array != "candidate") & (cell.weights > 0))
    fit = _fit_base_tool(cell, rows, frames)
    if fit is not None:
        return (*fit, "nominal robot, base and tool from a closed-form fit")
    planning = cell.config.get("planning")
    if isinstance(planning, dict):
        try:
            T_world_base = np.asarray(planning["T_world_base"], dtype=np.float64)
            T_tool_measured = np.asarray(planning["T_tool_measured"], dtype=np.float64)
        except (KeyError, TypeError, ValueError):
            pass
        else:
            if T_world_base.shape == T_tool_measured.shape == (4, 4):
                return T_world_base, T_tool_measured, "nominal robot, base and tool as cell.json's planning has them"
    return np.eye(4), np.eye(4), "nominal robot (too few measured rows to place it in the measurement frame)"


def identified_models(cell: Cell, result: dict[str, Any]) -> tuple[KinematicModel, Array, Array]:
    """The result's model, its identified parameters and the nominal ("before") parameters, both with the
    measurement frame folded into BASE (so that model.fk gives world poses directly).

    Raises:
        CalibrationError: the result does not belong to this cell's robot.
    """
    model, _ = nominal_model(cell, str(result.get("model", "auto")))
    entries = result.get("parameters") or []
    names = [p.get("name") for p in entries]
    if names != list(model.param_names):
        raise CalibrationError("the stored identification result does not match this cell's robot; identify again")
    if result.get("method") == "one-stage":  # its world frame is in the URDF form's base (one_stage_to_json)
        return _one_stage_world(model, result)
    params = np.array([float(p["identified_world"]) for p in entries])
    nominal = np.asarray(result.get("nominal_world_parameters") or model.nominal, dtype=np.float64)
    return model, params, nominal


def _one_stage_world(model: KinematicModel, result: dict[str, Any]) -> tuple[KinematicModel, Array, Array]:
    """A one-stage result's robot in the world frame (the board's for a hand camera, the camera's for a fixed
    one) as a URDF joint-origin model: the identified parameters with the base the result's T_world_base_urdf,
    as the one-stage URDF export builds it; the nominal is the identified robot's own (the result holds no
    nominal placed in the world)."""
    um = urdf_model_from_model(model, np.array([float(p["identified"]) for p in result["parameters"]]))
    params = np.array(um.nominal)
    params[um.block_slices()["base"]] = um.block_values("base", np.asarray(result["T_world_base_urdf"], dtype=float))
    return um, params, params


def scene_poses(cell: Cell, result: dict[str, Any] | None) -> ScenePoses:
    """Measured and predicted poses of every row (see :class:`ScenePoses`)."""
    frames = measured_frames(cell)
    T_world_model, T_tool, source = _placement(cell, frames)
    qs = np.asarray(cell.q, dtype=np.float64)
    T_pred = None
    if result is not None:
        try:
            model, params, _ = identified_models(cell, result)
            T_pred = model.fk(params, qs)
            source = "calibrated robot"
        except (CalibrationError, KeyError, TypeError, ValueError):
            T_pred = None
    if T_pred is None:
        T_pred = T_world_model @ cell.robot_model().fk(None, qs) @ T_tool
    measured = cell.measured.copy()
    if frames is None and cell.kind != "position":  # image rows (and a points cell of collinear points)
        measured[:] = False
    N = len(cell)
    T_meas = np.full((N, 4, 4), np.nan)
    error = np.full((N, 6), np.nan)
    if measured.any():
        if frames is not None:
            T_meas[measured] = frames[measured]
            error[measured] = se3.pose_error(T_meas[measured], T_pred[measured])
        else:
            T_meas[measured] = T_pred[measured]
            T_meas[measured, :3, 3] = cell.positions[measured]
            error[measured, :3] = cell.positions[measured] - T_pred[measured, :3, 3]
            error[measured, 3:] = 0.0
    return ScenePoses(cell.ids, cell.splits, qs, measured, T_meas, T_pred, error, source, T_world_model, T_tool,
                      oriented=frames is not None, excluded=(cell.weights == 0) & (cell.splits_array != "candidate"))


def calibrated_urdf(cell: Cell, result: dict[str, Any]) -> str:
    """URDF text of the calibrated robot: world (the measurement frame) -> base_link -> ... -> tool0."""
    model, params, _ = identified_models(cell, result)
    name = "".join(c if c.isalnum() or c in "-_" else "_" for c in cell.name)[:60] or "robot"
    return urdf_from_model(model, params, name=f"{name}_calibrated")
