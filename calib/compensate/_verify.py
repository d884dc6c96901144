"""Inverse verification (book chapter 13, Q7) on the digital twin of a simulated cell: command the joints
compensation computed, see where the true robot lands, and compare with the uncompensated commands."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.sim import measure_with_truth

Array = npt.NDArray[np.float64]


def landing_errors(truth: dict[str, Any], qs: npt.ArrayLike, Ts_target: npt.ArrayLike,
                   rng: np.random.Generator | None = None) -> Array:
    """(N, 6) where the twin's true robot lands minus the target, [d; delta] in the world frame.

    Args:
        truth: a simulated cell's truth.json contents (robocal-truth/1).
        qs: (N, n) commanded joints.
        Ts_target: (N, 4, 4) the targets T_world_tool.
        rng: measure with the twin's measurement noise (as a real inverse verification would), or None for
            the exact landing pose.
    """
    q = np.asarray(qs, dtype=np.float64)
    if rng is None:
        truth = {**truth, "noise": {}}
        rng = np.random.default_rng(0)
    return se3.pose_error(measure_with_truth(truth, q, rng), np.asarray(Ts_target, dtype=np.float64))


def _stats(e: Array, position_only: npt.NDArray[np.bool_]) -> dict[str, float | None]:
    d = np.linalg.norm(e[:, :3], axis=1)
    r = np.linalg.norm(e[~position_only, 3:], axis=1)
    return {"position_rms_m": float(np.sqrt(np.mean(d**2))), "position_max_m": float(d.max()),
            "orientation_rms_rad": float(np.sqrt(np.mean(r**2))) if r.size else None,
            "orientation_max_rad": float(r.max()) if r.size else None}


def inverse_verification(truth: dict[str, Any], Ts_target: npt.ArrayLike, q_before: npt.ArrayLike,
                         q_after: npt.ArrayLike, *, position_only: npt.ArrayLike | None = None,
                         rng: np.random.Generator | None = None) -> dict[str, Any]:
    """Landing errors of the uncompensated (`q_before`) and compensated (`q_after`) commands on the twin.

    Returns:
        {"n", "before": {position_rms_m, position_max_m, orientation_rms_rad, orientation_max_rad},
        "after": {...}, "per_target": {"before": (N, 6), "after": (N, 6)}}, SI; the same keys as forward
        verification's summary.
    """
    T = np.asarray(Ts_target, dtype=np.float64)
    po = np.zeros(len(T), bool) if position_only is None else np.asarray(position_only, bool)
    eb = landing_errors(truth, q_before, T, rng)
    ea = landing_errors(truth, q_after, T, rng)
    return {"n": len(T), "before": _stats(eb, po), "after": _stats(ea, po),
            "per_target": {"before": eb, "after": ea}}
