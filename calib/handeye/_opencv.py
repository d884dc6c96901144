"""OpenCV's hand/eye solvers as references: the one place that converts to OpenCV's argument conventions.

cv2.calibrateHandEye(R/t_gripper2base, R/t_target2cam) returns cam2gripper; gripper2base is T_base_flange,
target2cam is T_camera_target, cam2gripper is T_flange_camera. Eye-to-hand passes base2gripper (T_flange_base)
in place of gripper2base, and the "cam2gripper" it returns is then T_base_camera: T_flange_base_i T_base_camera
T_camera_target_i = T_flange_target is the same equation with the robot's poses inverted.

cv2.calibrateRobotWorldHandEye(R/t_world2cam, R/t_base2gripper) solves world2cam_i base2world = gripper2cam
base2gripper_i. Eye-in-hand, with the target as OpenCV's world: world2cam = T_camera_target, base2gripper =
T_flange_base, and it returns base2world = T_target_base, gripper2cam = T_camera_flange. Eye-to-hand:
T_camera_target_i T_target_flange = T_camera_base T_base_flange_i, so base2gripper is T_base_flange (not
inverted), base2world = T_target_flange and gripper2cam = T_camera_base.

OpenCV's TSAI logs a failure and returns R = I, t = 0 when the motions rotate too little: that output is
reported as a failure here, never as an answer.
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from calib import se3
from calib.handeye._axxb import mean_transform, project_rotation, y_from_x
from calib.handeye._data import HandEyeData, HandEyeError, ab_from_setup, check_setup

Array = npt.NDArray[np.float64]

HAND_EYE_METHODS = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
ROBOT_WORLD_METHODS = {"shah": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH, "li": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI}


class OpenCVFailure(HandEyeError):
    """An OpenCV solver returned no answer (NaN, or TSAI's identity for motions it found uninformative)."""


class _QuietOpenCV:
    """Silence OpenCV's own log (TSAI's "calibration failed" line) while a solver runs: the failure is
    reported as an OpenCVFailure instead."""

    def __enter__(self) -> None:
        self.level = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)

    def __exit__(self, *exc: object) -> None:
        cv2.utils.logging.setLogLevel(self.level)


def _split(Ts: Array) -> tuple[list[Array], list[Array]]:
    # OpenCV's Python binding wants (3, 1) translations; (3,) trips a gemm assertion (notes 3.1).
    return ([project_rotation(T[:3, :3]) for T in Ts], [T[:3, 3].reshape(3, 1).copy() for T in Ts])


def opencv_hand_eye(data: HandEyeData, setup: str, method: str) -> tuple[Array, Array]:
    """(X, Y) of the setup (SETUPS order) by cv2.calibrateHandEye's `method`.

    Raises:
        OpenCVFailure: NaN, or TSAI's silent identity.
    """
    check_setup(setup)
    robot = data.Ts_base_flange if setup == "eye-in-hand" else se3.inverse(data.Ts_base_flange)
    R_g, t_g = _split(robot)
    R_c, t_c = _split(data.Ts_camera_target)
    try:
        with _QuietOpenCV():
            R, t = cv2.calibrateHandEye(R_g, t_g, R_c, t_c, method=HAND_EYE_METHODS[method])
    except cv2.error as exc:
        raise OpenCVFailure(f"OpenCV {method.upper()} failed: {str(exc).strip().splitlines()[-1]}") from None
    T = se3.make_transform(np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64).ravel())
    if not np.all(np.isfinite(T)):
        raise OpenCVFailure(f"OpenCV {method.upper()} returned NaN")
    if method == "tsai" and np.allclose(T, np.eye(4), atol=0.0, rtol=0.0):
        raise OpenCVFailure("OpenCV TSAI found the motions not informative (it returns the identity then): "
                            "include larger rotations")
    A, B = ab_from_setup(data, setup)
    if setup == "eye-in-hand":  # T is T_flange_camera = X
        return T, y_from_x(A, B, T)
    return mean_transform(se3.inverse(A) @ T @ B), T  # T is T_base_camera = Y; X is the mean of A_i^-1 Y B_i


def opencv_robot_world(data: HandEyeData, setup: str, method: str) -> tuple[Array, Array]:
    """(X, Y) of the setup by cv2.calibrateRobotWorldHandEye's `method` (shah or li)."""
    check_setup(setup)
    robot = se3.inverse(data.Ts_base_flange) if setup == "eye-in-hand" else data.Ts_base_flange
    R_w, t_w = _split(data.Ts_camera_target)
    R_b, t_b = _split(robot)
    try:
        with _QuietOpenCV():
            R1, t1, R2, t2 = cv2.calibrateRobotWorldHandEye(R_w, t_w, R_b, t_b, method=ROBOT_WORLD_METHODS[method])
    except cv2.error as exc:
        raise OpenCVFailure(f"OpenCV {method.upper()} failed: {str(exc).strip().splitlines()[-1]}") from None
    base2world = se3.make_transform(np.asarray(R1, dtype=np.float64), np.asarray(t1, dtype=np.float64).ravel())
    gripper2cam = se3.make_transform(np.asarray(R2, dtype=np.float64), np.asarray(t2, dtype=np.float64).ravel())
    if not (np.all(np.isfinite(base2world)) and np.all(np.isfinite(gripper2cam))):
        raise OpenCVFailure(f"OpenCV {method.upper()} returned NaN")
    if setup == "eye-in-hand":  # T_target_base, T_camera_flange
        return se3.inverse(gripper2cam), se3.inverse(base2world)
    return se3.inverse(base2world), se3.inverse(gripper2cam)  # T_target_flange, T_camera_base
