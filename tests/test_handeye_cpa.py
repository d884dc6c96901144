"""Book chapter 4 section IV: joint n's axis in the camera frame by circle point analysis (with the notes'
fix for points at different axial positions) and by the monocular two-view method, the tool frame from axes
n and n-1, cross-checked with the hand/eye solution on a simulated PUMA 560 with a hand camera."""

from __future__ import annotations

import numpy as np
import pytest

from calib import se3
from calib.handeye import HandEyeData, HandEyeError, calibrate_hand_eye
from calib.handeye._cpa import axis_from_two_views, circle_point_analysis, tool_frame_from_axes
from calib.handeye._motions import axis_angle
from calib.handeye._simulate import noisy_camera
from calib.models.robots import robot

MODEL = robot("puma560-dh").nominal()
#: The camera on the flange (T_flange_camera) and the world points it watches.
X = se3.make_transform(se3.axis_angle_rotation(np.array([0.6, 0.0, 0.8]), 0.4)[:3, :3], [0.03, -0.05, 0.08])


def _screw_axis(q: np.ndarray, joint: int, dq: float) -> tuple[np.ndarray, np.ndarray]:
    """Joint `joint`'s axis (direction, point) in the camera frame at q, from the model's forward kinematics."""
    q2 = q.copy()
    q2[joint] += dq
    T = se3.inverse(MODEL.fk(None, q) @ X) @ MODEL.fk(None, q2) @ X  # T_camera1_camera2
    k, angle = axis_angle(T[:3, :3])
    p = np.linalg.lstsq(np.eye(3) - T[:3, :3], T[:3, 3] - (T[:3, 3] @ k) * k, rcond=None)[0]
    return k * np.sign(dq) * np.sign(angle), p


def _trajectories(q: np.ndarray, joint: int, angles: np.ndarray, points_world: np.ndarray,
                  rng: np.random.Generator, noise_m: float) -> list[np.ndarray]:
    qs = np.tile(q, (len(angles), 1))
    qs[:, joint] += angles
    T_camera_world = se3.inverse(MODEL.fk(None, qs) @ X)
    return [np.einsum("nij,j->ni", T_camera_world[:, :3, :3], p) + T_camera_world[:, :3, 3]
            + rng.normal(0, noise_m, (len(angles), 3)) for p in points_world]


def test_circle_point_analysis_and_two_views_find_joint_6() -> None:
    rng = np.random.default_rng(0)
    q = np.array([0.3, -0.8, 0.9, 0.4, 0.7, 0.2])
    points = (MODEL.fk(None, q) @ X)[:3, 3] + np.array([[0.05, 0.02, 0.3], [-0.04, 0.03, 0.35], [0.0, -0.05, 0.25]])
    k_true, p_true = _screw_axis(q, 5, 0.5)
    # Noise-free: exact, with the joint's sense from dq > 0; three points at different axial positions.
    axis = circle_point_analysis(_trajectories(q, 5, np.linspace(0, 1.5, 12), points, rng, 0.0), dq_sign=1.0)
    assert axis.direction @ k_true == pytest.approx(1.0, abs=1e-12)
    assert axis.distance_to(p_true) < 1e-12 and axis.plane_rms_m < 1e-12
    # With 0.05 mm point noise the axis stays within a few tenths of a mrad and 0.1 mm.
    noisy = circle_point_analysis(_trajectories(q, 5, np.linspace(0, 1.5, 12), points, rng, 5e-5), dq_sign=1.0)
    assert np.arccos(min(noisy.direction @ k_true, 1.0)) < 1e-3 and noisy.distance_to(p_true) < 2e-4
    # The monocular two-view method: the board seen before and after joint 6 turns by 120 deg.
    T_camera_board = [se3.inverse(MODEL.fk(None, q + np.eye(6)[5] * a) @ X) @ se3.translation(points[0])
                      for a in (0.0, np.deg2rad(120.0))]
    two = axis_from_two_views(*T_camera_board, dq_rad=np.deg2rad(120.0))
    assert two.direction @ k_true == pytest.approx(1.0, abs=1e-12) and two.distance_to(p_true) < 1e-12
    with pytest.raises(HandEyeError, match="differ by 0.57 deg only"):
        axis_from_two_views(T_camera_board[0], se3.rot_z(0.01) @ T_camera_board[0])


def test_tool_frame_from_joints_5_and_6() -> None:
    rng = np.random.default_rng(1)
    q = np.array([0.1, -0.6, 0.5, -0.3, 0.9, 0.4])
    points = (MODEL.fk(None, q) @ X)[:3, 3] + rng.uniform(-0.05, 0.05, (3, 3)) + [0, 0, 0.3]
    a6 = circle_point_analysis(_trajectories(q, 5, np.linspace(0, 1.2, 10), points, rng, 0.0), dq_sign=1.0)
    a5 = circle_point_analysis(_trajectories(q, 4, np.linspace(0, 0.6, 10), points, rng, 0.0), dq_sign=1.0)
    T = tool_frame_from_axes(a6, a5)
    R = T[:3, :3]
    assert np.abs(R.T @ R - np.eye(3)).max() < 1e-12 and np.linalg.det(R) == pytest.approx(1.0)
    assert R[:, 2] @ a6.direction == pytest.approx(1.0) and abs(R[:, 1] @ a5.direction) < 1e-12
    # The PUMA's wrist axes 5 and 6 intersect: the origin lies on both.
    assert a6.distance_to(T[:3, 3]) < 1e-9 and a5.distance_to(T[:3, 3]) < 1e-9
    with pytest.raises(HandEyeError, match="parallel"):
        tool_frame_from_axes(a6, a6)


def test_cross_check_with_the_hand_eye_solution() -> None:
    # Hand/eye from 12 random PUMA poses with 0.2 mm / 0.5 mrad camera noise predicts joint 6's axis in the
    # camera frame (the flange's z is joint 6's axis in Table 10.4.1); CPA measures it with 0.05 mm point
    # noise. They agree within the hand/eye answer's predicted std (4 sigma) plus the CPA noise.
    rng = np.random.default_rng(2)
    lim = MODEL.joint_limits
    qs = rng.uniform(0.6 * lim[:, 0], 0.6 * lim[:, 1], (12, 6))
    F = MODEL.fk(None, qs)
    Y = se3.translation([0.4, 0.3, -0.5])  # T_base_target
    data = HandEyeData(tuple(f"p{i}" for i in range(12)), F, se3.inverse(F @ X) @ Y)
    result = calibrate_hand_eye(noisy_camera(data, 0.2e-3, 0.5e-3, rng), "eye-in-hand")
    R_X, p_X = result.X[:3, :3], result.X[:3, 3]
    k_pred = R_X.T @ np.array([0.0, 0.0, 1.0])
    origin_pred = -R_X.T @ p_X  # the flange origin, on joint 6's axis, in the camera frame
    q = qs[0]
    points = (F[0] @ X)[:3, 3] + np.array([[0.05, 0.02, 0.3], [-0.04, 0.03, 0.35], [0.0, -0.05, 0.25]])
    axis = circle_point_analysis(_trajectories(q, 5, np.linspace(0, 1.5, 12), points, rng, 5e-5), dq_sign=1.0)
    std = result.std[:6]
    angle = np.arccos(min(abs(axis.direction @ k_pred), 1.0))
    assert angle < 4 * np.linalg.norm(std[3:]) + 1e-3
    assert axis.distance_to(origin_pred) < 4 * np.linalg.norm(std[:3]) + 2e-4
