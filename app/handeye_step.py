"""The Hand/eye step's work: solve the camera mount of the open cell, judge the answer, save handeye.json.

The library does the solving (calib.handeye: the cell's pose pairs, the degeneracy and direction checks, every
method, the weighted refinement with its covariance, handeye.json); this module adds what the workbench needs
around it: the run's summary (handeye.json's object, DESIGN.md 4a, with the time and the flange-pose source),
the verdict the step's light shows, the residual chart, the solved frames with their position covariance for
the 3-D view, and saving into the cell (the previous handeye.json kept) for the Identify step to start BASE
and TOOL from.
"""

from __future__ import annotations

import datetime as _dt
import logging
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.cell import Cell
from calib.errors import CalibrationError
from calib.identify import Cancelled, accuracy_target
from calib.io import jsonable, save_json_atomic

log = logging.getLogger(__name__)

Array = npt.NDArray[np.float64]

HANDEYE_FILE = "handeye.json"
#: Where the flange poses come from (the step's setting) in words.
FLANGE_WORDS = {"nominal": "Nominal robot model", "identified": "Latest identification of this cell"}
#: Without an accuracy target on the cell, the answer is judged against this (m): a typical camera cell's.
DEFAULT_TARGET_M = 1e-3
#: Green needs the 3-sigma position uncertainty of both unknowns within this fraction of the target: the
#: mount then adds little to the error budget the identification has to meet.
GOOD_FRACTION = 0.3
#: Fewer poses than this: amber (book ch. 8 remark 6: 8 or more make the answer markedly better).
MIN_GOOD_POSES = 8


def now_iso() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def has_mount(cell: Cell) -> bool:
    """True when the cell has a camera whose mount hand/eye can solve: an image cell, or a pose cell measured by
    a camera (cell.json measurement.measured_from.mount)."""
    from calib.handeye._cell import cell_mount

    return cell.kind == "image" or cell_mount(cell) is not None


def solve(cell: Cell, *, flange: str, result: dict[str, Any] | None, method: str,
          progress: Callable[[float, str], None] = lambda f, w: None,
          cancelled: Callable[[], bool] = lambda: False) -> dict[str, Any]:
    """Solve the cell's camera mount (calib.handeye): the summary, handeye.json's object plus "time".

    Args:
        cell: an image cell (poses by PnP with its camera.json) or a pose cell measured by a camera.
        flange: "nominal" (the nominal robot's forward kinematics) or "identified" (the robot of `result`).
        result: the cell's latest identification (needed for flange "identified").
        method: a calib.handeye method, or "all" (the default refinement chosen, every method beside it).
        progress: progress(fraction, words).
        cancelled: polled between the stages; True stops the job (Cancelled).

    Raises:
        CalibrationError: no identification to take the flange poses from, and whatever calib.handeye refuses
            (degenerate or inverted poses, a setup against the mount, an image cell that cannot be measured);
            Cancelled.
    """
    from calib.handeye import calibrate_hand_eye, hand_eye_data_from_cell, result_to_json

    if flange == "identified" and result is None:
        raise CalibrationError("there is no identification of this cell to take the flange poses from: identify "
                               "first, or take them from the nominal robot model")
    what = "measuring the board in every image (PnP)" if cell.kind == "image" else "pairing the poses"
    progress(0.05, what)
    source = hand_eye_data_from_cell(cell, result=result if flange == "identified" else None)
    if cancelled():
        raise Cancelled("the hand/eye solution was cancelled")
    compare = method == "all"
    progress(0.5, f"solving {source.setup} from {source.data.n} pose pairs"
                  + (" by every method" if compare else ""))
    solution = calibrate_hand_eye(source.data, source.setup, None if compare else method, compare_all=compare)
    if cancelled():
        raise Cancelled("the hand/eye solution was cancelled")
    progress(0.85, "predicting what more poses would give")
    doc = result_to_json(solution, source.data)
    doc["source"] = {"cell": cell.name, "flange": flange, **source.to_json()}
    doc["time"] = now_iso()
    return jsonable(doc)


@dataclass(frozen=True)
class Verdict:
    """The step's light ("green" or "amber") and its words."""

    level: str
    text: str


def unknown_names(doc: dict[str, Any]) -> tuple[str, str]:
    """(X, Y) frame names of a handeye.json: X rides on the flange, Y stands in the base (eye-in-hand
    T_flange_camera, T_base_target; eye-to-hand T_flange_target, T_base_camera)."""
    from calib.handeye import SETUPS

    return SETUPS[doc["setup"]]


def std_3sigma_m(doc: dict[str, Any], name: str) -> float:
    """Three times the position std (norm over the axes, m) of unknown `name`."""
    return 3.0 * float(np.linalg.norm(doc["uncertainty"][name]["position_std_m"]))


