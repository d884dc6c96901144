"""Relative motions between poses (book chapter 8's A X = X B) and their rotation axes and angles."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from calib import se3

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Motions:
    """Relative motions between pose pairs (i, j), i < j.

    Attributes:
        pairs: (M, 2) pose indices (i, j).
        A: (M, 4, 4) A_i^-1 A_j, the hand motion (T_flange_i_flange_j).
        B: (M, 4, 4) B_i^-1 B_j, the sensor motion (eye-in-hand: T_camera_i_camera_j).
        angle_a, angle_b: (M,) rotation angles in [0, pi] (rad); equal for consistent data (Lemma 8.3.2).
        axis_a, axis_b: (M, 3) unit rotation axes (arbitrary for a zero angle).
    """

    pairs: npt.NDArray[np.int64]
    A: Array
    B: Array
    angle_a: Array
    angle_b: Array
    axis_a: Array
    axis_b: Array


def all_pairs(n: int) -> npt.NDArray[np.int64]:
    """(n(n-1)/2, 2) every pair (i, j), i < j (what cv2.calibrateHandEye forms internally)."""
    i, j = np.triu_indices(n, k=1)
    return np.stack([i, j], axis=1).astype(np.int64)


def axis_angle(R: npt.ArrayLike) -> tuple[Array, Array]:
    """(axes (..., 3), angles (...)) of rotations (..., 3, 3); a zero rotation gets the axis (0, 0, 1)."""
    v = se3.rotation_log(np.asarray(R, dtype=np.float64))
    angle = np.linalg.norm(v, axis=-1)
    safe = np.where(angle[..., None] > 1e-15, angle[..., None], 1.0)
    axis = np.where(angle[..., None] > 1e-15, v / safe, np.array([0.0, 0.0, 1.0]))
    return axis, angle


def relative_motions(A: Array, B: Array, pairs: npt.NDArray[np.int64] | None = None) -> Motions:
    """The motions of every pair (default: all pairs) of the absolute poses A_i, B_i (N, 4, 4) of A_i X = Y B_i."""
    if pairs is None:
        pairs = all_pairs(len(A))
    i, j = pairs[:, 0], pairs[:, 1]
    MA = se3.inverse(A[i]) @ A[j]
    MB = se3.inverse(B[i]) @ B[j]
    ka, ta = axis_angle(MA)
    kb, tb = axis_angle(MB)
    return Motions(pairs, MA, MB, ta, tb, ka, kb)
