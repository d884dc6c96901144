"""Simulated hand/eye poses and the noise of the book's studies (Table 8.5.1 Types I-III) and per-axis camera
noise, for tests, benchmarks and the 'more poses' prediction."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from calib import se3
from calib.handeye._axxb import project_rotation
from calib.handeye._data import HandEyeData, check_setup

Array = npt.NDArray[np.float64]

#: Table 8.5.1 (book ch. 8): uniform half-widths of position (m), robot Euler angle (rad) and camera rotation
#: element noise. Type III has no camera orientation noise.
TABLE_8_5_1 = {"I": (0.25e-3, 0.5e-3, 0.5e-3), "II": (1.0e-3, 2.5e-3, 2.5e-3), "III": (1.0e-3, 2.5e-3, 0.0)}


@dataclass(frozen=True)
class SimulatedHandEye:
    """Noise-free poses with their truth.

    Attributes:
        setup: eye-in-hand or eye-to-hand.
        X, Y: (4, 4) the true unknowns (calib.handeye.SETUPS order).
        data: the poses.
    """

    setup: str
    X: Array
    Y: Array
    data: HandEyeData


def _random_rotation(rng: np.random.Generator, max_angle_rad: float) -> Array:
    axis = rng.normal(size=3)
    return se3.axis_angle_rotation(axis / np.linalg.norm(axis), rng.uniform(0.0, max_angle_rad))[:3, :3]


def random_hand_eye(rng: np.random.Generator, setup: str, n: int, *, max_angle_deg: float = 60.0) -> SimulatedHandEye:
    """n stations: flange at [0.6, 0, 0.4] +- 0.2 m turned up to max_angle_deg about random axes from looking
    down (the station protocol P3 of notes ch07-08 3.3); eye-in-hand: a camera within 0.1 m of the flange and
    a target near [0.6, 0, 0]; eye-to-hand: a target within 0.1 m of the flange and a camera about 1 m away."""
    check_setup(setup)
    down = se3.rot_x(np.pi)[:3, :3]
    Rs = np.array([_random_rotation(rng, np.deg2rad(max_angle_deg)) @ down for _ in range(n)])
    ps = np.array([0.6, 0.0, 0.4]) + rng.uniform(-0.2, 0.2, size=(n, 3))
    Ts_base_flange = se3.make_transform(Rs, ps)
    X = se3.make_transform(_random_rotation(rng, np.pi), rng.uniform(-0.1, 0.1, 3))
    if setup == "eye-in-hand":
        Y = se3.make_transform(_random_rotation(rng, np.pi), np.array([0.6, 0.0, 0.0]) + rng.uniform(-0.1, 0.1, 3))
        Ts_camera_target = se3.inverse(Ts_base_flange @ X) @ Y
    else:
        Y = se3.make_transform(_random_rotation(rng, np.pi), np.array([1.4, 0.3, 0.8]) + rng.uniform(-0.1, 0.1, 3))
        Ts_camera_target = se3.inverse(Y) @ Ts_base_flange @ X
    ids = tuple(f"p{i:03d}" for i in range(n))
    return SimulatedHandEye(setup, X, Y, HandEyeData(ids, Ts_base_flange, Ts_camera_target))


def noisy_table_8_5_1(data: HandEyeData, kind: str, rng: np.random.Generator) -> HandEyeData:
    """The poses with Table 8.5.1 noise of Type I, II or III: uniform on the flange positions and ZYX Euler
    angles, on the camera positions and on the camera rotation's nine elements (then projected onto SO(3),
    as any pose file holds a rotation)."""
    a, b, c = TABLE_8_5_1[kind]
    F = data.Ts_base_flange.copy()
    C = data.Ts_camera_target.copy()
    for i in range(data.n):
        zyx = Rotation.from_matrix(F[i, :3, :3]).as_euler("ZYX") + rng.uniform(-b, b, 3)
        F[i, :3, :3] = Rotation.from_euler("ZYX", zyx).as_matrix()
        F[i, :3, 3] += rng.uniform(-a, a, 3)
        C[i, :3, 3] += rng.uniform(-a, a, 3)
        if c:
            C[i, :3, :3] = project_rotation(C[i, :3, :3] + rng.uniform(-c, c, (3, 3)))
    return HandEyeData(data.ids, F, C)


def table_8_5_1_covariances(data: HandEyeData, kind: str) -> tuple[Array, Array]:
    """The covariances of noisy_table_8_5_1's noise at data's (noise-free) poses: ((N, 6, 6) of each
    T_base_flange in the base frame, (N, 6, 6) of each T_camera_target in the camera frame), [dp; dtheta].

    Uniform on [-h, h] has variance h^2 / 3. ZYX Euler angle noise turns the flange about z, then about the
    once-turned y, then about the twice-turned x: dtheta = E [dz; dy; dx] with E's columns those axes in the base
    frame, so cov = E E^T b^2 / 3 (anisotropic and pose-dependent). Noise e on the nine elements of R, projected
    back onto SO(3), turns it by the skew part of e R^T, whose three components have variance c^2 / 3 / 2.
    """
    a, b, c = TABLE_8_5_1[kind]
    cov_A = np.zeros((data.n, 6, 6))
    cov_C = np.zeros((data.n, 6, 6))
    for i, F in enumerate(data.Ts_base_flange):
        z, y, _ = Rotation.from_matrix(F[:3, :3]).as_euler("ZYX")
        Rz, Ry = se3.rot_z(z)[:3, :3], se3.rot_y(y)[:3, :3]
        E = np.stack([[0.0, 0.0, 1.0], Rz[:, 1], (Rz @ Ry)[:, 0]], axis=1)
        cov_A[i, :3, :3] = cov_C[i, :3, :3] = a * a / 3.0 * np.eye(3)
        cov_A[i, 3:, 3:] = E @ E.T * b * b / 3.0
        cov_C[i, 3:, 3:] = c * c / 6.0 * np.eye(3)
    return cov_A, cov_C


def noisy_camera(data: HandEyeData, position_m: float, orientation_rad: float, rng: np.random.Generator) -> HandEyeData:
    """The camera poses perturbed per axis by N(0, sigma^2): p' = p + dp, R' = exp(dtheta) R (camera frame)."""
    C = data.Ts_camera_target.copy()
    for i in range(data.n):
        dtheta = rng.normal(0.0, orientation_rad, 3)
        C[i, :3, :3] = Rotation.from_rotvec(dtheta).as_matrix() @ C[i, :3, :3]
        C[i, :3, 3] += rng.normal(0.0, position_m, 3)
    return HandEyeData(data.ids, data.Ts_base_flange, C)
