"""The planning problem: the identification Jacobian of a candidate pool (book sections 12.II and 12.III).

Candidate configurations carry no measurement, so the Jacobian is evaluated at the nominal model (BASE
and TOOL as given) in the chosen convention, whitened like identification's residuals (position rows
divided by the position noise, rotation rows by the orientation noise), and reduced to the parameters
that will be identified: `calib.identify.select_parameters` on the whole pool's Jacobian removes the
convention's redundant parameters. A parameter of the subset that a well-spread set of configurations
would observe but this pool cannot is an error, named with the dependency: no subset of the pool can
then be full rank.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from calib.identify import MeasurementNoise, ParameterSelection, select_parameters, whitened_jacobian
from calib.identify._observability import scale_columns
from calib.models import KinematicModel
from calib.select._measures import GramCost, Measures, SelectionError, check_measure, necessary_condition, svd_measures

Array = npt.NDArray[np.float64]
PlanKind = Literal["pose", "position"]
ROWS_PER_CONFIGURATION = {"pose": 6, "position": 3}
#: Above this size the per-candidate J^T J are computed when needed instead of kept.
GRAM_CACHE_BYTES = 256 * 2**20
#: Configurations of the well-spread reference set (a Halton sequence within the joint limits).
REFERENCE_CONFIGURATIONS = 256


@dataclass(frozen=True, eq=False)
class PlanningProblem:
    """A candidate pool with its whitened identification Jacobian, reduced to the identified parameters.

    Attributes:
        model: the kinematic model (convention) the Jacobian is of.
        params: (P,) the parameter vector it is evaluated at (nominal, BASE/TOOL as given).
        ids: (g,) candidate ids.
        qs: (g, n) candidate joint readings, rad or m.
        kind: "pose" (6 equations per configuration) or "position" (3).
        rows: (g, r, t) whitened Jacobian rows of each candidate for the t identified parameters.
        names: (t,) the identified parameters.
        units: (t,) their units.
        scaling: column scaling of every measure: "none", "unit" or "expected".
        selection: the parameter selection over the whole model (free mask, removed with reasons).
        noise: the noise the rows are whitened with.
        held: parameters of the subset not identified, each with the reason (convention rule, or not
            observable with this measurement kind).
    """

    model: KinematicModel
    params: Array
    ids: tuple[str, ...]
    qs: Array
    kind: str
    rows: Array
    names: tuple[str, ...]
    units: tuple[str, ...]
    scaling: str
    selection: ParameterSelection
    noise: MeasurementNoise
    held: dict[str, str] = field(default_factory=dict)

    @property
    def g(self) -> int:
        """The pool size."""
        return int(self.rows.shape[0])

    @property
    def t(self) -> int:
        """The number of identified parameters."""
        return int(self.rows.shape[2])

    @property
    def rows_per_configuration(self) -> int:
        return int(self.rows.shape[1])

    @functools.cached_property
    def column_scale(self) -> Array:
        """(t,) the fixed column scale: the expected error sizes for "expected" scaling, else ones."""
        if self.scaling == "expected":
            return scale_columns(np.zeros((1, self.t)), "expected", self.units)[1]
        return np.ones(self.t)

    @functools.cached_property
    def _gram(self) -> Array | None:
        if self.g * self.t * self.t * 8 > GRAM_CACHE_BYTES:
            return None
        return np.einsum("gri,grj->gij", self.rows, self.rows)

    @functools.cached_property
    def gram_diagonals(self) -> Array:
        """(g, t) the diagonal of each candidate's J_i^T J_i."""
        return np.einsum("gri,gri->gi", self.rows, self.rows)

    def gram_of(self, idx: npt.ArrayLike) -> Array:
        """(k, t, t) J_i^T J_i of the candidates `idx` (k,)."""
        i = np.asarray(idx, dtype=np.intp)
        if self._gram is not None:
            return self._gram[i]
        r = self.rows[i]
        return np.einsum("...ri,...rj->...ij", r, r)

    def gram_cost(self, measure: str) -> GramCost:
        """The batched t x t evaluator of `measure` with this problem's scaling."""
        return GramCost(check_measure(measure), self.scaling, self.column_scale)

    def stacked(self, idx: npt.ArrayLike) -> Array:
        """(k r, t) the stacked Jacobian of the configuration set `idx` (k,)."""
        return self.rows[np.asarray(idx, dtype=np.intp)].reshape(-1, self.t)

    def measures(self, idx: npt.ArrayLike) -> Measures:
        """All measures of the set `idx` by the SVD of its stacked Jacobian (the reference path)."""
        return svd_measures(self.stacked(idx), scaling=self.scaling, units=self.units)

    def check_size(self, m: int, *, reserved: int = 0) -> None:
        """Raise unless m configurations can be chosen (`reserved` more are kept for verification)."""
        if m < 1:
            raise SelectionError(f"the number of configurations to choose must be at least 1, got {m}")
        if m + reserved > self.g:
            extra = f" plus {reserved} for verification" if reserved else ""
            raise SelectionError(f"cannot choose {m} configurations{extra} from a pool of {self.g}: use a smaller "
                                 "m (or --verify), or a larger pool")
        necessary_condition(m, self.rows_per_configuration, self.t)

    def take(self, idx: npt.ArrayLike) -> PlanningProblem:
        """The same problem on the candidates `idx` only (for example without the verification picks)."""
        i = np.asarray(idx, dtype=np.intp)
        return PlanningProblem(self.model, self.params, tuple(self.ids[k] for k in i), self.qs[i], self.kind,
                               self.rows[i], self.names, self.units, self.scaling, self.selection, self.noise,
                               dict(self.held))


