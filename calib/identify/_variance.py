"""Measurement noise from the residuals: variance-component estimation, and the test of declared noise.

One variance component per measurement type: position (m) and, for pose rows, orientation (rad);
position and points rows have the position component only. With the whitened Jacobian J of the
measurement rows (and P of the prior rows, when there is a prior), the redundancy number of equation i
is r_i = 1 - h_ii, h_ii the diagonal of the hat matrix J (J^T J + P^T P)^-1 J^T; a group's redundancy
r_k = sum of its r_i is its share of the degrees of freedom. Helmert's estimate (in Förstner's
simplified form, Förstner 1979; Koch, *Parameter Estimation and Hypothesis Testing in Linear Models*,
section 3.6) of a group's variance factor is

    f_k = sum_{i in k} v_i^2 / r_k        (v: residuals whitened with the current sigma_k)

and sigma_k <- sigma_k sqrt(f_k), iterated with the fit until every f_k is 1. The estimate's standard
deviation is sigma_k^2 sqrt(2 / r_k) (of the variance; sigma_k / sqrt(2 r_k) of the standard deviation).

When the noise is declared, the a-posteriori variance factor f = sum v^2 / r (r = sum of the r_i) is
tested against 1: r f follows a chi-square distribution with r degrees of freedom when the declared
noise is right, so f outside [chi2_{0.005}(r) / r, chi2_{0.995}(r) / r] (two-sided, 99 %) rejects it.
Each component is tested the same way on its own redundancy, so that the warning can say which one
is off, and by how much.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from scipy import stats

from calib.identify._observations import MeasurementNoise

Array = npt.NDArray[np.float64]

#: Confidence of the two-sided test of declared noise.
TEST_CONFIDENCE = 0.99
#: A component needs this much redundancy to be estimated on its own; below it, one factor is shared.
MIN_REDUNDANCY = 3.0
#: Relative change of every sigma below which the estimation has converged.
TOLERANCE = 1e-5
MAX_ROUNDS = 60
# Noise-free (simulated) data: the residuals are round-off, and a sigma below this is taken as zero noise.
_FLOOR = {"position": 1e-12, "orientation": 1e-12}


@dataclass(frozen=True)
class VarianceTest:
    """The chi-square test of an a-posteriori variance factor against 1 (declared noise).

    Attributes:
        variance_factor: f = sum v^2 / r.
        dof: the redundancy r (degrees of freedom).
        lower, upper: the acceptance interval of f at `confidence` (two-sided).
        p_value: two-sided.
        passed: f within [lower, upper].
    """

    variance_factor: float
    dof: float
    lower: float
    upper: float
    p_value: float
    confidence: float = TEST_CONFIDENCE

    @property
    def passed(self) -> bool:
        return self.lower <= self.variance_factor <= self.upper

    def as_dict(self) -> dict[str, float | bool]:
        return {"variance_factor": self.variance_factor, "dof": self.dof, "lower": self.lower, "upper": self.upper,
                "p_value": self.p_value, "confidence": self.confidence, "passed": self.passed}


def variance_test(variance_factor: float, dof: float) -> VarianceTest:
    """Test f against 1 with `dof` degrees of freedom (module docstring)."""
    a = (1.0 - TEST_CONFIDENCE) / 2
    x = variance_factor * dof
    p = 2.0 * min(float(stats.chi2.cdf(x, dof)), float(stats.chi2.sf(x, dof)))
    return VarianceTest(variance_factor, dof, float(stats.chi2.ppf(a, dof)) / dof,
                        float(stats.chi2.ppf(1 - a, dof)) / dof, min(p, 1.0))


@dataclass(frozen=True)
class VarianceComponent:
    """One measurement type's noise.

    Attributes:
        name: "position" or "orientation".
        unit: "m" or "rad".
        sigma: the standard deviation used for whitening (declared, or estimated), per component.
        sigma_std: the standard deviation of the estimate of sigma (NaN when declared).
        variance_std: the standard deviation of the estimate of sigma^2 (NaN when declared).
        variance_factor: this group's sum v^2 / r_k at the solution (1 once estimated).
        redundancy: r_k, this group's share of the degrees of freedom.
        n_equations: the group's equations.
        test: the test of the declared sigma (declared noise only).
    """

    name: str
    unit: str
    sigma: float
    sigma_std: float
    variance_std: float
    variance_factor: float
    redundancy: float
    n_equations: int
    test: VarianceTest | None = None

    def as_dict(self) -> dict[str, object]:
        return {"name": self.name, "unit": self.unit, "sigma": self.sigma, "sigma_std": _finite(self.sigma_std),
                "variance": self.sigma**2, "variance_std": _finite(self.variance_std),
                "variance_factor": self.variance_factor, "redundancy": self.redundancy,
                "n_equations": self.n_equations, "test": None if self.test is None else self.test.as_dict()}


@dataclass(frozen=True)
class NoiseEstimate:
    """The measurement noise identification used, and where it came from.

    Attributes:
        source: "declared" (stated by the cell or the user, and tested), "estimated" (from the residuals,
            iterated with the fit), or "pooled" (estimated as one factor on the default position/orientation
            ratio, too few degrees of freedom to estimate each component).
        components: one per measurement type.
        rounds: fits of the estimation (1 for declared noise).
        converged: the estimation met its tolerance.
        test: the test of the overall variance factor (declared noise).
        warnings: the disagreements of the test, in words.
    """

    source: str
    components: tuple[VarianceComponent, ...]
    rounds: int = 1
    converged: bool = True
    test: VarianceTest | None = None
    warnings: tuple[str, ...] = field(default_factory=tuple)

    def component(self, name: str) -> VarianceComponent | None:
        return next((c for c in self.components if c.name == name), None)

    def as_dict(self) -> dict[str, object]:
        return {"source": self.source, "rounds": self.rounds, "converged": self.converged,
                "components": [c.as_dict() for c in self.components],
                "test": None if self.test is None else self.test.as_dict(), "warnings": list(self.warnings)}


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def component_groups(kind: str, equations_per_row: int) -> list[tuple[str, str, npt.NDArray[np.bool_]]]:
    """(name, unit, mask over one row's equations) of each variance component of a measurement kind."""
    if kind == "pose":
        pos = np.arange(6) < 3
        return [("position", "m", pos), ("orientation", "rad", ~pos)]
    return [("position", "m", np.ones(equations_per_row, dtype=bool))]


def redundancy_numbers(J: Array, J_prior: Array | None = None) -> Array:
    """(m,) r_i = 1 - h_ii of the measurement rows J (m, t), with the prior rows J_prior (k, t) in the
    normal equations; the hat matrix's diagonal from the left singular vectors of the stacked system."""
    A = J if J_prior is None or J_prior.shape[0] == 0 else np.vstack([J, J_prior])
    U, s, _ = np.linalg.svd(A, full_matrices=False)
    keep = s > 1e-12 * s[0]
    h = np.sum(U[: J.shape[0], keep] ** 2, axis=1)
    return 1.0 - h


def group_factors(v: Array, red: Array, groups: list[tuple[str, str, npt.NDArray[np.bool_]]]
                  ) -> list[tuple[float, float]]:
    """(variance factor, redundancy) of each group from whitened residuals v and redundancy numbers red,
    both (N, equations_per_row)."""
    out = []
    for _, _, mask in groups:
        r_k = float(red[:, mask].sum())
        out.append((float(np.sum(v[:, mask] ** 2)) / r_k if r_k > 0 else float("nan"), r_k))
    return out


def updated_noise(noise: MeasurementNoise, factors: list[tuple[float, float]],
                  groups: list[tuple[str, str, npt.NDArray[np.bool_]]]) -> tuple[MeasurementNoise, bool]:
    """One Helmert/Förstner step: each sigma scaled by the square root of its group's factor. When a group
    has too little redundancy, one common factor (from every group's residuals) scales all of them.

    Returns the new noise and whether the components were estimated separately.
    """
    sig = {"position": noise.position_m, "orientation": noise.orientation_rad}
    separate = all(r_k >= MIN_REDUNDANCY for _, r_k in factors)
    if separate:
        for (name, _, _), (f, _) in zip(groups, factors, strict=True):
            sig[name] = max(sig[name] * np.sqrt(f), _FLOOR[name])
    else:
        total = sum(f * r_k for f, r_k in factors) / max(sum(r_k for _, r_k in factors), 1e-300)
        sig = {k: max(s * np.sqrt(total), _FLOOR[k]) for k, s in sig.items()}
    return dataclasses.replace(noise, position_m=float(sig["position"]),
                               orientation_rad=float(sig["orientation"])), separate


def noise_estimate(noise: MeasurementNoise, factors: list[tuple[float, float]],
                   groups: list[tuple[str, str, npt.NDArray[np.bool_]]], n_rows: int, *, estimated: bool,
                   separate: bool, rounds: int, converged: bool) -> NoiseEstimate:
    """The report of the noise used at the solution: estimated (with its uncertainty), or declared and tested."""
    sig = {"position": noise.position_m, "orientation": noise.orientation_rad}
    comps = []
    total_r = sum(r_k for _, r_k in factors)
    for (name, unit, mask), (f, r_k) in zip(groups, factors, strict=True):
        r_est = r_k if separate else total_r
        s = sig[name]
        if estimated:
            comps.append(VarianceComponent(name, unit, s, s / np.sqrt(2 * r_est), s * s * np.sqrt(2 / r_est), f, r_k,
                                           int(mask.sum()) * n_rows))
        else:
            comps.append(VarianceComponent(name, unit, s, float("nan"), float("nan"), f, r_k,
                                           int(mask.sum()) * n_rows, variance_test(f, r_k) if r_k > 0 else None))
    if estimated:
        return NoiseEstimate("estimated" if separate else "pooled", tuple(comps), rounds, converged)
    f_all = sum(f * r_k for f, r_k in factors) / total_r
    return NoiseEstimate("declared", tuple(comps), 1, True, variance_test(f_all, total_r),
                         tuple(_disagreement(c) for c in comps if c.test is not None and not c.test.passed))


def _disagreement(c: VarianceComponent) -> str:
    assert c.test is not None
    shown = np.sqrt(c.variance_factor) * c.sigma
    ratio = np.sqrt(c.variance_factor)
    scale, unit = (1e3, "mm") if c.unit == "m" else (np.rad2deg(1.0), "deg")
    how = f"{ratio:.3g} times smaller" if ratio > 1 else f"{1 / ratio:.3g} times larger"
    return (f"the declared {c.sigma * scale:.3g} {unit} {c.name} noise is {how} than the residuals show "
            f"({shown * scale:.3g} {unit}; variance factor {c.variance_factor:.3g} on {c.redundancy:.1f} degrees of "
            f"freedom, outside [{c.test.lower:.3g}, {c.test.upper:.3g}] at {c.test.confidence:.0%}): correct "
            "measurement.noise in cell.json or leave it out to have the noise estimated"
            + ("; residuals this much larger than the noise also mean a model that misses something (too small "
               "a subset, a wrong convention or units)" if ratio > 3 else ""))
