"""Which parameters to identify: named subsets, and automatic elimination of the redundant ones.

Subsets (book section 13.2, Q3): "base-tool" (what any controller accepts), "offsets-lengths" (joint
offsets and link lengths plus base and tool, what many controllers expose), "complete" (the model's
independent set), or a user-chosen list of names. Before solving, every parameter that the data
cannot separate from the others is held at its initial value and reported with the reason: the
convention's rule (book 3.3.3, 3.6.3, 5.IV.C) when it applies, otherwise the numerical dependency found
in the whitened Jacobian at the start point, named as a combination ("link3.d - link2.d").
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from calib.errors import CalibrationError
from calib.identify._observability import describe_direction
from calib.models import KinematicModel, Singularity, greedy_independent

Array = npt.NDArray[np.float64]
SUBSETS: tuple[str, ...] = ("base-tool", "offsets-lengths", "complete")

_LENGTH_AND_OFFSET_FIELDS = {
    "dh": ("theta", "d", "a"), "hayati": ("theta", "d", "a"), "urdf": ("offset", "x", "y", "z"),
    "cpc": ("lx", "ly", "lz"), "mcpc": ("lx", "ly", "lz"),
}


@dataclass(frozen=True)
class ParameterSelection:
    """The parameters to identify.

    Attributes:
        subset: the subset asked for.
        free: (n_params,) True for the identified parameters.
        removed: parameters of the subset held fixed, each with the reason.
        n_expected: the parameters the subset has before the data are consulted (the convention's rule
            applied): what the measurement count must exceed.
    """

    subset: str
    free: npt.NDArray[np.bool_]
    removed: dict[str, str] = field(default_factory=dict)
    n_expected: int = 0

    @property
    def n_free(self) -> int:
        return int(self.free.sum())


def subset_candidates(model: KinematicModel, subset: str | Sequence[str]) -> tuple[str, list[str]]:
    """The subset's label and its candidate parameter names, before elimination."""
    names = list(model.param_names)
    if isinstance(subset, str) and subset in SUBSETS:
        in_ends = [n for n in names if n.startswith(("base.", "tool."))]
        if subset == "base-tool":
            return subset, in_ends
        if subset == "complete":
            return subset, names
        fields = _LENGTH_AND_OFFSET_FIELDS[model.convention]
        return subset, [n for n in names if n in in_ends or n.rsplit(".", 1)[1] in fields]
    chosen = [subset] if isinstance(subset, str) else list(subset)
    if isinstance(subset, str) and "," in subset:
        chosen = [s.strip() for s in subset.split(",") if s.strip()]
    unknown = [n for n in chosen if n not in names]
    if unknown:
        raise CalibrationError(f"unknown parameters {unknown}; use one of the subsets {', '.join(SUBSETS)} or "
                               f"names of this {model.convention} model such as {names[0]}, {names[-1]}")
    return "custom", chosen


def select_parameters(model: KinematicModel, J: npt.ArrayLike, subset: str | Sequence[str]) -> ParameterSelection:
    """Choose the identifiable parameters of `subset` from the whitened Jacobian J (rows, n_params).

    The convention's independent parameters are preferred, so that its own choice of what to hold fixed
    is kept where the data allow it; anything else the data cannot separate is held too.
    """
    J = np.asarray(J, dtype=np.float64)
    label, candidates = subset_candidates(model, subset)
    rule = model.redundant()
    names = list(model.param_names)
    always = model.dependent_parameters()  # never free, whatever the subset
    cand = [n for n in candidates if n not in always]
    order = [names.index(n) for n in cand if n not in rule] + [names.index(n) for n in cand if n in rule]
    keep = greedy_independent(J, order)
    free = np.zeros(len(names), dtype=bool)
    free[np.flatnonzero(keep)] = True
    removed: dict[str, str] = {}
    kept_idx = np.flatnonzero(free)
    singular = {s.block: s for s in model.singularities()}
    for n in candidates:
        k = names.index(n)
        if free[k]:
            continue
        if n in rule and (n in always or label == "complete"):
            removed[n] = rule[n]
            continue
        removed[n] = _dependency_reason(J, k, kept_idx, names, singular)
    if not free.any():
        raise CalibrationError(f"none of the parameters of subset {label!r} is observable from these measurements")
    n_expected = sum(1 for n in cand if n not in rule or label != "complete")
    return ParameterSelection(label, free, removed, n_expected)


def _dependency_reason(J: Array, k: int, kept: npt.NDArray[np.intp], names: list[str],
                       singular: Mapping[str, Singularity]) -> str:
    col = J[:, k]
    if np.linalg.norm(col) == 0:
        return "has no effect on the measurements (its Jacobian column is zero)"
    coef, *_ = np.linalg.lstsq(J[:, kept], col, rcond=None)
    direction = np.zeros(len(names))
    direction[k] = 1.0
    direction[kept] = -coef
    involved = [names[i] for i in np.flatnonzero(np.abs(direction) > 0.05 * np.abs(direction).max())]
    combo = describe_direction(direction[np.abs(direction) > 0.05 * np.abs(direction).max()], involved)
    why = f"{combo} is not observable from these measurements, so {names[k]} is held at its start value"
    blocks = {n.split(".")[0] for n in involved}
    for block in sorted(blocks):
        s = singular.get(block)
        if s is not None and s.kind == "dh_parallel":
            i = int(block.removeprefix("link"))
            why = (f"{combo} is not observable: joints {i} and {i + 1} are parallel, so {names[k]} is held at its "
                   "start value (the Hayati or CPC model has no such dependency)")
    return why
