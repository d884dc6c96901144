"""Plausibility of a cell's data against its nominal robot, before and after solving.

A least-squares fit answers whatever it is asked: measurements in metres read as millimetres give a
robot 1000 times smaller that fits "perfectly". These checks compare quantities that do not depend on
the unknown BASE and TOOL with the nominal robot, and refuse data that cannot belong to it:

- length scale: measured positions p_i = k R_X p_F(q_i) + R_X R_F(q_i) u + v, with R_X from the
  orientations (or k from a similarity fit of the positions alone); k must be 1, and a k near 1e-3,
  1e3 or 25.4 names a unit mix-up;
- rotation angles: the angle of R_i^T R_j between two measured orientations equals the angle of the
  nominal relative rotation F_i^T F_j whatever BASE and TOOL are (both are conjugations), so the two
  sets of angles must agree; a ratio near 57.3 names joint readings in radians read as degrees;
- after the fit: each kinematic parameter (BASE and TOOL excepted) may move by a few per cent of the
  robot's reach (lengths) or a few degrees (angles); more is a wrong model, joint order or zero, not a
  calibration, unless the user says the change is real.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.errors import CalibrationError
from calib.identify._initial import frames_from_points, initial_from_poses
from calib.identify._observations import Observations
from calib.identify._solve import check_rows
from calib.models import KinematicModel

Array = npt.NDArray[np.float64]

#: A measured-to-nominal length scale this far from 1 (and beyond its own uncertainty) is refused: a gross
#: mismatch (units, another robot); a single wrong link is named after the fit by `implausible_changes`.
SCALE_TOLERANCE = 0.25
#: Median disagreement of relative rotation angles, rad, beyond which orientations are refused (5 deg).
ANGLE_TOLERANCE_RAD = np.radians(5.0)
#: Largest plausible change of a link length, as a fraction of the robot's reach.
LENGTH_CHANGE_FRACTION = 0.05
#: Largest plausible change of a link angle or joint offset, rad (5 deg); unit-vector components alike.
ANGLE_CHANGE_RAD = np.radians(5.0)

_UNIT_FACTORS = ((1e-3, "the measurements look like metres while cell.json units.length says \"mm\"; "
                        "set units.length to \"m\""),
                 (1e3, "the measurements look like millimetres while cell.json units.length says \"m\"; "
                       "set units.length to \"mm\""),
                 (1 / 25.4, "the measurements look like inches read as millimetres; convert them to mm"),
                 (25.4, "the measurements look like millimetres read as inches; check the length unit"))


class ImplausibleDataError(CalibrationError):
    """The data cannot belong to the nominal robot as the cell describes it."""


@dataclass(frozen=True)
class ScaleCheck:
    """The length scale of the measurements against the nominal robot.

    Attributes:
        scale: k, measured motion over nominal motion (1 for consistent units).
        std: its standard deviation from the fit's residuals.
        method: "poses" (orientations fix R_X, linear in k) or "positions" (similarity fit).
    """

    scale: float
    std: float
    method: str


def _rows_with_frames(obs: Observations) -> tuple[Array | None, Array]:
    """(measured frames or None, measured positions) of each row."""
    if obs.kind == "pose":
        T = np.asarray(obs.T_meas)
        return T, T[:, :3, 3]
    if obs.kind == "points":
        T = frames_from_points(np.asarray(obs.points_tool), np.asarray(obs.points_meas))
        return T, obs.measured_positions()
    return None, obs.measured_positions()


def length_scale(model: KinematicModel, obs: Observations) -> ScaleCheck | None:
    """k in p_i = k R_X p_F(q_i) + (tool and base terms); None when the rows do not move enough to tell."""
    F = model.fk(None, obs.qs)
    p_F = F[:, :3, 3]
    spread = np.sqrt(np.mean(np.sum((p_F - p_F.mean(axis=0)) ** 2, axis=1)))
    if len(obs) < 4 or spread < 1e-3:
        return None
    T, p = _rows_with_frames(obs)
    if T is not None and len(obs) >= 5:
        R_X = initial_from_poses(F, T).T_world_base[:3, :3]
        # Unknowns (k, u, v): p_i = k R_X p_Fi + (R_X R_Fi) u + v.
        A = np.zeros((len(obs), 3, 7))
        A[:, :, 0] = p_F @ R_X.T
        A[:, :, 1:4] = R_X @ F[:, :3, :3]
        A[:, :, 4:] = np.eye(3)
        A = A.reshape(-1, 7)
        b = p.reshape(-1)
        x, *_ = np.linalg.lstsq(A, b, rcond=None)
        dof = max(A.shape[0] - 7, 1)
        s2 = float(np.sum((A @ x - b) ** 2)) / dof
        cov = np.linalg.pinv(A.T @ A) * s2
        return ScaleCheck(float(x[0]), float(np.sqrt(cov[0, 0])), "poses")
    # Positions alone: the similarity (Umeyama) scale of the flange points; the tool offset's share of
    # the motion biases it, so only gross scales are judged from it.
    d_meas = p - p.mean(axis=0)
    d_F = p_F - p_F.mean(axis=0)
    s = np.linalg.svd(d_meas.T @ d_F, compute_uv=False)
    return ScaleCheck(float(np.sum(s) / np.sum(d_F**2)), float("inf"), "positions")


def _rotation_angles(R: Array, pairs: npt.NDArray[np.intp]) -> Array:
    rel = np.swapaxes(R[pairs[:, 0]], 1, 2) @ R[pairs[:, 1]]
    return np.linalg.norm(se3.rotation_log(rel), axis=1)


def relative_angle_mismatch(model: KinematicModel, obs: Observations, *, max_pairs: int = 2000,
                            rng: np.random.Generator | None = None) -> tuple[float, float] | None:
    """(median |angle_measured - angle_nominal| over row pairs, rad; fitted ratio of the angles), or None
    for rows without orientations."""
    T, _ = _rows_with_frames(obs)
    if T is None:
        return None
    ok = np.flatnonzero(np.all(np.isfinite(T), axis=(1, 2)))
    if ok.size < 3:
        return None
    i, j = np.triu_indices(ok.size, 1)
    pairs = np.stack([ok[i], ok[j]], axis=1)
    if len(pairs) > max_pairs:
        pairs = pairs[(rng or np.random.default_rng(0)).choice(len(pairs), max_pairs, replace=False)]
    F = model.fk(None, obs.qs)
    a_meas = _rotation_angles(T[:, :3, :3], pairs)
    a_nom = _rotation_angles(F[:, :3, :3], pairs)
    ratio = float(a_meas @ a_nom / max(float(a_nom @ a_nom), 1e-300))
    return float(np.median(np.abs(a_meas - a_nom))), ratio


def preflight(model: KinematicModel, obs: Observations) -> list[str]:
    """Refuse measurements that cannot belong to `model` (units, another robot, joint units).

    Args:
        model: the nominal robot (BASE and TOOL need not be known).
        obs: the measured rows (calibration and verification together are best).

    Returns:
        Warnings in words (checks that could not be made).

    Raises:
        ImplausibleDataError: naming the likely cause.
        CalibrationError: rows that no identification accepts (`check_rows`).
    """
    check_rows(model, obs)  # readings outside the joint limits: degrees read as radians, in the words of that check
    notes: list[str] = []
    # Orientations first: their check needs no estimate of the base, which data of the wrong robot spoils.
    angles = relative_angle_mismatch(model, obs)
    if angles is not None:
        median, ratio = angles
        if median > ANGLE_TOLERANCE_RAD:
            raise ImplausibleDataError(_angle_message(median, ratio))
    scale = length_scale(model, obs)
    if scale is None:
        notes.append("the length scale of the measurements was not checked: the rows move the flange by less "
                     "than 1 mm or there are fewer than 4")
    else:
        k = scale.scale
        limit = SCALE_TOLERANCE if scale.method == "poses" else 2.0
        beyond = k <= 0 or abs(np.log(k)) > np.log1p(limit)
        if beyond and (scale.method == "positions" or abs(k - 1) > 6 * scale.std):
            raise ImplausibleDataError(_scale_message(k))
    return notes


def _scale_message(k: float) -> str:
    what = (f"the measured positions move {k:.4g} times as far as the nominal robot's flange over the same "
            "configurations")
    for factor, cause in _UNIT_FACTORS:
        if k > 0 and abs(np.log(k / factor)) < np.log(1.5):
            return f"{what}: {cause}"
    return (f"{what}: the measurements may belong to another robot (or another size of this one), or the joint "
            "readings are in another order or unit; check the robot file and the columns of measurements.csv")


def _angle_message(median: float, ratio: float) -> str:
    what = (f"the measured orientations turn between rows by angles that differ from the nominal robot's by "
            f"{np.degrees(median):.1f} deg (median over row pairs), whatever the base and tool")
    if ratio > 10:  # rotations compose and wrap, so radians read as degrees turn 15 to 57 times as far, not 57
        return (f"{what}; they turn about {ratio:.0f} times as far as the robot would: the joint readings look "
                "like radians while cell.json units.angle says \"deg\"; set units.angle to \"rad\"")
    return (f"{what}: check that the joint readings are in the declared angle unit and in the robot's joint order, "
            "that the quaternion columns are (qw, qx, qy, qz), and that the measurements belong to this robot")


def robot_reach_m(model: KinematicModel, *, samples: int = 256, seed: int = 0) -> float:
    """The largest distance of the flange from the base origin over random configurations within the
    joint limits, m (the robot's size for judging length changes)."""
    from calib.models import random_configurations

    qs = random_configurations(model, samples, np.random.default_rng(seed))
    F = model.fk(model.nominal, qs)
    T_base = model.block_transform(model.nominal, "base")
    return float(np.max(np.linalg.norm(F[:, :3, 3] - T_base[:3, 3], axis=1)))


def implausible_changes(model: KinematicModel, params: npt.ArrayLike, start: npt.ArrayLike,
                        free: npt.ArrayLike) -> list[str]:
    """The identified kinematic parameters (BASE and TOOL excepted) that moved further than a calibration
    can: more than LENGTH_CHANGE_FRACTION of the reach for lengths, ANGLE_CHANGE_RAD for angles and
    unit-vector components. Each entry says which, by how much."""
    delta = np.asarray(params, dtype=np.float64) - np.asarray(start, dtype=np.float64)
    reach = robot_reach_m(model)
    out = []
    for k in np.flatnonzero(np.asarray(free, dtype=bool)):
        name, unit = model.param_names[k], model.param_units[k]
        if name.startswith(("base.", "tool.")):
            continue
        if unit == "m" and abs(delta[k]) > LENGTH_CHANGE_FRACTION * reach:
            out.append(f"{name} by {delta[k] * 1e3:+.1f} mm ({abs(delta[k]) / reach:.0%} of the {reach:.2f} m reach)")
        elif unit in ("rad", "1") and abs(delta[k]) > ANGLE_CHANGE_RAD:
            out.append(f"{name} by {np.degrees(delta[k]):+.1f} deg")
    return out


def check_changes(model: KinematicModel, params: npt.ArrayLike, start: npt.ArrayLike, free: npt.ArrayLike) -> None:
    """Raise ImplausibleDataError when `implausible_changes` finds any."""
    changes = implausible_changes(model, params, start, free)
    if changes:
        raise ImplausibleDataError(
            f"the identified robot differs from the nominal one more than a calibration can: {'; '.join(changes[:4])}"
            f"{f' (and {len(changes) - 4} more)' if len(changes) > 4 else ''}. The nominal robot is probably not "
            "this one, or the joint readings are in another order, sign or zero; if the change is real (a modified "
            "robot), allow it (--allow-large-changes)")