def reference_configurations(model: KinematicModel, n: int = REFERENCE_CONFIGURATIONS) -> Array:
    """(n, n_joints) a deterministic, well-spread set within the joint limits (unscrambled Halton)."""
    from scipy.stats import qmc

    u = qmc.Halton(d=model.n_joints, scramble=False).random(n + 1)[1:]  # skip the corner point 0
    lim = model.joint_limits
    return lim[:, 0] + u * (lim[:, 1] - lim[:, 0])


def planning_problem(model: KinematicModel, qs: npt.ArrayLike, *, ids: Sequence[str] | None = None,
                     kind: str = "pose", subset: str | Sequence[str] = "complete",
                     params: npt.ArrayLike | None = None, noise: MeasurementNoise | None = None,
                     scaling: str = "unit") -> PlanningProblem:
    """Build the planning problem of a candidate pool.

    Args:
        model: the nominal model in the convention to identify in.
        qs: (g, n) candidate joint readings, rad or m.
        ids: (g,) candidate ids (default "c0000", "c0001", ...).
        kind: "pose" or "position" (what each configuration will measure).
        subset: "base-tool", "offsets-lengths", "complete", or parameter names (as for identify).
        params: (P,) the parameters to evaluate at (default the model's nominal).
        noise: the measurement noise for the whitening (default `MeasurementNoise()`).
        scaling: "none", "unit" or "expected" column scaling of the measures.

    Raises:
        SelectionError: an unknown kind or scaling, an empty pool, or parameters of the subset that no
            set of this pool's configurations can observe (named, with the dependency).
    """
    if kind not in ROWS_PER_CONFIGURATION:
        raise SelectionError(f"configurations are planned for 'pose' or 'position' measurements, got {kind!r}")
    if scaling not in ("none", "unit", "expected"):
        raise SelectionError(f"scaling must be none, unit or expected, got {scaling!r}")
    q = np.atleast_2d(np.asarray(qs, dtype=np.float64))
    if q.shape[0] == 0:
        raise SelectionError("the candidate pool is empty: add candidate configurations")
    if q.shape[1] != model.n_joints:
        raise SelectionError(f"candidates have {q.shape[1]} joint values, the robot has {model.n_joints} joints")
    ident = tuple(ids) if ids is not None else tuple(f"c{i:04d}" for i in range(q.shape[0]))
    if len(ident) != q.shape[0]:
        raise SelectionError(f"{len(ident)} ids for {q.shape[0]} candidates")
    p = np.array(model.nominal if params is None else params, dtype=np.float64)
    noise = noise or MeasurementNoise()
    rows = whitened_jacobian(model, p, q, kind, noise)
    P = model.n_params
    selection = select_parameters(model, rows.reshape(-1, P), subset)
    ref = select_parameters(model, whitened_jacobian(model, p, reference_configurations(model), kind, noise)
                            .reshape(-1, P), subset)
    names = model.param_names
    always = model.dependent_parameters()
    if selection.subset == "custom":
        missing = [n for n in selection.removed if n not in always]
    else:
        missing = [n for n in selection.removed if n not in ref.removed]
    if missing:
        reasons = "; ".join(f"{n}: {selection.removed[n]}" for n in missing)
        hint = ("widen the pool (more joint motion, more candidates)" if selection.subset != "custom"
                else "leave them out of the parameter list, or widen the pool")
        still = [model.joint_names[j] for j in range(model.n_joints) if np.ptp(q[:, j]) < 1e-9]
        if still:
            hint = f"joints {', '.join(still)} do not move in this pool; " + hint
        raise SelectionError(f"no set of configurations from this pool can observe {', '.join(missing)} "
                             f"({reasons}); {hint}")
    free = np.flatnonzero(selection.free)
    return PlanningProblem(model=model, params=p, ids=ident, qs=q, kind=kind,
                           rows=np.ascontiguousarray(rows[:, :, free]), names=tuple(names[i] for i in free),
                           units=tuple(model.param_units[i] for i in free), scaling=scaling, selection=selection,
                           noise=noise, held=dict(selection.removed))
