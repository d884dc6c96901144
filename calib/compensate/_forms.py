"""The calibrated robot in the forms a controller accepts (issue 14), each with the error it leaves.

- "urdf": the calibrated URDF (`robocal identify --export-urdf`), exact.
- "dh": a corrected Denavit-Hartenberg table (BASE, one row per link, TOOL): the D-H model fitted to the
  calibrated robot's poses. D-H cannot tilt nominally parallel axes (book section 3.3), so for such robots
  it leaves a residual.
- "offsets-lengths": only the joint offsets and link lengths of the D-H table corrected (what many
  controllers expose), with base and tool.

Each fit is a least-squares fit of that form to the calibrated robot's exact poses at the cell's
configurations (in the world frame, base and tool included); its residual (max and RMS over those
configurations) is what the reduced form loses.
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING, Any

import numpy as np

from calib import se3
from calib.errors import CalibrationError

if TYPE_CHECKING:
    from calib.cell import Cell
    from calib.compensate._compensate import CompensationSetup


def _residual(T_fit: np.ndarray, T_ref: np.ndarray) -> dict[str, float]:
    e = se3.pose_error(T_fit, T_ref)
    d, r = np.linalg.norm(e[:, :3], axis=1), np.linalg.norm(e[:, 3:], axis=1)
    return {"position_rms_m": float(np.sqrt(np.mean(d**2))), "position_max_m": float(d.max()),
            "orientation_rms_rad": float(np.sqrt(np.mean(r**2))), "orientation_max_rad": float(r.max())}


def _fit(model: Any, qs: np.ndarray, T_ref: np.ndarray, subset: str) -> np.ndarray:
    """Gauss-Newton fit of `model`'s `subset` parameters (with base and tool) to exact poses T_ref, from the
    nominal with base and tool placed in closed form; orientation errors weigh as metres at 1 m."""
    from calib.identify import initial_from_poses, pose_jacobian, select_parameters

    guess = initial_from_poses(model.fk(None, qs), T_ref)
    p = model.with_base_tool(model.nominal, guess.T_world_base, guess.T_tool_measured)
    free = select_parameters(model, pose_jacobian(model, p, qs).reshape(-1, model.n_params), subset).free
    for _ in range(50):
        e = se3.pose_error(T_ref, model.fk(p, qs)).reshape(-1)
        J = pose_jacobian(model, p, qs).reshape(-1, model.n_params)[:, free]
        step = np.linalg.lstsq(J, e, rcond=None)[0]
        p = np.array(p)
        p[free] += step
        p = model.normalized(p)
        if np.abs(step).max() < 1e-13:
            break
    return p


def controller_forms(cell: Cell, setup: CompensationSetup) -> list[dict[str, Any]]:
    """The calibrated robot as a URDF, a corrected D-H table and offsets-and-lengths corrections, each with
    its residual over the cell's configurations (SI, world frame).

    A form the robot cannot be written in (D-H of a geometry it cannot represent) is reported with its
    reason instead of a table.
    """
    from calib.identify import nominal_model

    qs = np.asarray(cell.q, dtype=np.float64)
    T_ref = setup.identified.fk(None, qs)
    forms: list[dict[str, Any]] = [{"name": "urdf", "description": "the calibrated URDF (robocal identify "
                                    "--export-urdf): every joint origin corrected", **_residual(T_ref, T_ref)}]
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a D-H singularity warning: the residual says what it costs
            dh, _ = nominal_model(cell, "dh")
    except CalibrationError as exc:
        return [*forms, {"name": "dh", "error": str(exc)}, {"name": "offsets-lengths", "error": str(exc)}]
    for name, subset, text in (("dh", "complete", "a corrected D-H table (BASE, links, TOOL)"),
                               ("offsets-lengths", "offsets-lengths",
                                "joint offsets and link lengths of the D-H table only, with base and tool")):
        try:
            params = _fit(dh, qs, T_ref, subset)
        except CalibrationError as exc:
            forms.append({"name": name, "error": str(exc)})
            continue
        forms.append({"name": name, "description": text, "convention": "dh",
                      "parameters": [{"name": n, "unit": u, "nominal": float(v0), "corrected": float(v)}
                                     for n, u, v0, v in zip(dh.param_names, dh.param_units, dh.nominal, params,
                                                            strict=True)],
                      **_residual(dh.fk(params, qs), T_ref)})
    return forms
