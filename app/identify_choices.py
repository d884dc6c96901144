"""The Identify step's choices (no GUI here): the identification method, and on an image cell one-stage
(robot and camera from the image points, calib.identify.calibrate_image_cell) against two-stage (measure the
poses, then identify); what the result says about the method used, and one-stage against two-stage.

Units: SI in and out; the panel formats.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from calib.cell import Cell
from calib.errors import CalibrationError
from calib.identify import CAMERA_MODES, LEVELS, METHODS, calibrate_image_cell, one_stage_to_json

#: calibrate_cell's methods (book chapters 5 and 6), one line each.
METHOD_LABELS = {
    "auto": "auto: the error model from nominal, or from the linear solution when that fails or ends far above "
            "the noise",
    "error-model": "error model: iterated least squares from the nominal robot (needs a nominal within ~15°)",
    "linear": "linear: the book's closed-form solution (chapter 6), no nominal needed; less accurate under noise",
    "linear+error-model": "linear + error model: the linear solution as the start of the error model (a nominal "
                          "far off)",
}
assert tuple(METHOD_LABELS) == tuple(METHODS), "calib.identify's methods changed"
#: How an image cell is identified.
APPROACH_LABELS = {
    "two-stage": "two-stage (measure the poses, then identify)",
    "one-stage": "one-stage (robot and camera from the image points)",
}
#: calibrate_image_cell's camera refinement (book chapter 7, section IV.A).
REFINE_LABELS = {
    "auto": "auto: what cross-validation recommends",
    "none": "none: keep the camera calibration",
    "intrinsics": "intrinsics: focal lengths and image centre",
    "all": "all: intrinsics and distortion",
}
assert tuple(REFINE_LABELS) == tuple(CAMERA_MODES), "calib.identify's camera modes changed"


def is_one_stage(cell: Cell, settings: dict[str, Any]) -> bool:
    """True when the Identify step calibrates this cell in one stage (an image cell, one-stage chosen)."""
    return cell.kind == "image" and settings.get("approach") == "one-stage"


def method_text(result: dict[str, Any]) -> str:
    """The method a result used and why, in one line (markdown)."""
    method = result.get("method")
    if method == "one-stage":
        cam = result.get("camera") or {}
        return (f"Method: **one-stage** ({result.get('mount')} camera), camera refined: **{cam.get('mode')}** "
                f"({', '.join(cam.get('refined') or []) or 'nothing'}).")
    if not isinstance(method, dict):
        return "Method: error model (recorded before the method choice)."
    used, requested = method.get("used"), method.get("requested")
    asked = "" if used == requested else f" (asked: {requested})"
    return f"Method: **{used}**{asked}: {method.get('reason')}."


def run_one_stage(cell: Cell, *, convention: str, level: str, refine_camera: str,
                  progress: Callable[[str, int, float], None] | None = None, cancel: Any = None) -> dict[str, Any]:
    """One-stage calibration of an image cell: its result JSON (calib.identify.one_stage_to_json), the form
    identification.json records and Verify and Report read.

    Raises:
        CalibrationError: a subset one-stage cannot use, and whatever the calibration raises.
    """
    if level not in LEVELS:
        raise CalibrationError(f"one-stage calibration identifies a level ({', '.join(LEVELS)}); the Model step's "
                               f"subset is {level!r}: choose one of those levels there")
    run = calibrate_image_cell(cell, convention=convention, level=level, refine_camera=refine_camera,
                               progress=progress, cancel=cancel)
    return one_stage_to_json(run, cell_path=None if cell.path is None else str(cell.path))


def one_stage_comparison(result: dict[str, Any]) -> list[dict[str, Any]]:
    """One-stage against two-stage on the held-out views of a one-stage result: per method the pixel RMS and
    the pose errors (position m, orientation rad) of the verification views, SI and px; empty without
    verification views."""
    ver = result.get("verification") or {}
    if not ver.get("n"):
        return []
    two = result.get("two_stage") or {}
    iv = result.get("image_verification") or {}
    rows = []
    for name, px, pose in (("one-stage", iv.get("after"), ver.get("after")),
                           ("two-stage", two.get("image_verification"), (two.get("verification") or {}).get("after")),
                           ("nominal (before)", iv.get("before"), ver.get("before"))):
        rows.append({"method": name, "rms_px": (px or {}).get("rms_px"),
                     "position_rms_m": (pose or {}).get("position_rms_m"),
                     "orientation_rms_rad": (pose or {}).get("orientation_rms_rad")})
    return rows


def camera_rows(result: dict[str, Any]) -> list[dict[str, Any]]:
    """The one-stage result's refined camera: per intrinsic (fx, fy, cx, cy) the prior, the refined value and
    its std (None where not refined), px."""
    cam = result.get("camera") or {}
    K, prior = cam.get("K"), (cam.get("prior") or {}).get("K")
    if K is None or prior is None:
        return []
    std = cam.get("std") or {}
    where = {"fx": (0, 0), "fy": (1, 1), "cx": (0, 2), "cy": (1, 2)}
    return [{"name": name, "prior": float(prior[i][j]), "refined": float(K[i][j]), "std": std.get(name)}
            for name, (i, j) in where.items()]
