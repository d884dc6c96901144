"""Stereo calibration: two cameras and T_camera_camera2 by one bundle over both cameras' views.

Both cameras see the same board in every view (cv2.stereoCalibrate's convention). Each camera is first
calibrated alone (`calibrate`), T_camera2_camera starts from the chordal mean over the views of
T_camera2_board T_camera_board^-1, then one bundle refines both cameras' intrinsics, the rig transform and every
view's T_camera_board together (`_bundle.solve_bundle` with two cameras: camera 2 sees view v through
T_camera2_camera T_camera_board_v). method="opencv" runs cv2.stereoCalibrateExtended from the same single-camera
starts, as the reference; its uncertainty is evaluated with the same Jacobian.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from calib.camera._bundle import (
    Block,
    BundleSolution,
    CameraCalibration,
    calibrate,
    calibration_from_solution,
    check_observations,
    parameterize,
    pose_matrix,
    pose_vector,
    solve_bundle,
)
from calib.camera._model import CameraError
from calib.camera._opencv import opencv_flags

Array = npt.NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class StereoCalibration:
    """A calibrated stereo rig.

    Attributes:
        camera: the first camera's calibration; its Ts_camera_board are the views' poses in camera 1.
        camera2: the second camera's; its Ts_camera_board are the same views' poses in camera 2.
        T_camera_camera2: (4, 4) pose of camera 2 in camera 1's frame, metres.
        T_std: (6,) 1-sigma of T_camera_camera2: translation (m), then rotation vector (rad), in camera 1's
            frame.
        rms_px: RMS reprojection error over both cameras' points, px.
        method: "nonlinear" or "opencv".
    """

    camera: CameraCalibration
    camera2: CameraCalibration
    T_camera_camera2: Array
    T_std: Array
    rms_px: float
    method: str


def stereo_calibrate(object_points: Sequence[npt.ArrayLike], image_points: Sequence[npt.ArrayLike],
                     image_points2: Sequence[npt.ArrayLike], image_size_px: Sequence[int],
                     image_size2_px: Sequence[int] | None = None, *, model: str = "opencv5",
                     names: Sequence[str] | None = None, fix: Collection[str] = ("skew",),
                     method: str = "nonlinear") -> StereoCalibration:
    """Calibrate two cameras and their relative pose from synchronized views of a board.

    Args:
        object_points: per view (M_i, 3) board points, metres, board frame.
        image_points: per view (M_i, 2) pixels in camera 1; image_points2: the same points in camera 2.
        image_size_px: camera 1's (width, height); image_size2_px: camera 2's (default the same).
        model: the distortion model of both cameras.
        names: per view its name (for example the first camera's image file name).
        fix: parameters held in both cameras (see `calibrate`).
        method: "nonlinear" (the joint bundle) or "opencv" (cv2.stereoCalibrateExtended).

    Raises:
        DegenerateViewsError: either camera's views are degenerate (see `calibrate`).
        CameraError: malformed input, or the two cameras' point lists differ.
    """
    P, q1, view_names = check_observations(object_points, image_points, names)
    P2, q2, _ = check_observations(object_points, image_points2, names)
    size2 = tuple(image_size2_px) if image_size2_px is not None else tuple(image_size_px)
    if method not in ("nonlinear", "opencv"):
        raise CameraError(f"unknown stereo method {method!r}; use 'nonlinear' or 'opencv'")
    cal1 = calibrate(P, q1, image_size_px, model=model, names=view_names, fix=fix)
    cal2 = calibrate(P2, q2, size2, model=model, names=view_names, fix=fix)
    T21 = _mean_pose(cal2.Ts_camera_board @ np.linalg.inv(cal1.Ts_camera_board))
    params = [parameterize(cal1.camera, fix), parameterize(cal2.camera, fix)]
    blocks = [Block(c, v, Pv, qv) for v, (Pv, a, b) in enumerate(zip(P, q1, q2, strict=True))
              for c, qv in ((0, a), (1, b))]
    if method == "opencv":
        flags = opencv_flags(model, fix) | cv2.CALIB_USE_INTRINSIC_GUESS
        out = cv2.stereoCalibrateExtended(
            [p.astype(np.float32) for p in P], [x.astype(np.float32) for x in q1], [x.astype(np.float32) for x in q2],
            np.array(cal1.camera.K), np.array(cal1.camera.dist), np.array(cal2.camera.K), np.array(cal2.camera.dist),
            tuple(int(s) for s in image_size_px), T21[:3, :3].copy(), T21[:3, 3].copy(), flags=flags,
            criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15))
        _, K1, d1, K2, d2, R, t = out[:7]
        rvecs, tvecs = out[9], out[10]
        cam1 = cal1.camera.with_intrinsics(np.concatenate([[K1[0, 0], K1[1, 1], K1[0, 2], K1[1, 2], 0.0],
                                                           np.asarray(d1).ravel()[: len(cal1.camera.dist)]]))
        cam2 = cal2.camera.with_intrinsics(np.concatenate([[K2[0, 0], K2[1, 1], K2[0, 2], K2[1, 2], 0.0],
                                                           np.asarray(d2).ravel()[: len(cal2.camera.dist)]]))
        T21 = np.eye(4)
        T21[:3, :3] = R
        T21[:3, 3] = np.asarray(t).ravel()
        Ts = np.array([pose_matrix(np.concatenate([np.ravel(r), np.ravel(tv)])) for r, tv in zip(rvecs, tvecs,
                                                                                                strict=True)])
        params = [parameterize(cam1, fix), parameterize(cam2, fix)]
        sol = solve_bundle(blocks, params, np.array([np.eye(4), T21]), Ts, optimize=False)
    else:
        sol = solve_bundle(blocks, params, np.array([np.eye(4), T21]), cal1.Ts_camera_board)
    return _result(sol, blocks, view_names, method)


def _result(sol: BundleSolution, blocks: Sequence[Block], names: tuple[str, ...], method: str) -> StereoCalibration:
    def one(c: int) -> CameraCalibration:
        res = tuple(r for b, r in zip(blocks, sol.residuals, strict=True) if b.camera == c)
        return calibration_from_solution(sol, names, method=method, camera=c, residuals=res)

    T21 = sol.Ts_rig[1]
    T12 = np.linalg.inv(T21)
    rig = sol.layout[sol.n_cam]
    # T_camera_camera2 = T21^-1: propagate the rig covariance through the inverse by central differences.
    x = pose_vector(T21)
    J = np.zeros((6, 6))
    for i in range(6):
        h = np.zeros(6)
        h[i] = 1e-7
        J[:, i] = (_pose_delta(np.linalg.inv(pose_matrix(x + h)), T12)
                   - _pose_delta(np.linalg.inv(pose_matrix(x - h)), T12)) / 2e-7
    cov = J @ sol.covariance[rig, rig] @ J.T
    all_res = np.concatenate([np.sum(r**2, axis=1) for r in sol.residuals])
    return StereoCalibration(one(0), one(1), T12, np.sqrt(np.maximum(np.diag(cov), 0.0)),
                             float(np.sqrt(np.mean(all_res))), method)


def _pose_delta(T: npt.ArrayLike, T0: Array) -> Array:
    """[t - t0, rotation vector of R R0^T] (6,)."""
    T = np.asarray(T, dtype=np.float64)
    return np.concatenate([T[:3, 3] - T0[:3, 3], pose_vector(T @ np.linalg.inv(T0))[:3]])


def _mean_pose(Ts: Array) -> Array:
    """Chordal mean of poses (V, 4, 4): the rotation nearest the mean matrix, the mean translation."""
    U, _, Vt = np.linalg.svd(Ts[:, :3, :3].mean(axis=0))
    T = np.eye(4)
    T[:3, :3] = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    T[:3, 3] = Ts[:, :3, 3].mean(axis=0)
    return T
