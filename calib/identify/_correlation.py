"""Groups of strongly correlated parameters, and what would separate them, in one warning line.

Pairs with |r| > 0.9 link parameters into groups (connected components of that graph): within a group
the data determine combinations, not the individual values. For each group the summary says what
would separate them: configurations that spread the joints the group's links belong to (the share of
each joint's range the data cover), orientation measurements when only positions were measured, or
holding one parameter at nominal (the one whose variance the others inflate most, its variance
inflation factor (R^-1)_kk being the largest of the group).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from calib.identify._observations import Observations
from calib.identify._prior import parameter_kinds
from calib.models import KinematicModel

Array = npt.NDArray[np.float64]

#: |correlation| above which two parameters count as strongly correlated.
STRONG = 0.9


@dataclass(frozen=True)
class CorrelationGroup:
    """Parameters linked by strong correlations.

    Attributes:
        parameters: the group's names.
        pairs: (a, b, r) of every strongly correlated pair in the group.
        hold: the parameter to hold to separate the rest (largest variance inflation factor).
        joints: (joint name, share of its range the data cover) of the joints the group's links move with.
        position_only: the rows measured positions only.
        hold_has_tolerance: `hold` has a manufacturing tolerance, so a prior can hold it softly.
    """

    parameters: tuple[str, ...]
    pairs: tuple[tuple[str, str, float], ...]
    hold: str
    joints: tuple[tuple[str, float], ...]
    position_only: bool = False
    hold_has_tolerance: bool = False

    def advice(self) -> str:
        ways = []
        narrow = [(j, c) for j, c in self.joints if c < 0.8]
        if narrow:
            ways.append("more spread of " + ", ".join(f"{j} ({c:.0%} of its range used)" for j, c in narrow))
        elif self.joints:
            ways.append("configurations that move " + ", ".join(j for j, _ in self.joints) + " independently")
        if self.position_only:
            ways.append("orientation measurements (pose rows)")
        ways.append(f"holding {self.hold} at nominal" + (" (a prior does this softly)" if self.hold_has_tolerance
                                                         else ""))
        return " or ".join(ways)

    def as_dict(self) -> dict[str, object]:
        return {"parameters": list(self.parameters), "hold": self.hold,
                "pairs": [{"a": a, "b": b, "r": r} for a, b, r in self.pairs],
                "joints": [{"joint": j, "range_used": c} for j, c in self.joints], "separate_by": self.advice()}


def correlation_groups(corr: Array, names: list[str], model: KinematicModel,
                       obs: Observations) -> list[CorrelationGroup]:
    """The connected groups of |corr| > STRONG among the identified parameters `names`, largest first."""
    t = len(names)
    strong = (np.abs(corr) > STRONG) & ~np.eye(t, dtype=bool)
    label = list(range(t))

    def root(i: int) -> int:
        while label[i] != i:
            label[i] = label[label[i]]
            i = label[i]
        return i

    for a, b in zip(*np.nonzero(np.triu(strong, 1)), strict=True):
        label[root(int(a))] = root(int(b))
    members: dict[int, list[int]] = {}
    for i in range(t):
        if strong[i].any():
            members.setdefault(root(i), []).append(i)
    if not members:
        return []
    vif = np.diag(np.linalg.pinv(corr))
    lim = model.joint_limits
    span = lim[:, 1] - lim[:, 0]
    used = np.ptp(obs.qs, axis=0) / np.where(np.isfinite(span) & (span > 0), span, np.inf)
    kinds = parameter_kinds(model)
    out = []
    for idx in sorted(members.values(), key=lambda g: -len(g)):
        pairs = tuple((names[a], names[b], float(corr[a, b])) for a in idx for b in idx if a < b and strong[a, b])
        joints = sorted({j for i in idx for j in _joints_of(model, names[i])})
        hold = names[max(idx, key=lambda i: vif[i])]
        out.append(CorrelationGroup(tuple(names[i] for i in idx), pairs, hold,
                                    tuple((model.joint_names[j], float(min(used[j], 1.0))) for j in joints),
                                    obs.kind == "position", kinds[hold] != "base-tool"))
    return out


def _joints_of(model: KinematicModel, name: str) -> list[int]:
    """Indices of the joints whose motion the parameter's block sits between (none for BASE and TOOL)."""
    block = name.rsplit(".", 1)[0]
    if block in model.joint_names:
        return [model.joint_names.index(block)]
    m = re.fullmatch(r"link(\d+)", block)
    if m is None:
        return []
    k = int(m.group(1))  # link k lies between joints k and k + 1 (1-based)
    return [j for j in (k - 1, k) if j < model.n_joints]


def correlation_summary(groups: list[CorrelationGroup]) -> str:
    """One warning line for every group."""
    n_pairs = sum(len(g.pairs) for g in groups)
    parts = [f"{{{', '.join(g.parameters)}}} (|r| up to {max(abs(r) for *_, r in g.pairs):.3f}): separate them by "
             f"{g.advice()}" for g in groups]
    return (f"{n_pairs} strongly correlated parameter pair(s) (|r| > {STRONG}) in {len(groups)} group(s), whose "
            "individual values these configurations determine poorly: " + "; ".join(parts)
            + " (details under correlation_groups)")
