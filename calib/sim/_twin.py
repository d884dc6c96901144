"""The digital twin of a simulated cell: measure new configurations with the cell's truth.json.

A simulated cell's truth.json holds the true robot in the cell's own URDF structure (`model`: BASE =
the placement of the measurement frame, TOOL = the measured frame) and the noise that was applied, so
measuring a configuration that was only a candidate is `T_world_measured(q) = FK_true(q)` plus that
noise (:mod:`calib.sim._simulate`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from calib.errors import CalibrationError, ModelError
from calib.models import model_from_dict
from calib.sim._noise import NoiseModel

Array = npt.NDArray[np.float64]


def _twin(truth: dict[str, Any], qs: npt.ArrayLike) -> tuple[Any, NoiseModel, Array]:
    """The true model, the noise and the configurations of a simulated cell's truth.json."""
    if not isinstance(truth, dict) or truth.get("format") != "robocal-truth/1":
        raise CalibrationError("this cell has no usable truth.json (robocal-truth/1); only simulated cells can be "
                               "measured from their digital twin: import measurements instead")
    try:
        model = model_from_dict(truth["model"], where="truth.json model")
        spec = truth.get("noise") or {}
        noise = NoiseModel(float(spec.get("position_m", 0.0)), float(spec.get("orientation_rad", 0.0)),
                           spec.get("distribution", "uniform"), name=str(spec.get("preset", "custom")))
    except (KeyError, TypeError, ValueError, ModelError) as exc:
        raise CalibrationError(f"truth.json is malformed ({exc}); re-create the simulated cell") from exc
    q = np.atleast_2d(np.asarray(qs, dtype=np.float64))
    if q.shape[1] != model.n_joints:
        raise CalibrationError(f"the configurations have {q.shape[1]} joints but the twin's robot has {model.n_joints}")
    return model, noise, q


def measure_with_truth(truth: dict[str, Any], qs: npt.ArrayLike, rng: np.random.Generator) -> Array:
    """Noisy measured poses T_world_measured (N, 4, 4) of configurations qs (N, n), m and rad.

    Args:
        truth: the contents of a simulated cell's truth.json (robocal-truth/1).
        qs: (N, n) joint readings, SI, in the order of the cell's joints.
        rng: the random generator for the noise.

    Raises:
        CalibrationError: truth.json is not a robocal truth file, or qs does not fit its robot.
    """
    model, noise, q = _twin(truth, qs)
    return noise.apply_to_poses(model.fk(None, q), rng)


def measure_points_with_truth(truth: dict[str, Any], qs: npt.ArrayLike, tool_points: npt.ArrayLike,
                              rng: np.random.Generator) -> Array:
    """Noisy measured world positions (N, k, 3) of the known points tool_points (k, 3) of the measured
    frame, each with the position noise (a position cell is the case k = 1 at the frame origin)."""
    model, noise, q = _twin(truth, qs)
    T = model.fk(None, q)
    pts = np.einsum("nij,kj->nki", T[:, :3, :3], np.asarray(tool_points, dtype=np.float64)) + T[:, None, :3, 3]
    return noise.apply_to_points(pts.reshape(-1, 3), rng).reshape(pts.shape)
