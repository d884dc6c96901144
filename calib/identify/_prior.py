"""A prior on the robot's parameter deviations from nominal: manufacturing tolerances, and the MAP fit.

A robot leaves the factory within tolerances of its drawings, so a deviation of many millimetres that
the data barely support is less likely than a small one. With few or poorly spread measurements the
plain least-squares fit spends its freedom on noise (23 rows and 30 parameters over-fit); the prior
pulls the poorly determined directions back towards nominal and leaves the well determined ones to
the data. Identification then minimises (maximum a posteriori, Gaussian prior)

    sum_i |r_i(p)|^2 / sigma_i^2  +  sum_k ((p_k - p_nominal,k) / (s * tol_k))^2,

which is least squares on the measurement rows augmented with one prior row per free parameter; the
covariance (J^T J + P)^-1 of that augmented system is the posterior covariance. `s` is the prior's
strength (a multiple of the tolerances: small is a strong prior); cross-validation chooses it.

Default tolerances (one standard deviation, per parameter kind):

- link lengths and offsets along the links (m): 1 mm. Machined and assembled arm links hold a few
  tenths of a millimetre; 1 mm leaves room for the assembly of bearings and flanges, and for a
  nominal model that is the catalogue's (rounded) figures.
- link angles, joint-axis directions (rad, and CPC's unit-vector components): 0.1 deg. Axis parallelism
  of machined bores is of the order of 0.01-0.05 deg; 0.1 deg again allows for assembly.
- joint zero offsets (rad): 0.1 deg, the encoder zeroing of a mastered robot.
- BASE and TOOL: none. They are wherever the cell put the robot and the measured frame, and the data
  always determine them (they start from a closed-form fit).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from calib.errors import CalibrationError
from calib.models import KinematicModel

Array = npt.NDArray[np.float64]

#: One-sigma manufacturing tolerance per parameter kind, SI units (module docstring).
TOLERANCES: dict[str, float] = {"length": 1e-3, "angle": np.deg2rad(0.1), "offset": np.deg2rad(0.1)}

#: Prior strengths cross-validation tries (multiples of the tolerances; None is no prior).
PRIOR_STRENGTHS: tuple[float | None, ...] = (None, 3.0, 1.0, 0.3)

# The field of each convention that is a joint's zero offset (the rotation about, or the shift along,
# the joint axis that the joint reading adds to).
_OFFSET_FIELDS = {"dh": ("theta",), "hayati": ("theta",), "urdf": ("offset",), "cpc": ("beta",),
                  "mcpc": ("beta",)}


def parameter_kinds(model: KinematicModel) -> dict[str, str]:
    """The tolerance class of every parameter: "base-tool", "length", "offset" or "angle"."""
    offsets = _OFFSET_FIELDS.get(model.convention, ())
    out = {}
    for name, unit in zip(model.param_names, model.param_units, strict=True):
        block, field = name.rsplit(".", 1)
        out[name] = ("base-tool" if block in ("base", "tool") else "offset" if field in offsets
                     else "length" if unit == "m" else "angle")
    return out


@dataclass(frozen=True)
class Prior:
    """A Gaussian prior on the deviations of the parameters from the model's nominal values.

    Attributes:
        strength: multiple of the tolerances (the prior's standard deviations are strength * tolerance).
        tolerances: per parameter kind ("length", "angle", "offset"), SI units.
    """

    strength: float
    tolerances: tuple[tuple[str, float], ...] = tuple(TOLERANCES.items())

    def __post_init__(self) -> None:
        if not (np.isfinite(self.strength) and self.strength > 0):
            raise CalibrationError(f"the prior strength must be a positive multiple of the tolerances, got "
                                   f"{self.strength}")
        if any(not (tol > 0) for _, tol in self.tolerances):
            raise CalibrationError("the prior's tolerances must be positive")

    def sigma(self, model: KinematicModel) -> Array:
        """(n_params,) the prior standard deviation of each parameter, SI; inf where there is no prior."""
        tol = dict(self.tolerances)
        return np.array([self.strength * tol[k] if k in tol else np.inf for k in parameter_kinds(model).values()])

    def as_dict(self, model: KinematicModel) -> dict[str, object]:
        """The prior as the result JSON shows it."""
        return {"strength": self.strength, "tolerances": dict(self.tolerances),
                "sigma": {n: float(s) for n, s in zip(model.param_names, self.sigma(model), strict=True)
                          if np.isfinite(s)}}

    def label(self) -> str:
        return f"prior x{self.strength:g}"


def prior_from_strength(strength: float | None) -> Prior | None:
    """The default-tolerance prior of `strength`, or None for no prior."""
    return None if strength is None else Prior(float(strength))
