"""What every subset search shares (book section 12.III and 12.IV): the result and its trace, the
uniform random draws of sets and swap proposals, the tie rule, and the check of the chosen set.

:mod:`calib.select._search` (random search, pairwise exchange, DETMAX) and
:mod:`calib.select._anneal` (simulated annealing) both build on this module.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from calib.io import finite_or_none
from calib.select._measures import Measures, SelectionError
from calib.select._problem import PlanningProblem

Array = npt.NDArray[np.float64]
Cancel = threading.Event | Callable[[], bool] | None
#: Relative cost changes this small are round-off: a tie, neither better nor worse.
TIE_RTOL = 1e-12


@dataclass(frozen=True)
class TracePoint:
    """The state of a search after a chain (SA), a block of proposals, a pass or a step.

    Attributes:
        iteration: proposals (moves) evaluated so far in this restart.
        temperature: the temperature of the chain (0 for greedy stages, nan where there is none).
        current: cost of the current set.
        best: cost of the best set so far.
        acceptance: accepted / proposed moves over the chain or block.
        restart: the restart the point belongs to (0-based).
        stage: "anneal", "greedy", "random", "pass", "detmax".
    """

    iteration: int
    temperature: float
    current: float
    best: float
    acceptance: float
    restart: int = 0
    stage: str = "search"

    def as_dict(self) -> dict[str, Any]:
        return {"iteration": self.iteration, "temperature": finite_or_none(self.temperature),
                "current": finite_or_none(self.current), "best": finite_or_none(self.best),
                "acceptance": finite_or_none(self.acceptance), "restart": self.restart, "stage": self.stage}


Progress = Callable[[TracePoint], None]


@dataclass(frozen=True, eq=False)
class SelectionResult:
    """The configuration set a search chose.

    Attributes:
        method: "sa", "pairwise", "pairwise-systematic", "random", "detmax" or "exhaustive".
        measure: the measure optimised.
        members: (m,) the chosen pool indices, ascending.
        ids: (m,) their candidate ids.
        cost: the cost of the set (`cost_of(measure, value)`), by the SVD path.
        measures: every measure of the set, by the SVD path.
        trace: the convergence trace.
        iterations: proposals (moves) decided, over all restarts.
        evaluations: cost evaluations made (batched evaluation also evaluates proposals it then drops).
        seconds: wall time of the search.
        stop_reason: why the search ended.
        settings: the settings used (JSON-ready).
        initial_temperature: simulated annealing's automatic T0, when it was estimated.
        cancelled: True when `cancel` stopped the search (the set is the best found until then).
    """

    method: str
    measure: str
    members: tuple[int, ...]
    ids: tuple[str, ...]
    cost: float
    measures: Measures
    trace: tuple[TracePoint, ...]
    iterations: int
    evaluations: int
    seconds: float
    stop_reason: str
    settings: dict[str, Any] = field(default_factory=dict)
    initial_temperature: InitialTemperature | None = None
    cancelled: bool = False

    @property
    def value(self) -> float:
        """The optimised measure's value for the chosen set."""
        return self.measures.value(self.measure)


def cost_delta(new: npt.ArrayLike, old: npt.ArrayLike) -> Array:
    """new - old, with round-off-sized changes set to 0 (ties) and inf - inf a tie as well."""
    a = np.asarray(new, dtype=np.float64)
    b = np.asarray(old, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        d = a - b
        tie = np.abs(d) <= TIE_RTOL * np.maximum(np.abs(a), np.abs(b))
    return np.where(np.isnan(d) | (np.isfinite(d) & tie), 0.0, d)


@dataclass(frozen=True)
class InitialTemperature:
    """The automatic initial temperature (book section 12.IV.C.a).

    Attributes:
        T0: the initial temperature, cost units.
        G: the schedule constant T0 ln 2 (eq. 12.4.5).
        dF_ave: mean cost increase of the uphill trial moves.
        m1: trial moves that did not increase the cost.
        m2: trial moves that increased it.
        chi0: the target initial acceptance ratio.
        formula: "book" (m1 = m2 assumed) or "general" (measured m1, m2).
    """

    T0: float
    G: float
    dF_ave: float
    m1: int
    m2: int
    chi0: float
    formula: str


def initial_set(rng: np.random.Generator, g: int, m: int) -> list[int]:
    """A uniform random m-subset of range(g), in draw order (the book's uniform Q)."""
    return [int(i) for i in rng.choice(g, size=m, replace=False)]


def draw_proposals(rng: np.random.Generator, m: int, n_outside: int,
                   n: int) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], Array]:
    """n proposals: member positions (n,), outside ranks (n,) and the uniforms xi (n,) of their tests.

    Every search built on swaps draws its random numbers with this, one block (an SA chain) at a
    time, so that runs that evaluate differently (batched, sequential, SVD) take identical paths.
    """
    return rng.integers(0, m, n), rng.integers(0, n_outside, n), rng.random(n)


def finish(problem: PlanningProblem, method: str, measure: str, members: Sequence[int], *, trace: list[TracePoint],
           evaluations: int, started: float, stop_reason: str, settings: dict[str, Any], iterations: int | None = None,
           initial_temperature: InitialTemperature | None = None, cancelled: bool = False) -> SelectionResult:
    """The result of a search: the set's figures by the SVD path, checked for full rank."""
    chosen = tuple(sorted(int(i) for i in members))
    figures = problem.measures(list(chosen))
    if not np.isfinite(figures.cond):
        raise SelectionError(f"the best set of {len(chosen)} configurations found does not observe all {problem.t} "
                             "parameters (its Jacobian is rank-deficient): increase m or widen the pool")
    return SelectionResult(method=method, measure=measure, members=chosen, ids=tuple(problem.ids[i] for i in chosen),
                           cost=figures.cost(measure), measures=figures, trace=tuple(trace),
                           iterations=evaluations if iterations is None else iterations, evaluations=evaluations,
                           seconds=time.perf_counter() - started, stop_reason=stop_reason, settings=settings,
                           initial_temperature=initial_temperature, cancelled=cancelled)


def random_subsets(rng: np.random.Generator, g: int, m: int, n: int) -> npt.NDArray[np.intp]:
    """(n, m) uniform random m-subsets of range(g) (the m smallest of g uniform keys, ascending)."""
    keys = rng.random((n, g))
    return np.sort(np.argpartition(keys, m - 1, axis=1)[:, :m], axis=1)
