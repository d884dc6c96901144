"""Measurement noise models, with the book's presets (Tables 13.3.4 and 8.5.1)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from calib.errors import CalibrationError

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class NoiseModel:
    """Independent noise on each measured position axis and each rotation-vector component.

    Attributes:
        position_m: half-width (uniform) or standard deviation (gaussian) of each position component, m.
        orientation_rad: the same for each component of the world-frame rotation error, rad.
        distribution: "uniform" as in the book's tables, or "gaussian".
        name: the preset name, for reports.
    """

    position_m: float
    orientation_rad: float
    distribution: Literal["uniform", "gaussian"] = "uniform"
    name: str = "custom"

    def __post_init__(self) -> None:
        if self.position_m < 0 or self.orientation_rad < 0 or not np.isfinite([self.position_m,
                                                                               self.orientation_rad]).all():
            raise CalibrationError("noise sizes must be finite and non-negative")
        if self.distribution not in ("uniform", "gaussian"):
            raise CalibrationError(f"noise distribution must be 'uniform' or 'gaussian', got {self.distribution!r}")

    @property
    def position_std_m(self) -> float:
        """Standard deviation of one position component (a uniform U[-w, w] has std w / sqrt 3)."""
        return self.position_m / np.sqrt(3.0) if self.distribution == "uniform" else self.position_m

    @property
    def orientation_std_rad(self) -> float:
        """Standard deviation of one rotation-error component."""
        return self.orientation_rad / np.sqrt(3.0) if self.distribution == "uniform" else self.orientation_rad

    def _draw(self, rng: np.random.Generator, size: tuple[int, ...], width: float) -> Array:
        if self.distribution == "uniform":
            return rng.uniform(-width, width, size=size)
        return rng.normal(0.0, width, size=size)

    def apply_to_poses(self, Ts: npt.ArrayLike, rng: np.random.Generator) -> Array:
        """Noisy copies of poses Ts (N, 4, 4): p + e_p, and R rotated by exp(e_r) in the world frame."""
        Ts = np.array(Ts, dtype=np.float64)
        n = Ts.shape[0]
        out = Ts.copy()
        out[:, :3, 3] += self._draw(rng, (n, 3), self.position_m)
        rotvec = self._draw(rng, (n, 3), self.orientation_rad)
        out[:, :3, :3] = _rotation_from_rotvec(rotvec) @ Ts[:, :3, :3]
        return out

    def apply_to_points(self, ps: npt.ArrayLike, rng: np.random.Generator) -> Array:
        """Noisy copies of points ps (N, 3)."""
        ps = np.asarray(ps, dtype=np.float64)
        return ps + self._draw(rng, ps.shape, self.position_m)


def _rotation_from_rotvec(v: Array) -> Array:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(v).as_matrix()


#: Table 13.3.4 (PUMA simulation of section 13.3) as I, II, III; Table 8.5.1's position and robot-side
#: orientation columns (hand/eye simulation of section 8.5) as handeye-I and handeye-II. (Its Type III
#: differs from II only in the sensor-side rotation column, which belongs to hand/eye motions.)
NOISE_PRESETS: dict[str, NoiseModel] = {
    "none": NoiseModel(0.0, 0.0, name="none"),
    "I": NoiseModel(0.1e-3, 0.0001, name="I"),
    "II": NoiseModel(0.1e-3, 0.0005, name="II"),
    "III": NoiseModel(0.5e-3, 0.0005, name="III"),
    "handeye-I": NoiseModel(0.25e-3, 0.0005, name="handeye-I"),
    "handeye-II": NoiseModel(1.0e-3, 0.0025, name="handeye-II"),
}


def noise_preset(name: str) -> NoiseModel:
    """A preset by name, or a CalibrationError listing the choices."""
    try:
        return NOISE_PRESETS[name]
    except KeyError:
        raise CalibrationError(f"unknown noise preset {name!r}; choose one of {', '.join(NOISE_PRESETS)}") \
            from None