def verdict(doc: dict[str, Any], config: dict[str, Any]) -> Verdict:
    """The step's light from a summary's evidence: green only when the poses pass the check with no warning
    and the 3-sigma position uncertainty of both unknowns is small against the cell's accuracy target; amber
    for few poses, a weak spread (the check's warnings) or a large uncertainty. (A refusal raises in solve and
    shows red as the step's failure.)"""
    target_m, _ = accuracy_target(config)
    against = "the cell's accuracy target" if target_m is not None else "the default target (the cell sets none)"
    target_m = target_m if target_m is not None else DEFAULT_TARGET_M
    names = unknown_names(doc)
    sizes = {n: std_3sigma_m(doc, n) for n in names}
    degeneracy = doc["degeneracy"]
    n = int(doc["n_poses"])
    head = (f"{doc['setup']}, {n} poses, method {doc['method']}: 3-sigma position uncertainty "
            + ", ".join(f"{n_} {1e3 * s:.3f} mm" for n_, s in sizes.items())
            + f", against {against} of {1e3 * target_m:.3f} mm")
    problems = weak_evidence(degeneracy)
    large = [n_ for n_, s in sizes.items() if s > GOOD_FRACTION * target_m]
    if large:
        problems.append(f"the uncertainty of {' and '.join(large)} is more than {GOOD_FRACTION:g} times the target: "
                        "add poses with larger rotations about different axes (see 'More poses'), or take the flange "
                        "poses from an identification (the nominal robot's kinematic errors count as noise here)")
    if problems:
        return Verdict("amber", f"Solved ({head}). Check: " + "; ".join(problems) + ".")
    return Verdict("green", f"Solved ({head}).")


def weak_evidence(degeneracy: dict[str, Any]) -> list[str]:
    """What makes a well-posed solution weak, in words, from its degeneracy check (handeye.json "degeneracy"): few
    poses, small rotations, a narrow spread of rotation axes, camera translations out of scale with the robot's (a
    wrong target size). Motions near 180 degrees are not among them: the motion-based methods leave them out and
    the refinement is not affected."""
    from calib.handeye._degeneracy import SCALE_TOLERANCE, SMALL_AXIS_SPREAD_RAD, SMALL_ROTATION_RAD

    out = []
    n = int(degeneracy["n_poses"])
    if n < MIN_GOOD_POSES:
        out.append(f"{n} poses: {MIN_GOOD_POSES} or more make the answer markedly better")
    if degeneracy["max_rotation_rad"] < SMALL_ROTATION_RAD:
        out.append(f"the flange turns at most {np.rad2deg(degeneracy['max_rotation_rad']):.1f} deg between poses: "
                   "rotations of 30 deg and more determine the mount better")
    if degeneracy["axis_spread_rad"] < SMALL_AXIS_SPREAD_RAD:
        out.append(f"the rotation axes spread over only {np.rad2deg(degeneracy['axis_spread_rad']):.1f} deg: turn the "
                   "flange about other axes too")
    scale, std = degeneracy.get("camera_translation_scale"), degeneracy.get("camera_translation_scale_std")
    if scale is not None and std is not None and abs(scale - 1.0) > max(SCALE_TOLERANCE, 5.0 * std):
        out.append(f"the camera's translations are {scale:.4f} ± {std:.4f} times what the robot's motions make them: "
                   "check the board square (or marker) size the camera poses were computed with")
    return out


def disagreeing(doc: dict[str, Any]) -> list[str]:
    """The methods whose answers lie beyond the noise from the chosen one (calib.handeye.DISAGREE_SIGMA)."""
    return [m for m, e in (doc.get("methods") or {}).items() if (e.get("distance") or {}).get("disagrees")]


def residual_figure(doc: dict[str, Any]) -> dict[str, Any]:
    """A plotly figure spec: every pose's residual |A_i X - Y B_i|, position (mm, left axis) and orientation
    (deg, right axis)."""
    rows = doc["residuals"]["per_pose"]
    ids = [r["id"] for r in rows]
    return {"data": [{"type": "bar", "name": "position (mm)", "x": ids, "y": [1e3 * r["position_m"] for r in rows],
                      "marker": {"color": "#1c7ed6"}, "offsetgroup": "p"},
                     {"type": "bar", "name": "orientation (deg)", "x": ids,
                      "y": [float(np.rad2deg(r["orientation_rad"])) for r in rows], "yaxis": "y2",
                      "marker": {"color": "#e8890c"}, "offsetgroup": "o"}],
            "layout": {"barmode": "group", "xaxis": {"type": "category", "tickangle": -45},
                       "yaxis": {"title": {"text": "mm"}, "rangemode": "tozero"},
                       "yaxis2": {"title": {"text": "deg"}, "overlaying": "y", "side": "right",
                                  "rangemode": "tozero", "showgrid": False}}}


# ---------------------------------------------------------------------------------------------------
# The solved frames for the 3-D view.


