"""Observability measures of a set of measurement configurations, fast (book sections 12.2 and 12.3).

A configuration set S of m rows of the candidate pool has the whitened identification Jacobian J_S
(m r rows, t columns: r = 6 equations per configuration for poses, 3 for positions) and the t x t
information matrix A_S = J_S^T J_S = sum_{i in S} J_i^T J_i. Every measure follows from the singular
values sigma of J_S diag(s), with s the column scaling:

- cond = sigma_max / sigma_min (eq. 12.2.1), minimised;
- O1 = (prod sigma)^(1/t) / sqrt(m r) (Borm & Menq, eq. 12.2.2), computed in log form, maximised;
- O2 = 1 / cond, O3 = sigma_min, O4 = sigma_min^2 / sigma_max, O5 = 1 / sum(1 / sigma) (the later
  literature, not Zhuang & Roth: Nahvi & Hollerbach 1996, Sun & Hollerbach 2008), maximised;
- D = log det(A_S diag-scaled) = 2 sum log sigma (D-optimality), maximised.

The slow path (`svd_measures`) takes the SVD of J_S, as identification does (calib.identify). The fast
path (`GramCost`, `IncrementalDesign`) works on the small t x t matrix: a swap of one configuration
changes A by J_in^T J_in - J_out^T J_out, a rank-6 (or rank-3) update; log det follows from a
Cholesky factor and the other measures from the eigenvalues lambda = sigma^2 of the scaled A. The two
agree to about 1e-16 cond^2 relative (forming A squares the condition number), 1e-9 or better while
cond <= 1e3; `IncrementalDesign.measures` falls back to the SVD beyond cond 1e4, and every figure a
search reports is recomputed by the slow path.

Column scaling is the identification's (`calib.identify` "none", "unit", "expected"); "unit" scales
the columns of J_S itself, so it is diag(A_S)^(-1/2), recomputed for every set.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np
import numpy.typing as npt
from scipy.linalg.lapack import dtrtri as _dtrtri  # pyright: ignore[reportAttributeAccessIssue]

from calib.errors import CalibrationError
from calib.identify import spectrum_measures, spectrum_measures_batched
from calib.identify._observability import scale_columns

if TYPE_CHECKING:
    from calib.select._problem import PlanningProblem

Array = npt.NDArray[np.float64]
Measure = Literal["O1", "cond", "O2", "O3", "O4", "O5", "D"]
MEASURES: tuple[str, ...] = ("O1", "cond", "O2", "O3", "O4", "O5", "D")
#: Measures computed from log det alone (a Cholesky factor), the others need the eigenvalues.
DET_MEASURES: frozenset[str] = frozenset({"O1", "D"})
#: Beyond this condition number the t x t path loses digits (error ~ 1e-16 cond^2): use the SVD.
GRAM_COND_LIMIT = 1e4


class SelectionError(CalibrationError, ValueError):
    """Configuration selection cannot run on this input (pool too small, unobservable parameters, ...)."""


def check_measure(measure: str) -> str:
    """`measure` if it is one of MEASURES, else a SelectionError listing them."""
    if measure not in MEASURES:
        raise SelectionError(f"unknown measure {measure!r}; choose one of {', '.join(MEASURES)}")
    return measure


def cost_of(measure: str, value: npt.ArrayLike) -> Array:
    """The cost a search minimises: cond itself, the negative of the others (book: F = Cond or F = -O)."""
    v = np.asarray(value, dtype=np.float64)
    return v if measure == "cond" else -v


@dataclass(frozen=True)
class Measures:
    """The observability measures of one configuration set.

    Attributes:
        cond: sigma_max / sigma_min of the scaled Jacobian (inf when rank-deficient).
        O1: Borm-Menq index (prod sigma)^(1/t) / sqrt(n_rows) (0 when rank-deficient).
        O2: 1 / cond.
        O3: sigma_min.
        O4: sigma_min^2 / sigma_max.
        O5: 1 / sum(1 / sigma).
        D: log det of the scaled J^T J (-inf when rank-deficient).
        n_rows: equations (rows of J).
        n_parameters: t, the parameters (columns of J).
        scaling: the column scaling ("none", "unit", "expected").
    """

    cond: float
    O1: float
    O2: float
    O3: float
    O4: float
    O5: float
    D: float
    n_rows: int
    n_parameters: int
    scaling: str

    def value(self, measure: str) -> float:
        """The value of `measure` (one of MEASURES)."""
        return float(getattr(self, check_measure(measure)))

    def cost(self, measure: str) -> float:
        """The cost of `measure` that the searches minimise (`cost_of`)."""
        return float(cost_of(measure, self.value(measure)))

    def as_dict(self) -> dict[str, float | int | str | None]:
        """JSON-ready figures (infinite values as None)."""
        out: dict[str, float | int | str | None] = {}
        for name in MEASURES:
            v = self.value(name)
            out[name] = v if np.isfinite(v) else None
        out.update(n_rows=self.n_rows, n_parameters=self.n_parameters, scaling=self.scaling)
        return out


def _measures_from(values: dict[str, float], n_rows: int, t: int, scaling: str) -> Measures:
    return Measures(cond=values["cond"], O1=values["O1"], O2=values["O2"], O3=values["O3"], O4=values["O4"],
                    O5=values["O5"], D=values["log_det"], n_rows=n_rows, n_parameters=t, scaling=scaling)


def svd_measures(J: npt.ArrayLike, *, scaling: str = "unit", units: Sequence[str] | None = None) -> Measures:
    """The measures of a stacked Jacobian J (rows, t) by its SVD: the slow, reference path.

    Args:
        J: (rows, t) whitened Jacobian of the configuration set.
        scaling: "none", "unit" (unit-norm columns of J) or "expected" (columns times the expected size of
            each parameter's error, which needs `units`), as in identification.
        units: (t,) parameter units ("m", "rad"), for "expected".
    """
    Js, _ = scale_columns(J, scaling, units)
    s = np.linalg.svd(Js, compute_uv=False)
    s = np.concatenate([s, np.zeros(Js.shape[1] - s.size)])  # fewer equations than parameters
    return _measures_from(spectrum_measures(s, Js.shape[0]), Js.shape[0], Js.shape[1], scaling)


def necessary_condition(m: int, rows_per_configuration: int, t: int) -> None:
    """Raise unless m configurations give more equations than parameters: r m > t (book section 12.III).

    r = 6 for full poses (6m > t), 3 for positions (3m > t). This is necessary, not sufficient.
    """
    if rows_per_configuration * m <= t:
        kind = {6: "pose", 3: "position"}.get(rows_per_configuration, f"{rows_per_configuration}-equation")
        need = t // rows_per_configuration + 1
        raise SelectionError(
            f"{m} configurations give {rows_per_configuration * m} equations for {t} parameters; {kind} "
            f"measurements need {rows_per_configuration}m > t, so at least {need} configurations: increase m "
            "or identify fewer parameters")


@dataclass(frozen=True, eq=False)
class GramCost:
    """Measures of many configuration sets at once from their information matrices A = J^T J.

    Attributes:
        measure: the measure the cost is of (one of MEASURES).
        scaling: "none", "unit" or "expected".
        column_scale: (t,) the fixed column scale ("expected": the expected error sizes; ones otherwise).
    """

    measure: str
    scaling: str
    column_scale: Array

    def scaled(self, A: Array) -> Array:
        """(b, t, t) the information matrices of the column-scaled Jacobians."""
        if self.scaling == "unit":
            d = np.einsum("...ii->...i", A)
            inv = 1.0 / np.sqrt(np.where(d > 0, d, np.inf))
            return A * inv[..., :, None] * inv[..., None, :]
        if self.scaling == "expected":
            s = self.column_scale
            return A * np.outer(s, s)
        return A

    def log_det(self, A: Array) -> Array:
        """(b,) log det of the scaled A, -inf where singular; by Cholesky (exact under diagonal scaling)."""
        A = np.asarray(A, dtype=np.float64)
        try:
            L = np.linalg.cholesky(A)
        except np.linalg.LinAlgError:  # some set is singular: the slower LU path, one sign per set
            return self._log_det_lu(A)
        dL = np.diagonal(L, axis1=-2, axis2=-1)
        if self.scaling == "unit":  # det(D A D) with D = diag(A)^(-1/2); A positive definite, so diag(A) > 0
            return np.log(dL * dL / np.diagonal(A, axis1=-2, axis2=-1)).sum(axis=-1)
        return 2.0 * np.log(dL).sum(axis=-1) + self.log_scale()

    def _log_det_lu(self, A: Array) -> Array:
        sign, ld = np.linalg.slogdet(self.scaled(A))
        return np.where((sign > 0) & np.isfinite(ld), ld, -np.inf)

    def all_measures(self, A: Array, n_rows: int) -> dict[str, Array]:
        """Every measure of each A (b, t, t), from the eigenvalues of the scaled A: arrays (b,)."""
        lam = np.linalg.eigvalsh(self.scaled(np.asarray(A, dtype=np.float64)))
        sigma = np.sqrt(np.clip(lam, 0.0, None))
        values = spectrum_measures_batched(sigma, n_rows)
        values["D"] = values.pop("log_det")
        return values

    def costs(self, A: Array, n_rows: int) -> Array:
        """(b,) the cost of each A (b, t, t): `cost_of` the measure."""
        A = np.asarray(A, dtype=np.float64)
        if self.measure in DET_MEASURES:
            return self.costs_from_log_det(self.log_det(A), A.shape[-1], n_rows)
        return cost_of(self.measure, self.all_measures(A, n_rows)[self.measure])

    def costs_from_log_det(self, ld: Array, t: int, n_rows: int) -> Array:
        """The cost of O1 or D from the log det of the scaled A: -D, or -exp(D / (2 t)) / sqrt(n_rows)."""
        if self.measure == "D":
            return -ld
        return -np.exp(ld / (2.0 * t)) / np.sqrt(n_rows)

    def log_det_from_unscaled(self, ld: Array, diag: Array) -> Array:
        """The log det of the scaled A from that of A itself and diag(A) (b, t): exact for diagonal scaling."""
        if self.scaling == "unit":
            with np.errstate(divide="ignore", invalid="ignore"):
                return ld - np.log(diag).sum(axis=-1)
        return ld + self.log_scale()

    def log_scale(self) -> float:
        """The log det of the fixed column scaling ("expected": 2 sum log s; 0 otherwise)."""
        return 2.0 * float(np.sum(np.log(self.column_scale))) if self.scaling == "expected" else 0.0


class IncrementalDesign:
    """m configurations of a planning problem and their J^T J, kept current by rank-r swaps.

    This mutable object is the state every search works on. A swap replaces the member at a position by
    a candidate from outside the set (the book's move, section 12.IV.B): A changes by
    J_in^T J_in - J_out^T J_out, never recomputed from the stacked rows.

    Attributes:
        problem: the planning problem.
        members: the m pool indices of the set, in position order.
        outside: the g - m other pool indices; a proposal names one of them by its position here
            (initially ascending; a swap puts the leaving member where the entering one was).
        A: (t, t) J^T J of the set (whitened, unscaled).
        cost: the cost of the set for `measure`.
    """

    def __init__(self, problem: PlanningProblem, members: npt.ArrayLike, measure: str) -> None:
        self.problem = problem
        self.measure = check_measure(measure)
        self.gram_cost = problem.gram_cost(measure)
        self.members: list[int] = np.asarray(members, dtype=np.intp).reshape(-1).tolist()
        inside = set(self.members)
        if len(inside) != len(self.members) or not all(0 <= i < problem.g for i in inside):
            raise SelectionError("a configuration set needs distinct pool indices")
        self.outside: list[int] = [i for i in range(problem.g) if i not in inside]
        self.n_rows = len(self.members) * problem.rows_per_configuration
        self.A = np.zeros((problem.t, problem.t))
        self.cost = float("nan")
        self.refresh()

    @property
    def m(self) -> int:
        return len(self.members)

    def refresh(self) -> None:
        """Recompute A from the members' own matrices (bounds the round-off of many updates) and the cost."""
        self.A = self.problem.gram_of(self.members).sum(axis=0)
        self.cost = float(self.gram_cost.costs(self.A[None], self.n_rows)[0])

    def swap_matrices(self, positions: npt.ArrayLike, ranks: npt.ArrayLike) -> Array:
        """(b, t, t) A after each proposed swap (member at positions[k] out, outside[ranks[k]] in)."""
        gram_of = self.problem.gram_of
        ins = [self.outside[r] for r in np.atleast_1d(np.asarray(ranks, dtype=np.intp)).tolist()]
        outs = [self.members[p] for p in np.atleast_1d(np.asarray(positions, dtype=np.intp)).tolist()]
        A_new = gram_of(ins) - gram_of(outs)
        A_new += self.A
        return A_new

    def swap_costs(self, positions: npt.ArrayLike, ranks: npt.ArrayLike) -> tuple[Array, Array]:
        """The costs (b,) and matrices (b, t, t) of proposed swaps, each against the current set."""
        A_new = self.swap_matrices(np.atleast_1d(positions), np.atleast_1d(ranks))
        return self.gram_cost.costs(A_new, self.n_rows), A_new

    def apply_swap(self, position: int, rank: int, *, A_new: Array | None = None, cost: float | None = None) -> None:
        """Replace the member at `position` by outside[rank]; pass the A and cost already computed for it."""
        if A_new is None or cost is None:
            c, A = self.swap_costs([position], [rank])
            A_new, cost = A[0], float(c[0])
        self.members[position], self.outside[rank] = self.outside[rank], self.members[position]
        self.A = np.array(A_new)
        self.cost = float(cost)

    def measures(self) -> Measures:
        """All measures of the current set from its t x t matrix (the SVD when cond > GRAM_COND_LIMIT)."""
        values = self.gram_cost.all_measures(self.A[None], self.n_rows)
        if not values["cond"][0] <= GRAM_COND_LIMIT:
            return self.problem.measures(self.members)
        one = {k: float(v[0]) for k, v in values.items()}
        one["log_det"] = float(self.gram_cost.log_det(self.A[None])[0])
        return _measures_from(one, self.n_rows, self.problem.t, self.problem.scaling)


class SwapLogDet:
    """log det of J^T J after swaps proposed against one fixed set, by the determinant lemma.

    With L L^T = A the set's Cholesky factor and B_k = J_k L^-T (r x t) for a configuration k, removing
    the member at position p leaves A_p = A - J_p^T J_p with det A_p = det A det(I - S_p),
    S_p = B_p B_p^T, and adding candidate c to it (Woodbury for A_p^-1) gives

        det A' = det A det(I - S_p) det(I + B_c B_c^T + X W_p X^T),  X = B_c B_p^T,  W_p = (I - S_p)^-1,

    all r x r. Setting this up costs a few t x t products per set; then a proposal costs one r x t
    product and an r x r Cholesky factor instead of a t x t one, so it pays when many proposals are judged
    against the same set (low acceptance, the greedy finish).

    Raises:
        numpy.linalg.LinAlgError: A is not positive definite, or some member cannot be removed without
            (nearly) losing rank: the direct path handles such sets.
    """

    #: The smallest eigenvalue of I - S_p (what is left of a direction without member p) must stay above
    #: this: round-off in S_p (about 1e-16) divided by it is the relative error of the log det.
    MIN_REMAINDER = 1e-3

    def __init__(self, problem: PlanningProblem, members: Sequence[int], A: Array) -> None:
        t, r = problem.t, problem.rows_per_configuration
        L = np.linalg.cholesky(A)
        Linv, info = _dtrtri(L, lower=1)  # unthreaded, unlike scipy.linalg.solve_triangular
        if info != 0:
            raise np.linalg.LinAlgError("singular Cholesky factor")
        self._LinvT = np.ascontiguousarray(Linv.T)
        self._rows = problem.rows
        self._diag = problem.gram_diagonals
        self._eye = np.eye(r)
        self.members = list(members)
        self.B = (self._rows[self.members].reshape(-1, t) @ self._LinvT).reshape(len(self.members), r, t)
        indispensable = "a member carries most of a direction that the others hardly measure"
        try:
            C = np.linalg.cholesky(self._eye - self.B @ self.B.transpose(0, 2, 1))  # I - S_p = C_p C_p^T
        except np.linalg.LinAlgError:
            raise np.linalg.LinAlgError(indispensable) from None
        log_det_remainder = 2.0 * np.log(np.diagonal(C, axis1=1, axis2=2)).sum(axis=1)
        # The eigenvalues of I - S_p are at most 1, so det(I - S_p) bounds the smallest from below.
        if not log_det_remainder.min() > math.log(self.MIN_REMAINDER):
            raise np.linalg.LinAlgError(indispensable)
        # X W_p X^T = Y Y^T with Y = B_c E_p, E_p = B_p^T C_p^-T.
        self.E = self.B.transpose(0, 2, 1) @ np.linalg.inv(C).transpose(0, 2, 1)
        self.log_det_without = log_det_remainder + 2.0 * float(np.log(np.diagonal(L)).sum())
        self.diag_A = np.diagonal(A).copy()
        self._member_diag = self._diag[self.members]

    def log_dets(self, positions: npt.NDArray[np.intp], incoming: Sequence[int]) -> tuple[Array, Array]:
        """(b,) log det of the unscaled A' of each swap and (b, t) its diagonal."""
        t, r = self._LinvT.shape[0], self.B.shape[1]
        Bc = (self._rows[incoming].reshape(-1, t) @ self._LinvT).reshape(len(incoming), r, t)
        Y = Bc @ self.E[positions]
        K = Bc @ Bc.transpose(0, 2, 1)
        K += Y @ Y.transpose(0, 2, 1)
        K += self._eye
        ld = 2.0 * np.log(np.diagonal(np.linalg.cholesky(K), axis1=1, axis2=2)).sum(axis=1)
        ld += self.log_det_without[positions]
        return ld, self.diag_A + self._diag[incoming] - self._member_diag[positions]
