"""Simulated annealing for measurement configuration selection, as book section 12.IV describes it.

- State: m distinct candidates; initial state uniform (Q); move: replace a random member by a random
  candidate from outside the set (D), which satisfies Hajek's irreducibility and weak reversibility.
- Metropolis rule, the correct one (the book prints it inverted, notes section 1.7): a proposal with
  cost change dF <= 0 is accepted; an uphill one when xi < exp(-dF / T), xi ~ U[0, 1). At T = 0 only
  strict improvements are accepted (pairwise exchange, variant 1).
- Staged logarithmic schedule (12.4.2): T_l = G / ln(l k_s + 2) for chain l = floor(k / L), chains of
  L proposals (default m^2), so T_0 = G / ln 2 (12.4.5).
- Automatic T_0 from a target initial acceptance ratio chi_0 (12.4.3, 12.4.4), from a trial batch of
  random proposals from random states: with m_1 non-increasing and m_2 increasing trials of mean
  increase dF_ave, the book's T_0 = dF_ave / ln(1 / (2 chi_0 - 1)) assumes m_1 = m_2 and needs
  0.5 < chi_0 < 1 (the experiment's chi_0 = 0.5 would give T_0 = 0); the general form
  T_0 = dF_ave / ln(m_2 / (m_2 chi_0 - m_1 (1 - chi_0))) needs m_1 / (m_1 + m_2) < chi_0 < 1.
- Freezing: when fewer than `freeze_acceptance` of a chain's uphill proposals are accepted for
  `freeze_chains` chains in a row (or after `max_chains` chains), T is set to 0 and a greedy finish
  (pairwise exchange variant 1) runs from the best set found until `greedy_patience` proposals in a
  row fail. Restarts repeat the whole from new random states; the best set of all is returned.

Evaluation: "batched" (default) evaluates a run of proposals at once on the t x t matrices and is
exact: it speculates on the likely outcome (all rejected when acceptance is low: each proposal against
the current set; all accepted when it is high: the chain of swapped sets, by cumulative rank-r
updates), and keeps the decisions up to the first one that breaks the speculation, which is what a
sequential run would have decided. "sequential" evaluates one proposal at a time on the t x t matrix,
"svd" recomputes the SVD of the stacked Jacobian for every proposal (the slow reference). All three
draw the same random numbers, so they take the same path (up to round-off in near-ties).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from calib.identify import should_stop
from calib.select._base import (
    Cancel,
    InitialTemperature,
    Progress,
    SelectionResult,
    TracePoint,
    cost_delta,
    finish,
    initial_set,
    random_subsets,
)
from calib.select._engine import Run, run_lockstep, thresholds
from calib.select._measures import SelectionError, check_measure
from calib.select._problem import PlanningProblem

Array = npt.NDArray[np.float64]
Evaluation = Literal["batched", "sequential", "svd"]


def temperature(l: int, G: float, k_s: float = 1.0) -> float:
    """T_l = G / ln(l k_s + 2) (book eq. 12.4.2) for chain l >= 0."""
    if l < 0 or k_s <= 0:
        raise SelectionError(f"the schedule needs a chain index l >= 0 and k_s > 0, got l = {l}, k_s = {k_s}")
    return G / math.log(l * k_s + 2.0)


def chain_index(k: int, L: int) -> int:
    """l = floor(k / L): the chain of iteration k, chains of L iterations (book eq. 12.4.3)."""
    return k // L


def initial_temperature_from_acceptance(dF_ave: float, chi0: float, *, m1: int | None = None,
                                        m2: int | None = None) -> float:
    """T_0 for a target initial acceptance ratio chi0, from the mean uphill cost change dF_ave.

    Without m1, m2: the book's eq. 12.4.4, T_0 = dF_ave / ln(1 / (2 chi0 - 1)), which assumes m1 = m2
    and needs 0.5 < chi0 < 1. With the measured counts: T_0 = dF_ave / ln(m2 / (m2 chi0 - m1 (1 - chi0))),
    valid for m1 / (m1 + m2) < chi0 < 1.

    Raises:
        SelectionError: chi0 outside its valid range, or dF_ave not positive.
    """
    if not dF_ave > 0:
        raise SelectionError(f"the mean cost increase must be positive to set T0, got {dF_ave}")
    if m1 is None or m2 is None:
        if not 0.5 < chi0 < 1.0:
            raise SelectionError(f"chi0 = {chi0} is outside (0.5, 1): the book's T0 formula (12.4.4) assumes as many "
                                 "downhill as uphill trial moves and gives T0 <= 0 at chi0 <= 0.5 (the printed "
                                 "experiment's 0.5 is degenerate); choose chi0 in (0.5, 1), e.g. 0.9, or use the "
                                 "general formula")
        return dF_ave / math.log(1.0 / (2.0 * chi0 - 1.0))
    if m2 <= 0:
        raise SelectionError("no trial move increased the cost, so T0 cannot be set from chi0; give G instead")
    low = m1 / (m1 + m2)
    if not low < chi0 < 1.0:
        raise SelectionError(f"chi0 = {chi0} must lie in ({low:.3f}, 1): {m1} of {m1 + m2} trial moves did not "
                             "increase the cost, so a lower target acceptance is already reached at T0 = 0")
    return dF_ave / math.log(m2 / (m2 * chi0 - m1 * (1.0 - chi0)))


def metropolis_accept(dF: npt.ArrayLike, T: float, xi: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """The Metropolis test, the correct way round: accept when dF <= 0, or when xi < exp(-dF / T).

    Evaluated as dF < -T ln xi (`thresholds`), the same test, which every evaluation mode shares; at
    T = 0 only dF < 0 is accepted (greedy descent). The book prints exp(-dF/T) < xi (erratum).
    """
    return np.asarray(dF, dtype=np.float64) < thresholds(xi, T)


def estimate_initial_temperature(problem: PlanningProblem, m: int, *, measure: str, rng: np.random.Generator,
                                 chi0: float = 0.9, formula: str = "book", trials: int = 200) -> InitialTemperature:
    """T0 from `trials` random proposals, each from its own uniform random state."""
    if formula not in ("book", "general"):
        raise SelectionError(f"the T0 formula is 'book' or 'general', got {formula!r}")
    if trials < 2:
        raise SelectionError(f"T0 needs at least 2 trial moves, got {trials}")
    X = random_subsets(rng, problem.g, m, trials)
    pos = rng.integers(0, m, trials)
    ranks = rng.integers(0, problem.g - m, trials)
    gc = problem.gram_cost(measure)
    J = problem.rows[X].reshape(trials, -1, problem.t)
    A = np.matmul(np.swapaxes(J, 1, 2), J)
    outside = np.array([np.setdiff1d(np.arange(problem.g), x, assume_unique=True)[r] for x, r in zip(X, ranks,
                                                                                                   strict=True)])
    leaving = X[np.arange(trials), pos]
    A_new = A + (problem.gram_of(outside) - problem.gram_of(leaving))
    d = cost_delta(gc.costs(A_new, J.shape[1]), gc.costs(A, J.shape[1]))
    d = d[np.isfinite(d)]
    up = d[d > 0]
    m1, m2 = int(np.sum(d <= 0)), int(up.size)
    if m2 == 0:
        raise SelectionError(f"none of {trials} trial moves increased the cost, so T0 cannot be set from chi0; "
                             "give G instead")
    dF_ave = float(np.mean(up))
    T0 = (initial_temperature_from_acceptance(dF_ave, chi0) if formula == "book"
          else initial_temperature_from_acceptance(dF_ave, chi0, m1=m1, m2=m2))
    return InitialTemperature(T0=T0, G=T0 * math.log(2.0), dF_ave=dF_ave, m1=m1, m2=m2, chi0=chi0, formula=formula)


@dataclass(frozen=True)
class AnnealSettings:
    """Simulated-annealing settings (book section 12.IV.C).

    Attributes:
        G: the schedule constant of T_l = G / ln(l k_s + 2); None sets it from chi0 (G = T0 ln 2). The
            book's simulation uses G = 0.5 with cost Cond. G = 0 runs the greedy finish only.
        chi0: target initial acceptance ratio for the automatic T0.
        formula: "book" (12.4.4, m1 = m2) or "general" (measured m1, m2) for the automatic T0.
        trials: trial moves for the automatic T0 (default max(100, L)).
        k_s: cooling speed of the staged schedule (the book gives none: 1).
        chain_length: L, proposals per temperature (default m^2, the book's).
        max_chains: chains at T > 0 before the greedy finish at the latest.
        freeze_acceptance: a chain whose uphill proposals are accepted less often than this is frozen.
        freeze_chains: frozen chains in a row that end the annealing.
        greedy_patience: proposals in a row without improvement that end the greedy finish (default
            min(m (g - m), 10 L)).
        max_iterations: a cap on all proposals of a restart (None: no cap beyond the above).
        restarts: independent runs from new random states; the best set is returned.
        evaluation: "batched" (default, fastest), "sequential" or "svd" (the slow reference).
    """

    G: float | None = None
    chi0: float = 0.9
    formula: Literal["book", "general"] = "book"
    trials: int | None = None
    k_s: float = 1.0
    chain_length: int | None = None
    max_chains: int = 100
    freeze_acceptance: float = 0.01
    freeze_chains: int = 2
    greedy_patience: int | None = None
    max_iterations: int | None = None
    restarts: int = 1
    evaluation: Evaluation = "batched"

    def check(self) -> None:
        """Raise a SelectionError for settings out of range."""
        problems = []
        if self.G is not None and not self.G >= 0:
            problems.append(f"G must be >= 0, got {self.G}")
        if not self.k_s > 0:
            problems.append(f"k_s must be > 0, got {self.k_s}")
        for name in ("chain_length", "trials", "greedy_patience", "max_iterations"):
            v = getattr(self, name)
            if v is not None and v < 1:
                problems.append(f"{name} must be at least 1, got {v}")
        if self.max_chains < 1 or self.freeze_chains < 1 or self.restarts < 1:
            problems.append("max_chains, freeze_chains and restarts must be at least 1")
        if self.evaluation not in ("batched", "sequential", "svd"):
            problems.append(f"evaluation must be batched, sequential or svd, got {self.evaluation!r}")
        if problems:
            raise SelectionError("; ".join(problems))


def anneal(problem: PlanningProblem, m: int, *, measure: str = "O1", rng: np.random.Generator,
           settings: AnnealSettings | None = None, progress: Progress | None = None,
           cancel: Cancel = None) -> SelectionResult:
    """Choose m configurations of the pool by simulated annealing (book section 12.IV).

    Restart 0 draws from `rng` itself and restart i > 0 from the i-th generator spawned from it, so a
    restart's path does not depend on how the restarts are interleaved (lockstep or one by one).

    Args:
        problem: the candidate pool and its Jacobian.
        m: configurations to choose.
        measure: one of MEASURES; the cost is cond itself or the negative of the others.
        rng: the only source of randomness.
        settings: `AnnealSettings` (default: automatic T0 at chi0 = 0.9, L = m^2, k_s = 1).
        progress: called after every chain of every restart with a `TracePoint`.
        cancel: an Event or callable; when set, the best set so far is returned (cancelled=True).

    Raises:
        SelectionError: bad settings, m too large for the pool, or no full-rank set found.
    """
    check_measure(measure)
    s = settings or AnnealSettings()
    s.check()
    problem.check_size(m)
    started = time.perf_counter()
    g = problem.g
    L = s.chain_length or m * m
    rngs = [rng, *rng.spawn(s.restarts - 1)] if s.restarts > 1 else [rng]
    t0 = None
    if s.G is None:
        t0 = estimate_initial_temperature(problem, m, measure=measure, rng=rng, chi0=s.chi0, formula=s.formula,
                                          trials=s.trials or max(100, L))
        G = t0.G
    else:
        G = float(s.G)
    patience = s.greedy_patience or min(m * (g - m), 10 * L)
    cap = s.max_iterations
    runs = [Run(problem, initial_set(r_rng, g, m), measure, i, r_rng, s.evaluation) for i, r_rng in enumerate(rngs)]
    trace: list[TracePoint] = []

    def begin(run: Run) -> None:
        if run.stage == "anneal" and G <= 0:
            run.stage = "greedy"
        T = temperature(run.chain, G, s.k_s) if run.stage == "anneal" else 0.0
        run.start_block(L, T, L if cap is None else cap - run.done)

    for run in runs:
        begin(run)
    cancelled = False
    while any(r.stage != "done" for r in runs):
        if should_stop(cancel):
            cancelled = True
            break
        live = [r for r in runs if r.stage != "done"]
        together: set[str] = set()
        if s.evaluation == "batched":  # annealing restarts advance together (same decisions)
            group = [r for r in live if r.stage == "anneal"]
            if len(group) >= 2:
                run_lockstep(group)
                together.add("anneal")
        for run in live:
            if run.stage not in together:
                run.run_block(patience if run.stage == "greedy" else None)
        for run in live:
            processed, accepted, uphill, up_ok = run.counts
            run.done += processed
            point = TracePoint(run.done, run.T, run.state.cost, run.best_cost, accepted / max(processed, 1),
                               run.restart, run.stage)
            trace.append(point)
            if progress is not None:
                progress(point)
            run.refresh()
            capped = cap is not None and run.done >= cap
            if run.stage == "anneal":
                run.chain += 1
                run.frozen = run.frozen + 1 if uphill and up_ok / uphill < s.freeze_acceptance else 0
                if capped:
                    run.stage, run.reason = "done", f"stopped at {cap} iterations while annealing"
                elif run.frozen >= s.freeze_chains or run.chain >= s.max_chains:
                    run.stage = "greedy"
                    run.reason = (f"frozen after {run.chain} chains" if run.frozen >= s.freeze_chains
                                  else f"{run.chain} chains") + ", then a greedy finish from the best set"
                    run.restart_from_best()
            elif run.stopped:
                run.stage = "done"
                run.reason = (run.reason or "greedy") + f" until {patience} proposals in a row did not improve"
            elif capped:
                run.stage, run.reason = "done", (run.reason or "greedy") + f", stopped at {cap} iterations"
            if run.stage != "done":
                begin(run)
    best = min(runs, key=lambda r: (r.best_cost, r.restart))
    trace.sort(key=lambda p: (p.restart, p.iteration))
    settings_used = {**asdict(s), "G": G, "chain_length": L, "greedy_patience": patience}
    reasons = "; ".join(f"restart {r.restart}: {r.reason if r.stage == 'done' else 'cancelled'}" for r in runs) \
        if s.restarts > 1 else (runs[0].reason if runs[0].stage == "done" else "cancelled")
    return finish(problem, "sa", measure, best.best_members, trace=trace, evaluations=sum(r.evaluations for r in runs),
                  iterations=sum(r.done for r in runs), started=started, stop_reason=reasons, settings=settings_used,
                  initial_temperature=t0, cancelled=cancelled)