@dataclass(frozen=True)
class SolvedFrame:
    """A solved frame and its position uncertainty, for the scene.

    Attributes:
        label: what it is ("camera", "target", "base").
        parent: "flange" (the frame rides on the flange: T is T_flange_frame) or "world" (T is T_world_frame).
        T: (4, 4) the frame in its parent.
        position_cov: (3, 3) covariance of the frame's origin in the parent's axes (m^2).
    """

    label: str
    parent: str
    T: Array
    position_cov: Array


def inverse_position_jacobian(T: Array) -> Array:
    """(3, 6) d(origin of T^-1) / d[dp, dtheta] for T perturbed as p' = p + dp, R' = exp(dtheta) R (the
    perturbation calib.handeye's covariance is stated in): T^-1 has origin -R^T p, and to first order
    -R'^T p' = -R^T (p + dp + p x dtheta), so the Jacobian is -R^T [I, [p]x]."""
    R, p = T[:3, :3], T[:3, 3]
    return -R.T @ np.hstack([np.eye(3), se3.skew(p)])


def solved_frames(doc: dict[str, Any]) -> tuple[SolvedFrame, SolvedFrame]:
    """The hand-side unknown on the flange (the camera eye-in-hand, the target eye-to-hand) and the robot's
    base in the world (the cell's measurement frame: the target's eye-in-hand, the camera's eye-to-hand), each
    with the covariance of its origin."""
    x_name, y_name = unknown_names(doc)
    X, Y = np.asarray(doc[x_name], dtype=float), np.asarray(doc[y_name], dtype=float)
    C = np.asarray(doc["uncertainty"]["covariance"], dtype=float)
    # Y is T_base_world (the world is the target's frame eye-in-hand, the camera's eye-to-hand)
    J = inverse_position_jacobian(Y)
    return (SolvedFrame("camera" if doc["setup"] == "eye-in-hand" else "target", "flange", X, C[:3, :3]),
            SolvedFrame("base", "world", se3.inverse(Y), J @ C[6:, 6:] @ J.T))


def nominal_hand_frame(cell: Cell) -> Array | None:
    """The nominal T_flange_camera (a hand camera) or T_flange_target (a fixed camera's target) that cell.json
    "planning" states (its hand_camera and target sit in the measured frame, planning.T_tool_measured from the
    robot's tool link, the hand/eye flange), or None."""
    from calib.select import planning_inputs

    try:
        inputs = planning_inputs(cell, cell.robot_model(), filters=["hand-camera", "fixed-camera"])
    except CalibrationError:
        return None
    feasibility = inputs.feasibility
    T_tool_measured = np.eye(4) if inputs.T_tool_measured is None else inputs.T_tool_measured
    if feasibility.hand_camera is not None:
        return T_tool_measured @ feasibility.hand_camera.T_tool_camera
    if feasibility.fixed_camera is not None:
        return T_tool_measured @ feasibility.fixed_camera.T_tool_target
    return None


# ---------------------------------------------------------------------------------------------------
# Saving and reading handeye.json in the cell.


def backup_name(cell_dir: Path) -> str:
    """The first free `handeye.previous-N.json` in the cell directory."""
    k = 1
    while (cell_dir / f"handeye.previous-{k}.json").exists():
        k += 1
    return f"handeye.previous-{k}.json"


def save_handeye(cell_dir: Path, doc: dict[str, Any]) -> dict[str, Any]:
    """Write the summary as the cell's handeye.json (the previous one copied to handeye.previous-N.json first);
    returns the summary with "saved" filled in ({file, backup, time})."""
    target = cell_dir / HANDEYE_FILE
    backup = None
    if target.exists():
        backup = backup_name(cell_dir)
        shutil.copy2(target, cell_dir / backup)
    saved = {"file": HANDEYE_FILE, "backup": backup, "time": now_iso()}
    save_json_atomic(target, {**{k: v for k, v in doc.items() if k != "saved"}, "saved": saved})
    log.info("saved the hand/eye solution in %s (previous one: %s)", target, backup)
    return {**doc, "saved": saved}


def saved_handeye(cell_dir: Path) -> dict[str, Any] | None:
    """The cell's handeye.json when it holds a robocal hand/eye result, else None (absent or unreadable: the
    Identify step then starts from the data, as without one)."""
    import json

    path = cell_dir / HANDEYE_FILE
    if not path.is_file():
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        log.warning("%s is unreadable (%s); ignored", path, exc)
        return None
    from calib.handeye._solve import FORMAT

    return doc if isinstance(doc, dict) and doc.get("format") == FORMAT else None


def start_words(doc: dict[str, Any]) -> str:
    """"the hand/eye solution of HH:MM" (UTC, from when it was saved, else solved)."""
    stamp = (doc.get("saved") or {}).get("time") or doc.get("time") or ""
    try:
        hhmm = _dt.datetime.fromisoformat(stamp).strftime("%H:%M UTC")
    except ValueError:
        hhmm = "an unknown time"
    return f"the hand/eye solution of {hhmm} ({doc.get('setup')}, method {doc.get('method')})"
