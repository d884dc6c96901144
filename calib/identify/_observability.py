"""Observability of the identification Jacobian (book section 5.IV.D and chapter 12).

Measures of the singular values sigma_1 >= ... >= sigma_t of the (scaled) Jacobian J with m_r rows:

- cond = sigma_max / sigma_min (Driels & Pathre; eq. 12.2.1),
- O1 = (sigma_1 ... sigma_t)^(1/t) / sqrt(m_r) (Borm & Menq, eq. 12.2.2), computed as
  exp(mean log sigma) / sqrt(m_r) (the printed 5.4.17 multiplies by sqrt(m_r): erratum, notes 1.2),
- O2 = sigma_min / sigma_max (inverse condition number),
- O3 = sigma_min (Nahvi, Hollerbach & Hayward 1994),
- O4 = sigma_min^2 / sigma_max (noise amplification index, Nahvi & Hollerbach 1996),
- O5 = 1 / sum(1 / sigma_i) (Sun & Hollerbach 2008),
- D = log det(J^T J) = 2 sum log sigma (D-optimality).

O2 to O5 are not in Zhuang & Roth; they come from the later literature named above. Column scaling is
part of every figure and is recorded with it: "none", "unit" (unit-norm columns) or "expected"
(columns times the expected size of each parameter's error, 1 mm and 1 mrad by default).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]
Scaling = Literal["none", "unit", "expected"]
SCALINGS: tuple[str, ...] = ("none", "unit", "expected")

#: Expected parameter error per unit, for "expected" scaling (the book's simulations use +-2 mm, +-5 mrad).
EXPECTED_SIZE = {"m": 1e-3, "rad": 1e-3, "1": 1e-3}


@dataclass(frozen=True)
class Observability:
    """The observability of a parameter set with given measurements.

    Attributes:
        rank: numerical rank of the scaled Jacobian.
        n_parameters: its number of columns.
        n_equations: its number of rows.
        singular_values: (t,) descending.
        cond, O1, O2, O3, O4, O5, log_det: the measures above (cond is inf and O1 0 when rank-deficient).
        scaling: the column scaling the figures were computed with.
        unobservable: named parameter combinations along the (near-)null directions.
    """

    rank: int
    n_parameters: int
    n_equations: int
    singular_values: Array
    cond: float
    O1: float
    O2: float
    O3: float
    O4: float
    O5: float
    log_det: float
    scaling: str
    unobservable: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, object]:
        return {"rank": self.rank, "n_parameters": self.n_parameters, "n_equations": self.n_equations,
                "cond": self.cond, "O1": self.O1, "O2": self.O2, "O3": self.O3, "O4": self.O4, "O5": self.O5,
                "log_det": self.log_det, "scaling": self.scaling,
                "singular_values": self.singular_values.tolist(), "unobservable": list(self.unobservable)}


def scale_columns(J: npt.ArrayLike, scaling: str, units: Sequence[str] | None = None) -> tuple[Array, Array]:
    """(J diag(s), s) for a scaling mode."""
    J = np.asarray(J, dtype=np.float64)
    if scaling == "none":
        s = np.ones(J.shape[1])
    elif scaling == "unit":
        norms = np.linalg.norm(J, axis=0)
        s = np.where(norms > 0, 1.0 / np.where(norms > 0, norms, 1.0), 1.0)
    elif scaling == "expected":
        if units is None:
            raise ValueError("expected scaling needs the parameter units")
        s = np.array([EXPECTED_SIZE.get(u, 1e-3) for u in units])
    else:
        raise ValueError(f"scaling must be one of {', '.join(SCALINGS)}, got {scaling!r}")
    return J * s, s


def spectrum_measures(sigma: npt.ArrayLike, n_rows: int, *, rtol: float = 1e-9) -> dict[str, float]:
    """cond, O1..O5 and log det from singular values (descending) of a Jacobian with `n_rows` rows."""
    s = np.sort(np.asarray(sigma, dtype=np.float64))[::-1]
    smax, smin = float(s[0]), float(s[-1])
    deficient = smin <= rtol * smax or smin == 0.0
    with np.errstate(divide="ignore"):
        logs = np.log(s)
    return {
        "cond": float("inf") if deficient else smax / smin,
        "O1": 0.0 if deficient else float(np.exp(np.mean(logs)) / np.sqrt(n_rows)),
        "O2": 0.0 if deficient else smin / smax,
        "O3": smin,
        "O4": smin * smin / smax if smax > 0 else 0.0,
        "O5": 0.0 if deficient else float(1.0 / np.sum(1.0 / s)),
        "log_det": float("-inf") if deficient else float(2.0 * np.sum(logs)),
    }


def spectrum_measures_batched(sigma: npt.ArrayLike, n_rows: int, *, rtol: float = 1e-9) -> dict[str, Array]:
    """`spectrum_measures` of many spectra at once: sigma (..., t), each measure an array (...,).

    The same formulas, vectorised (the scalar form above stays, being twice as fast for one spectrum);
    configuration selection (calib.select) evaluates thousands of candidate sets per second with it.
    """
    s = -np.sort(-np.asarray(sigma, dtype=np.float64), axis=-1)
    smax, smin = s[..., 0], s[..., -1]
    deficient = (smin <= rtol * smax) | (smin == 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        logs = np.log(s)
        return {
            "cond": np.where(deficient, np.inf, smax / smin),
            "O1": np.where(deficient, 0.0, np.exp(np.mean(logs, axis=-1)) / np.sqrt(n_rows)),
            "O2": np.where(deficient, 0.0, smin / smax),
            "O3": smin,
            "O4": np.where(smax > 0, smin * smin / np.where(smax > 0, smax, 1.0), 0.0),
            "O5": np.where(deficient, 0.0, 1.0 / np.sum(1.0 / s, axis=-1)),
            "log_det": np.where(deficient, -np.inf, 2.0 * np.sum(logs, axis=-1)),
        }


def describe_direction(v: npt.ArrayLike, names: Sequence[str], *, keep: float = 0.05) -> str:
    """A null direction as a readable combination: 'link2.d - link3.d'."""
    va = np.asarray(v, dtype=np.float64)
    u = va / va[np.argmax(np.abs(va))]
    terms = []
    for i in np.argsort(-np.abs(u)):
        if abs(u[i]) < keep:
            break
        coef = float(u[i])
        sign = "-" if coef < 0 else "+"
        mag = "" if abs(abs(coef) - 1.0) < 1e-3 else f"{abs(coef):.3g} "
        terms.append((sign, f"{mag}{names[i]}"))
    text = "".join(f" {s} {t}" for s, t in terms).strip()
    return text[2:] if text.startswith("+ ") else text


def observability(J: npt.ArrayLike, names: Sequence[str], units: Sequence[str] | None = None, *,
                  scaling: str = "unit", rtol: float = 1e-9) -> Observability:
    """Rank, spectrum and measures of the Jacobian J (rows, t) of the parameters `names`."""
    Js, _ = scale_columns(J, scaling, units)
    if Js.shape[1] == 0:
        raise ValueError("no parameters to assess")
    # With at least as many equations as parameters, the SVD of the triangular factor R of J = QR has
    # J's singular values and right vectors, and never forms a rows x rows (or rows x t) left factor.
    small = np.linalg.qr(Js, mode="r") if Js.shape[0] >= Js.shape[1] else Js
    _, s, vt = np.linalg.svd(small, full_matrices=True)
    s = np.concatenate([s, np.zeros(Js.shape[1] - s.size)])  # fewer equations than parameters
    rank = int(np.sum(s > rtol * s[0])) if s[0] > 0 else 0
    m = spectrum_measures(s, Js.shape[0], rtol=rtol)
    unobservable = [describe_direction(vt[i], names) for i in range(rank, len(s))]
    return Observability(rank=rank, n_parameters=Js.shape[1], n_equations=Js.shape[0], singular_values=s,
                         cond=m["cond"], O1=m["O1"], O2=m["O2"], O3=m["O3"], O4=m["O4"], O5=m["O5"],
                         log_det=m["log_det"], scaling=scaling, unobservable=unobservable)
