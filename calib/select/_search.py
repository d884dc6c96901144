"""Subset searches for Problem B (book section 12.III): random search, pairwise exchange, DETMAX, exhaustive.

Every search chooses m of the g candidates of a `PlanningProblem` to minimise the cost of a measure
(cond, or the negative of O1..O5 and D), works on the t x t information matrix (`IncrementalDesign`,
`GramCost`) and reports the chosen set's figures by the SVD path. Randomness comes only from the
`rng` argument; a `progress` callback receives `TracePoint`s, and `cancel` (an Event or a callable)
stops a search early with the best set found so far.

- Uniform random search (12.III.A): the best of N random subsets.
- Pairwise exchange (12.III.B), variant 1: propose swapping a random member for a random outside
  candidate, keep the swap only if the cost falls (simulated annealing at T = 0); variant 2: scan
  every (member, candidate) swap systematically in list order, taking each improvement as it is found,
  until a whole pass finds none.
- DETMAX-style exchange (Mitchell 1974; the FIGAROH toolbox's `Detmax`): add the candidate that
  improves the criterion most, remove the member whose removal costs least, until the removed one is
  the one just added.
- Exhaustive enumeration of all C(g, m) subsets, for small pools (the true Problem-B optimum).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from collections.abc import Iterator

import numpy as np
import numpy.typing as npt

from calib.identify import should_stop
from calib.select._anneal import AnnealSettings, anneal
from calib.select._base import (
    Cancel,
    Progress,
    SelectionResult,
    TracePoint,
    cost_delta,
    finish,
    initial_set,
    random_subsets,
)
from calib.select._measures import IncrementalDesign, SelectionError, check_measure
from calib.select._problem import PlanningProblem

Array = npt.NDArray[np.float64]


def state_space_size(g: int, m: int, *, ordered: bool = True) -> int:
    """The number of states of m configurations from a pool of g.

    Ordered stacks with repetition, g^m, as the book counts them (section 12.IV.B: 19 values per joint
    of a 2R arm give g = 19^2 candidates and 19^4 = 130321 states of 2 configurations); or the distinct
    subsets the searches here visit, C(g, m).
    """
    return g**m if ordered else math.comb(g, m)


def subset_costs(problem: PlanningProblem, measure: str, subsets: npt.ArrayLike) -> Array:
    """(N,) the costs of N subsets (N, m) of pool indices, batched on the t x t path."""
    S = np.asarray(subsets, dtype=np.intp)
    J = problem.rows[S].reshape(S.shape[0], -1, problem.t)
    A = np.matmul(np.swapaxes(J, 1, 2), J)
    return problem.gram_cost(measure).costs(A, J.shape[1])


def _best_of_batches(problem: PlanningProblem, measure: str, batches: Iterator[npt.NDArray[np.intp]], label: str,
                     progress: Progress | None, cancel: Cancel) -> tuple[list[int], list[TracePoint], int, bool]:
    """The cheapest subset over batches of subsets (each (b, m)): (best, trace, subsets seen, cancelled).

    Ties keep the first subset seen. Cancellation is honoured between batches once a best exists.
    """
    best_cost, best = np.inf, None
    done, trace, cancelled = 0, [], False
    for S in batches:
        if should_stop(cancel) and best is not None:
            cancelled = True
            break
        c = subset_costs(problem, measure, S)
        k = int(np.argmin(c))
        if best is None or c[k] < best_cost:
            best_cost, best = float(c[k]), S[k]
        done += S.shape[0]
        point = TracePoint(done, float("nan"), float(c[k]), best_cost, float("nan"), 0, label)
        trace.append(point)
        if progress is not None:
            progress(point)
    assert best is not None
    return [int(i) for i in best], trace, done, cancelled


def random_search(problem: PlanningProblem, m: int, *, measure: str = "O1", rng: np.random.Generator,
                  n_subsets: int = 1000, batch: int = 256, progress: Progress | None = None,
                  cancel: Cancel = None) -> SelectionResult:
    """Uniform random search (book section 12.III.A): the best of `n_subsets` random m-subsets."""
    check_measure(measure)
    problem.check_size(m)
    if n_subsets < 1:
        raise SelectionError(f"random search needs at least one subset, got {n_subsets}")
    started = time.perf_counter()

    def batches() -> Iterator[npt.NDArray[np.intp]]:
        done = 0
        while done < n_subsets:
            S = random_subsets(rng, problem.g, m, min(batch, n_subsets - done))
            done += S.shape[0]
            yield S

    best, trace, done, cancelled = _best_of_batches(problem, measure, batches(), "random", progress, cancel)
    return finish(problem, "random", measure, best, trace=trace, evaluations=done, started=started,
                  stop_reason="cancelled" if cancelled else f"{done} random subsets",
                  settings={"n_subsets": n_subsets}, cancelled=cancelled)


def pairwise_exchange(problem: PlanningProblem, m: int, *, measure: str = "O1", rng: np.random.Generator,
                      variant: int = 1, patience: int | None = None, chain_length: int | None = None,
                      max_iterations: int | None = None, max_passes: int = 100, progress: Progress | None = None,
                      cancel: Cancel = None) -> SelectionResult:
    """Pairwise exchange (book section 12.III.B) from a random initial set.

    Variant 1 proposes random swaps (a random member for a random outside candidate, the SA move) and
    keeps one only when the cost falls, until `patience` proposals in a row fail (default
    min(m (g - m), 10 m^2)) or `max_iterations`; its random numbers are drawn in blocks of
    `chain_length` (default m^2), as simulated annealing draws them, so that SA at T = 0 takes the
    same path. Variant 2 scans the swaps of each member position with every outside candidate in pool
    order, taking each improvement when found, and repeats until a pass improves nothing (a 1-swap
    local optimum) or `max_passes`.
    """
    check_measure(measure)
    problem.check_size(m)
    if variant not in (1, 2):
        raise SelectionError(f"pairwise exchange has variants 1 and 2, got {variant}")
    if variant == 2:
        started = time.perf_counter()
        state = IncrementalDesign(problem, initial_set(rng, problem.g, m), measure)
        return _systematic(problem, state, measure, max_passes, started, progress, cancel)
    # Variant 1 is simulated annealing at T = 0 (its greedy finish from a random set): the same engine.
    L = chain_length or m * m
    patience = patience or min(m * (problem.g - m), 10 * L)
    result = anneal(problem, m, measure=measure, rng=rng, progress=progress, cancel=cancel,
                    settings=AnnealSettings(G=0.0, chain_length=L, greedy_patience=patience,
                                            max_iterations=max_iterations))
    reason = "cancelled" if result.cancelled else f"{max_iterations} iterations" \
        if max_iterations is not None and result.iterations >= max_iterations \
        else f"{patience} proposals in a row without improvement"
    return dataclasses.replace(result, method="pairwise", stop_reason=reason,
                               settings={"variant": 1, "patience": patience, "chain_length": L,
                                         "max_iterations": max_iterations})


def _systematic(problem: PlanningProblem, state: IncrementalDesign, measure: str, max_passes: int, started: float,
                progress: Progress | None, cancel: Cancel) -> SelectionResult:
    trace: list[TracePoint] = []
    evaluations, reason, cancelled = 0, f"{max_passes} passes", False
    for n_pass in range(max_passes):
        improved = 0
        for position in range(state.m):
            if should_stop(cancel):
                cancelled, reason = True, "cancelled"
                break
            # The outside candidates in pool order; after a swap the scan goes on down the same list.
            order = np.argsort(state.outside, kind="stable").tolist()
            k = 0
            while k < len(order):
                ranks = order[k:]
                c, A = state.swap_costs(np.full(len(ranks), position), ranks)
                evaluations += len(ranks)
                better = np.flatnonzero(cost_delta(c, state.cost) < 0)
                if better.size == 0:
                    break
                f = int(better[0])
                state.apply_swap(position, ranks[f], A_new=A[f], cost=float(c[f]))
                improved += 1
                k += f + 1
        point = TracePoint(evaluations, 0.0, state.cost, state.cost, float("nan"), 0, "pass")
        trace.append(point)
        if progress is not None:
            progress(point)
        state.refresh()
        if cancelled:
            break
        if improved == 0:
            reason = f"a full pass ({n_pass + 1}) found no improving swap"
            break
    return finish(problem, "pairwise-systematic", measure, state.members, trace=trace, evaluations=evaluations,
                  started=started, stop_reason=reason, settings={"variant": 2, "max_passes": max_passes},
                  cancelled=cancelled)


def detmax(problem: PlanningProblem, m: int, *, measure: str = "D", rng: np.random.Generator,
           max_iterations: int = 1000, progress: Progress | None = None, cancel: Cancel = None) -> SelectionResult:
    """DETMAX-style exchange (Mitchell 1974, as in the FIGAROH toolbox) from a random initial set.

    Each step adds the outside candidate whose addition gives the lowest cost of the m + 1 set, then
    removes the member whose removal gives the lowest cost of the m set; it stops when the removed
    configuration is the one just added (no exchange improves) or after `max_iterations` steps. With
    the D (or O1) measure this is Mitchell's determinant maximisation; other measures take its place.
    """
    check_measure(measure)
    problem.check_size(m)
    started = time.perf_counter()
    members = initial_set(rng, problem.g, m)
    gc = problem.gram_cost(measure)
    r = problem.rows_per_configuration
    A = problem.gram_of(np.asarray(members)).sum(axis=0)
    trace: list[TracePoint] = []
    evaluations, reason, cancelled = 0, f"{max_iterations} exchanges", False
    for step in range(max_iterations):
        if should_stop(cancel):
            cancelled, reason = True, "cancelled"
            break
        inside = set(members)
        outside = np.array([i for i in range(problem.g) if i not in inside])
        c_add = gc.costs(A + problem.gram_of(outside), (m + 1) * r)
        added = int(outside[int(np.argmin(c_add))])
        plus = [*members, added]
        A_plus = A + problem.gram_of([added])[0]
        c_rem = gc.costs(A_plus - problem.gram_of(plus), m * r)
        k = int(np.argmin(c_rem))
        removed = plus[k]
        evaluations += outside.size + len(plus)
        members = plus[:k] + plus[k + 1:]
        A = problem.gram_of(np.asarray(members)).sum(axis=0)
        current = float(c_rem[k])
        point = TracePoint(evaluations, float("nan"), current, current, float("nan"), 0, "detmax")
        trace.append(point)
        if progress is not None:
            progress(point)
        if removed == added:
            reason = f"converged after {step + 1} exchanges (the candidate added was the one removed)"
            break
    return finish(problem, "detmax", measure, members, trace=trace, evaluations=evaluations, started=started,
                  stop_reason=reason, settings={"max_iterations": max_iterations}, cancelled=cancelled)


def exhaustive_search(problem: PlanningProblem, m: int, *, measure: str = "O1", max_subsets: int = 2_000_000,
                      batch: int = 8192, progress: Progress | None = None, cancel: Cancel = None) -> SelectionResult:
    """Every m-subset of the pool (C(g, m) of them): the exact optimum of Problem B, for small pools.

    Ties keep the first subset in lexicographic order.
    """
    check_measure(measure)
    problem.check_size(m)
    total = math.comb(problem.g, m)
    if total > max_subsets:
        raise SelectionError(f"C({problem.g}, {m}) = {total} subsets are too many to enumerate (limit "
                             f"{max_subsets}); use sa, pairwise or detmax")
    started = time.perf_counter()
    combos = itertools.combinations(range(problem.g), m)

    def batches() -> Iterator[npt.NDArray[np.intp]]:
        while chunk := list(itertools.islice(combos, batch)):
            yield np.array(chunk, dtype=np.intp)

    best, trace, done, cancelled = _best_of_batches(problem, measure, batches(), "exhaustive", progress, cancel)
    return finish(problem, "exhaustive", measure, best, trace=trace, evaluations=done, started=started,
                  stop_reason="cancelled" if cancelled else f"all {total} subsets",
                  settings={"max_subsets": max_subsets}, cancelled=cancelled)
