"""Closed-form initial BASE and TOOL from the data, so that no hand-entered guess is needed.

With the nominal robot F(q) (base link to its tool link), measured poses satisfy, up to the kinematic
errors, T_i = X F(q_i) Y with X = T_world_base and Y the measured frame on the tool link.

- Poses: relative motions cancel Y: T_i T_j^-1 = X (F_i F_j^-1) X^-1, so the rotation axes of the
  measured and the nominal relative motions are related by R_X (an AX = XB problem, solved for R_X by
  the SVD point-set fit of the rotation vectors); R_Y is the projected mean of (R_X R_Fi)^T R_Ti, and
  the translations of X and Y follow from one linear least-squares problem.
- Positions: p_i = R_X (R_Fi y + p_Fi) + p_X. The point-set fit (Kabsch) of F's tool points to the
  measured points gives X for a guessed y, the linear problem then gives y; a few alternations settle.
- A hand/eye solution (handeye.json) gives X and Y directly (`initial_from_hand_eye`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.errors import CalibrationError

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class BaseToolGuess:
    """Initial BASE and TOOL.

    Attributes:
        T_world_base: (4, 4) the robot base (the nominal model's world) in the measurement frame.
        T_tool_measured: (4, 4) the measured frame in the nominal model's tool frame.
        rms_m: position RMS of the fit over the rows used, m.
        method: how it was found.
        source: "data" (a closed form from the measurements) or "handeye" (a hand/eye solution).
    """

    T_world_base: Array
    T_tool_measured: Array
    rms_m: float
    method: str
    source: str = "data"


def kabsch(src: npt.ArrayLike, dst: npt.ArrayLike) -> tuple[Array, Array]:
    """The rigid (R, t) minimising sum |R src_i + t - dst_i|^2 (SVD point-set fit)."""
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    R = _project_rotation((dst - cd).T @ (src - cs))
    return R, cd - R @ cs


#: Known points within this of one line (m) do not fix a frame's rotation about it.
COLLINEAR_M = 1e-6


def frames_from_points(tool_points: npt.ArrayLike, points: npt.ArrayLike) -> Array | None:
    """(N, 4, 4) the measured frame of each row of a points measurement, by the point-set fit (Kabsch) of
    the known points (k, 3) in that frame to their measured world positions (N, k, 3); NaN rows stay NaN.
    None when the known points do not fix a frame (fewer than three, or within COLLINEAR_M of one line)."""
    src = np.asarray(tool_points, dtype=np.float64)
    dst = np.asarray(points, dtype=np.float64)
    if src.ndim != 2 or src.shape[0] < 3:
        return None
    if not np.linalg.svd(src - src.mean(axis=0), compute_uv=False)[1] > COLLINEAR_M:
        return None
    out = np.full((len(dst), 4, 4), np.nan)
    for i in np.flatnonzero(np.all(np.isfinite(dst), axis=(1, 2))):
        R, t = kabsch(src, dst[i])
        out[i] = np.eye(4)
        out[i, :3, :3], out[i, :3, 3] = R, t
    return out


def _project_rotation(M: Array) -> Array:
    U, _, Vt = np.linalg.svd(M)
    return U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0]) @ Vt


def _check_spread(points: Array, what: str) -> None:
    s = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    if s.size < 2 or s[1] < 1e-6 * max(s[0], 1e-12) or s[0] < 1e-9:
        raise CalibrationError(
            f"the {what} are all (nearly) on one line or one point, so the base cannot be placed; measure "
            "configurations that move the tool in at least two directions")


def initial_from_positions(F: Array, p_meas: Array, *, iterations: int = 60) -> BaseToolGuess:
    """BASE and a tool point from measured positions p_meas (N, 3) and nominal poses F (N, 4, 4)."""
    if F.shape[0] < 3:
        raise CalibrationError(f"at least 3 measured positions are needed to place the base, got {F.shape[0]}")
    _check_spread(p_meas, "measured positions")
    y = np.zeros(3)
    R_X, t_X = np.eye(3), np.zeros(3)
    for _ in range(iterations):
        src = np.einsum("nij,j->ni", F[:, :3, :3], y) + F[:, :3, 3]
        R_X, t_X = kabsch(src, p_meas)
        # p_i - R_X p_Fi = t_X + R_X R_Fi y: linear in (t_X, y).
        A = np.concatenate([np.tile(np.eye(3), (F.shape[0], 1)),
                            (R_X @ F[:, :3, :3]).reshape(-1, 3)], axis=1)
        b = (p_meas - F[:, :3, 3] @ R_X.T).reshape(-1)
        sol = np.linalg.lstsq(A, b, rcond=None)[0]
        if np.linalg.norm(sol[3:] - y) < 1e-12:
            y = sol[3:]
            break
        y = sol[3:]
    pred = (np.einsum("nij,j->ni", F[:, :3, :3], y) + F[:, :3, 3]) @ R_X.T + t_X
    rms = float(np.sqrt(np.mean(np.sum((pred - p_meas) ** 2, axis=1))))
    return BaseToolGuess(se3.make_transform(R_X, t_X), se3.make_transform(np.eye(3), y), rms,
                         "point-set fit of the measured positions (Kabsch, alternating with the tool point)")


def initial_from_poses(F: Array, T_meas: Array) -> BaseToolGuess:
    """BASE and TOOL from measured poses T_meas (N, 4, 4) and nominal poses F (N, 4, 4)."""
    n = F.shape[0]
    if n < 2:
        raise CalibrationError(f"at least 2 measured poses are needed to place the base and tool, got {n}")
    # Rotation vectors of relative motions from the first pose (and between consecutive poses).
    i, j = np.array([(0, j) for j in range(1, n)] + [(j, j + 1) for j in range(1, n - 1)]).T
    a = se3.rotation_log(T_meas[i, :3, :3] @ np.swapaxes(T_meas[j, :3, :3], 1, 2))
    b = se3.rotation_log(F[i, :3, :3] @ np.swapaxes(F[j, :3, :3], 1, 2))
    big = np.linalg.norm(b, axis=1) > 0.05
    if big.sum() < 2 or np.linalg.svd(b[big], compute_uv=False)[1] < 0.05:
        # Relative rotations too small or all about one axis: the rotation of X is not determined by them.
        guess = initial_from_positions(F, T_meas[:, :3, 3])
        R_X = guess.T_world_base[:3, :3]
        method = "point-set fit of the measured positions (relative rotations too small for the axis fit)"
    else:
        R_X = _project_rotation(a[big].T @ b[big])
        method = "relative-motion rotation axes (AX = XB), then linear least squares for the translations"
    R_Y = _project_rotation(np.sum(np.einsum("nji,jk->nik", F[:, :3, :3], R_X.T) @ T_meas[:, :3, :3], axis=0))
    # p_Ti - R_X p_Fi = t_X + R_X R_Fi t_Y
    A = np.concatenate([np.tile(np.eye(3), (n, 1)), (R_X @ F[:, :3, :3]).reshape(-1, 3)], axis=1)
    rhs = (T_meas[:, :3, 3] - F[:, :3, 3] @ R_X.T).reshape(-1)
    sol = np.linalg.lstsq(A, rhs, rcond=None)[0]
    X = se3.make_transform(R_X, sol[:3])
    Y = se3.make_transform(R_Y, sol[3:])
    pred = X @ F @ Y
    rms = float(np.sqrt(np.mean(np.sum((pred[:, :3, 3] - T_meas[:, :3, 3]) ** 2, axis=1))))
    return BaseToolGuess(X, Y, rms, method)


def _rigid(value: Any, name: str) -> Array:
    try:
        T = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        T = np.zeros(0)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)) or np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-9 or \
            np.abs(T[:3, :3].T @ T[:3, :3] - np.eye(3)).max() > 1e-6:
        raise CalibrationError(f"handeye.json: {name} is not a 4x4 rigid transform; give the file robocal "
                               "handeye --out wrote")
    return T


def initial_from_hand_eye(handeye: Mapping[str, Any], F_model: Array, F_robot: Array, T_meas: Array, *,
                          mount: str | None = None) -> BaseToolGuess:
    """BASE and TOOL from a hand/eye solution (handeye.json, DESIGN.md 4a) instead of from the data.

    The cell's world and measured frames are the mount's (DESIGN.md 4a): eye-in-hand (mount hand) world =
    target, measured = camera, so T_world_base = T_base_target^-1 and T_flange_measured = T_flange_camera;
    eye-to-hand (mount fixed) world = camera, measured = target, so T_world_base = T_base_camera^-1 and
    T_flange_measured = T_flange_target. Hand/eye's flange is the robot's tool link (`F_robot`); the model's
    nominal forward kinematics is the same robot in its own base and tool frames, F_model = P F_robot Q
    (constant P, Q, found exactly from the rows: calib.handeye's frames_between), so the guess is
    T_world_base P^-1 and Q^-1 T_flange_measured.

    Args:
        handeye: the handeye.json object.
        F_model: (N, 4, 4) the model's nominal forward kinematics at the rows.
        F_robot: (N, 4, 4) the robot's base link to tool link (the cell's robot) at the same rows.
        T_meas: (N, 4, 4) the measured poses of the rows (for the guess's position RMS).
        mount: the cell's mount ("hand", "fixed") where it says, checked against the setup.

    Raises:
        CalibrationError: not a handeye.json, a setup that contradicts the mount, malformed transforms.
    """
    from calib.handeye._cell import SETUP_OF_MOUNT, frames_between
    from calib.handeye._data import SETUPS
    from calib.handeye._solve import FORMAT

    setup = handeye.get("setup")
    if handeye.get("format") != FORMAT or setup not in SETUPS:
        raise CalibrationError("handeye.json: not a robocal hand/eye result (format robocal-handeye/1 with setup "
                               "eye-in-hand or eye-to-hand); give the file robocal handeye --out wrote")
    if mount in SETUP_OF_MOUNT and SETUP_OF_MOUNT[mount] != setup:
        raise CalibrationError(f"handeye.json solves {setup}, but the cell's camera is "
                               f"{'on the hand' if mount == 'hand' else 'fixed'} (mount {mount!r}); give the "
                               "hand/eye result of this cell")
    x_name, y_name = SETUPS[setup]
    T_flange_measured = _rigid(handeye.get(x_name), x_name)
    T_world_base = se3.inverse(_rigid(handeye.get(y_name), y_name))
    frames = frames_between(F_model, F_robot)
    if frames is None:
        raise CalibrationError("the model is not the cell's robot in other frames; cannot place handeye.json's "
                               "base and tool in it")
    P, Q = frames
    X, Y = T_world_base @ se3.inverse(P), se3.inverse(Q) @ T_flange_measured
    pred = X @ F_model @ Y
    rms = float(np.sqrt(np.mean(np.sum((pred[:, :3, 3] - T_meas[:, :3, 3]) ** 2, axis=1))))
    return BaseToolGuess(X, Y, rms, f"hand/eye solution ({setup}, method {handeye.get('method')})", "handeye")
