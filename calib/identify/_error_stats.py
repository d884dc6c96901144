"""Errors of predicted against measured rows, and their statistics (book Tables 13.4.4 / 13.4.5).

Errors are measured minus predicted in the measurement (world) frame: position components x, y, z
and the ZYX Euler angles (alpha about z, beta about y, gamma about x) of R_measured R_predicted^T, plus
the norms of the position and rotation-vector errors. Identification's in-sample figures and
verification's held-out ones both come from here, so that they measure the same thing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.identify._observations import Observations, require

Array = npt.NDArray[np.float64]
AXES = ("x", "y", "z", "alpha", "beta", "gamma")


@dataclass(frozen=True)
class ErrorStats:
    """Pose errors of a set of rows.

    Attributes:
        ids: row ids.
        position: (N, 3) position errors, m, world axes.
        rotation: (N, 3) rotation-vector errors, rad (empty for position-only rows).
        euler_zyx: (N, 3) ZYX angles (alpha, beta, gamma) of the rotation errors, rad.
    """

    ids: tuple[str, ...]
    position: Array
    rotation: Array
    euler_zyx: Array

    @property
    def n(self) -> int:
        return len(self.ids)

    @property
    def position_norms(self) -> Array:
        return np.linalg.norm(self.position, axis=1)

    @property
    def rotation_norms(self) -> Array:
        return np.linalg.norm(self.rotation, axis=1) if self.rotation.size else np.zeros(0)

    def summary(self) -> dict[str, Any]:
        """The DESIGN.md keys (position_rms_m, position_max_m, orientation_rms_rad, orientation_max_rad) and more."""
        pn, rn = self.position_norms, self.rotation_norms
        out: dict[str, Any] = {
            "n": self.n,
            "position_rms_m": float(np.sqrt(np.mean(pn**2))), "position_max_m": float(pn.max()),
            "position_mean_m": float(pn.mean()), "position_std_m": float(pn.std(ddof=1)) if self.n > 1 else 0.0,
        }
        if rn.size:
            out.update(orientation_rms_rad=float(np.sqrt(np.mean(rn**2))), orientation_max_rad=float(rn.max()),
                       orientation_mean_rad=float(rn.mean()),
                       orientation_std_rad=float(rn.std(ddof=1)) if self.n > 1 else 0.0)
        else:
            out.update(orientation_rms_rad=None, orientation_max_rad=None, orientation_mean_rad=None,
                       orientation_std_rad=None)
        out["per_axis"] = self.per_axis()
        return out

    def per_axis(self) -> dict[str, dict[str, float]]:
        """Mean |e|, max |e|, RMS and std per axis (Tables 13.4.4 / 13.4.5 report mean and max)."""
        cols = [self.position[:, k] for k in range(3)]
        if self.euler_zyx.size:
            cols += [self.euler_zyx[:, k] for k in range(3)]
        out = {}
        for name, c in zip(AXES, cols, strict=False):
            out[name] = {"mean_abs": float(np.mean(np.abs(c))), "max_abs": float(np.max(np.abs(c))),
                         "rms": float(np.sqrt(np.mean(c * c))), "std": float(c.std(ddof=1)) if c.size > 1 else 0.0}
        return out

    def per_pose(self) -> list[dict[str, Any]]:
        pn, rn = self.position_norms, self.rotation_norms
        rows = []
        for i, rid in enumerate(self.ids):
            row: dict[str, Any] = {"id": rid, "position_m": float(pn[i]),
                                   "dx_m": float(self.position[i, 0]), "dy_m": float(self.position[i, 1]),
                                   "dz_m": float(self.position[i, 2])}
            if rn.size:
                row["orientation_rad"] = float(rn[i])
            rows.append(row)
        return rows


def pose_error_stats(obs: Observations, T_pred: npt.ArrayLike) -> ErrorStats:
    """Errors measured minus predicted for `obs` given predicted poses T_pred (N, 4, 4), same frame."""
    T_pred = np.asarray(T_pred, dtype=np.float64)
    if obs.kind == "pose":
        e = se3.pose_error(np.asarray(obs.T_meas), T_pred)
        R_err = np.asarray(obs.T_meas)[:, :3, :3] @ np.swapaxes(T_pred[:, :3, :3], -1, -2)
        return ErrorStats(obs.ids, e[:, :3], e[:, 3:], se3.zyx_euler_from_matrix(R_err))
    if obs.kind == "position":
        return ErrorStats(obs.ids, np.asarray(obs.p_meas) - T_pred[:, :3, 3], np.zeros((0, 3)), np.zeros((0, 3)))
    pts = np.einsum("nij,kj->nki", T_pred[:, :3, :3], require(obs.points_tool, "points_tool")) + T_pred[:, None, :3, 3]
    d = (np.asarray(obs.points_meas) - pts).mean(axis=1)
    return ErrorStats(obs.ids, d, np.zeros((0, 3)), np.zeros((0, 3)))
