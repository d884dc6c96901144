"""Shared test helpers: tolerances in one place, random robots, NaN always a failure."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.models import DHModel, Joint, KinematicModel


def assert_close(actual: npt.ArrayLike, expected: npt.ArrayLike, *, atol: float = 1e-10, rtol: float = 0.0,
                 what: str = "") -> None:
    """Arrays equal within tolerance; NaN anywhere fails."""
    a = np.asarray(actual, dtype=np.float64)
    e = np.asarray(expected, dtype=np.float64)
    assert not np.isnan(a).any(), f"{what}: NaN in actual"
    assert not np.isnan(e).any(), f"{what}: NaN in expected"
    np.testing.assert_allclose(a, e, atol=atol, rtol=rtol, err_msg=what)


def assert_poses_close(Ta: npt.ArrayLike, Tb: npt.ArrayLike, *, position_m: float = 1e-10,
                       rotation_rad: float = 1e-10) -> None:
    """Poses equal: reports the worst translation (mm) and rotation (mrad) error separately."""
    e = se3.pose_error(Ta, Tb).reshape(-1, 6)
    assert not np.isnan(e).any(), "NaN in pose"
    dp = np.linalg.norm(e[:, :3], axis=1).max()
    dr = np.linalg.norm(e[:, 3:], axis=1).max()
    assert dp <= position_m and dr <= rotation_rad, f"pose error {dp * 1e3:.3e} mm, {dr * 1e3:.3e} mrad"


def random_dh_model(structure: str, rng: np.random.Generator) -> DHModel:
    """A random D-H robot with joints given by `structure` ("RRPR"), generic (no parallel axes), with a
    base and tool away from the six-parameter form's singularities."""
    joints = tuple(Joint(f"q{i + 1}", "revolute" if c == "R" else "prismatic",
                         -np.pi if c == "R" else -0.5, np.pi if c == "R" else 0.5) for i, c in enumerate(structure))
    base = [rng.uniform(-np.pi, np.pi), rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5),
            rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5)]
    links = []
    for _ in range(len(structure) - 1):
        alpha = rng.uniform(0.3, 2.8)  # in (0, pi): the sign D-H conversion chooses (x_i = z_{i-1} x z_i)
        links += [rng.uniform(-np.pi, np.pi), rng.uniform(-0.3, 0.3), rng.uniform(0.05, 0.5), alpha]
    tool = [rng.uniform(-np.pi, np.pi), rng.uniform(-0.2, 0.2), rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5),
            rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2)]
    return DHModel(joints=joints, nominal=np.array(base + links + tool))


def random_qs(model: KinematicModel, n: int, rng: np.random.Generator) -> npt.NDArray[np.float64]:
    lim = model.joint_limits
    return rng.uniform(lim[:, 0], lim[:, 1], size=(n, model.n_joints))
