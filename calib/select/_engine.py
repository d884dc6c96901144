"""The inner loop of simulated annealing: evaluating blocks of proposals, exactly and fast.

A run (one restart) works through blocks of proposals drawn in advance: member positions, outside
ranks and the Metropolis thresholds theta = -T ln xi, so that a proposal of cost change dF is accepted
exactly when dF < theta (xi < exp(-dF / T) written the other way round; ties dF = 0 pass at T > 0, and
at T = 0, theta = 0, only strict improvements do).

Evaluation modes, all taking the same decisions (up to round-off in near-ties):

- "svd": the SVD of the stacked Jacobian for every proposal (the slow reference);
- "sequential": one proposal at a time on the t x t matrix (rank-r update, Cholesky or eigenvalues);
- "batched": several proposals per numpy call. One run speculates: when acceptance is low, a chunk of
  proposals is evaluated against the current set and the first accepted one is taken (a rejected
  proposal leaves the set unchanged, so it is what a sequential run takes); when acceptance is high, the
  chain of sets that accepting every proposal would give is evaluated (cumulative rank-r updates) and
  kept up to the first rejection. For O1 and D, once acceptance is rare (late annealing, the greedy
  finish), proposals against one set are judged by the determinant lemma (`SwapLogDet`: r x r factors
  per proposal after one set-up per set) instead of a t x t Cholesky factor each, about twice as fast
  at t = 30; chunks are kept to 32 t x t matrices, beyond which they leave the cache and cost more per
  matrix. Several restarts in the annealing stage advance in lockstep, one proposal each per step, in
  one batched evaluation: interpreter overhead is a large part of the cost per move at this size, and
  it is shared.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from calib.select._base import TIE_RTOL, draw_proposals
from calib.select._measures import DET_MEASURES, IncrementalDesign, SwapLogDet
from calib.select._problem import PlanningProblem

Array = npt.NDArray[np.float64]
#: The determinant lemma costs about 45 us to set up per set and saves about 1 us per proposal against
#: it (t = 30, r = 6), so it is used when fewer than one proposal in this many is accepted.
LEMMA_BELOW_ACCEPTANCE = 1.0 / 64
LEMMA_BATCH_MAX = 128


def thresholds(xi: npt.ArrayLike, T: float) -> Array:
    """theta = -T ln xi: the largest cost increase the Metropolis test with uniform xi accepts (0 at T = 0)."""
    x = np.asarray(xi, dtype=np.float64)
    if T <= 0:
        return np.zeros_like(x)
    with np.errstate(divide="ignore"):
        return -T * np.log(x)


def _delta(new: float, old: float) -> float:
    """Scalar `cost_delta`: new - old, with round-off-sized changes and inf - inf ties (0)."""
    if new == old:  # inf == inf included
        return 0.0
    d = new - old
    tol = TIE_RTOL * (abs(new) if abs(new) > abs(old) else abs(old))
    return 0.0 if (-tol <= d <= tol and tol != math.inf) else d


class Run:
    """One restart of simulated annealing: its set, schedule position, current block and counters.

    Attributes:
        restart: the restart number.
        rng: the restart's own generator (restart 0 the caller's, the others spawned from it).
        state: the configuration set and its J^T J.
        stage: "anneal", "greedy" or "done".
        chain: the index l of the current (or next) annealing chain.
        T: the temperature of the current block.
        done: proposals processed.
        counts: [processed, accepted, uphill, uphill accepted] of the current block.
        rejections: proposals rejected in a row (the greedy stage's patience).
        best_cost, best_members: the best set so far.
    """

    def __init__(self, problem: PlanningProblem, members: list[int], measure: str, restart: int,
                 rng: np.random.Generator, evaluation: str) -> None:
        self.problem = problem
        self.measure = measure
        self.restart = restart
        self.rng = rng
        self.evaluation = evaluation
        self.state = IncrementalDesign(problem, members, measure)
        self.stage = "anneal"
        self.chain = self.frozen = self.done = self.rejections = self.evaluations = 0
        self.reason = ""
        self.T = 0.0
        self.pos: list[int] = []
        self.rank: list[int] = []
        self.theta: list[float] = []
        self.pos_arr = np.zeros(0, dtype=np.int64)
        self.theta_arr = np.zeros(0)
        self.slot = 0
        self.counts = [0, 0, 0, 0]
        self.stopped = False  # the block ended on patience
        self.p_accept = 0.5  # running estimate: steers the speculation only, never a decision
        self.batch_max = 32  # t x t matrices per chunk (beyond about 40 they leave the cache)
        self._A_without: Array | None = None
        self._lemma: SwapLogDet | None = None
        self._lemma_failed = False
        self._svd_cost()
        self.best_cost = self.state.cost
        self.best_members = list(self.state.members)

    # ----------------------------------------------------------------------------------------------
    # Bookkeeping.

    def _svd_cost(self) -> None:
        if self.evaluation == "svd":
            self.state.cost = self.problem.measures(self.state.members).cost(self.measure)

    def refresh(self) -> None:
        """Rebuild J^T J from the members (bounds round-off; every mode does it after every block)."""
        self.state.refresh()
        # The same members: A differs from the one the caches were built from by round-off only.
        if self._lemma is None or self._lemma.members != self.state.members:
            self._state_changed()
        self._svd_cost()

    def restart_from_best(self) -> None:
        self.state = IncrementalDesign(self.problem, self.best_members, self.measure)
        self._state_changed()
        self._svd_cost()
        self.rejections = 0

    def _state_changed(self) -> None:
        self._A_without = None
        self._lemma = None
        self._lemma_failed = False

    def _lemma_for_state(self) -> SwapLogDet | None:
        """The determinant-lemma evaluator of the current set, when it pays (O1 or D, rare acceptance)."""
        if self._lemma is None and not self._lemma_failed and self.measure in DET_MEASURES \
                and self.p_accept < LEMMA_BELOW_ACCEPTANCE:
            try:
                self._lemma = SwapLogDet(self.problem, self.state.members, self.state.A)
            except np.linalg.LinAlgError:  # a singular set: the direct Cholesky path handles it
                self._lemma_failed = True
        return self._lemma

    def start_block(self, L: int, T: float, room: int) -> None:
        """Draw the next L proposals (always L, whatever is used, so that every mode draws alike)."""
        pos, rank, xi = draw_proposals(self.rng, self.state.m, len(self.state.outside), L)
        n = min(L, room)
        self.T = T
        self.pos_arr, self.theta_arr = pos[:n], thresholds(xi[:n], T)
        self.pos, self.rank, self.theta = pos[:n].tolist(), rank[:n].tolist(), self.theta_arr.tolist()
        self.slot = 0
        self.counts = [0, 0, 0, 0]
        self.stopped = False

    @property
    def in_block(self) -> bool:
        return self.slot < len(self.pos) and not self.stopped

    def _swap(self, p: int, r: int) -> None:
        st = self.state
        st.members[p], st.outside[r] = st.outside[r], st.members[p]

    def _note_best(self) -> None:
        if self.state.cost < self.best_cost:
            self.best_cost = self.state.cost
            self.best_members = list(self.state.members)

    def _decide(self, d: float, j: int, patience: int | None) -> bool:
        """Tally proposal j of the block with cost change d; True when accepted."""
        ok = d < self.theta[j]
        c = self.counts
        c[0] += 1
        if d > 0:
            c[2] += 1
            c[3] += ok
        if ok:
            c[1] += 1
            self.rejections = 0
        else:
            self.rejections += 1
            if patience is not None and self.rejections >= patience:
                self.stopped = True
        return ok

    # ----------------------------------------------------------------------------------------------
    # One run on its own.

    def run_block(self, patience: int | None) -> None:
        """Process the rest of the current block ("svd", "sequential" or the speculative "batched")."""
        if self.evaluation == "batched":
            self._speculative(patience)
            return
        st = self.state
        while self.in_block:
            j = self.slot
            p, r = self.pos[j], self.rank[j]
            A = None
            if self.evaluation == "svd":
                trial = st.members[:]
                trial[p] = st.outside[r]
                c = self.problem.measures(trial).cost(self.measure)
            else:
                cs, As = st.swap_costs([p], [r])
                c, A = float(cs[0]), As[0]
            self.evaluations += 1
            self.slot += 1
            if self._decide(_delta(c, st.cost), j, patience):
                if A is None:  # svd: the index lists only; refresh() rebuilds A from the members
                    self._swap(p, r)
                    st.cost = c
                else:
                    st.apply_swap(p, r, A_new=A, cost=c)
                self._note_best()

    def _speculative(self, patience: int | None) -> None:
        """The batched evaluation of one run: chunks that speculate on all-rejected or all-accepted."""
        st, problem = self.state, self.problem
        gc = st.gram_cost
        gram_of, costs = problem.gram_of, gc.costs
        members, outside, pos, rank = st.members, st.outside, self.pos, self.rank
        while self.in_block:
            k, n = self.slot, len(pos)
            speculate_accept = self.T > 0 and self.p_accept > 0.5
            q = (1.0 - self.p_accept) if speculate_accept else self.p_accept
            # Chunk length near sqrt(2 c0 / (c1 q)): c0 the fixed cost of a numpy round, c1 the cost per
            # evaluated set (about 10 : 1 here), q the chance that a proposal breaks the speculation.
            cap = LEMMA_BATCH_MAX if self._lemma is not None else self.batch_max
            b = int(min(cap, max(2, math.ceil(math.sqrt(20.0 / max(q, 1e-4))))))
            if patience is not None:
                b = min(b, patience - self.rejections)
            e = min(n, k + b)
            if speculate_accept:
                # The sets if every proposal is accepted: A_j = A + sum_{i <= j} (G_in,i - G_out,i).
                mem, moved = members[:], {}
                ins, outs = [], []
                for j in range(k, e):
                    p, r = pos[j], rank[j]
                    i = moved.get(r, -1)
                    if i < 0:
                        i = outside[r]
                    ins.append(i)
                    outs.append(mem[p])
                    moved[r], mem[p] = mem[p], i
                nb = e - k
                X = gram_of(ins + outs)
                # The running sum as one small matrix product (numpy's cumsum over axis 0 is slow here).
                A_seq = (np.tri(nb) @ (X[:nb] - X[nb:]).reshape(nb, -1)).reshape(X[:nb].shape)
                A_seq += st.A
                F = costs(A_seq, st.n_rows).tolist()
                n_ok, prev = 0, st.cost
                for j in range(nb):
                    if not self._decide(_delta(F[j], prev), k + j, patience):
                        break
                    n_ok, prev = n_ok + 1, F[j]
                    self._swap(pos[k + j], rank[k + j])
                    if F[j] < self.best_cost:
                        self.best_cost, self.best_members = F[j], members[:]
                used = min(nb, n_ok + 1)
                if n_ok:
                    st.A = A_seq[n_ok - 1].copy()
                    st.cost = F[n_ok - 1]
                    self._state_changed()
                accepted = n_ok
            else:
                # Every proposal against the current set; the first accepted one is the sequential run's.
                incoming = [outside[r] for r in rank[k:e]]
                lemma = self._lemma_for_state()
                if lemma is not None:
                    ld, diag = lemma.log_dets(self.pos_arr[k:e], incoming)
                    F_arr = gc.costs_from_log_det(gc.log_det_from_unscaled(ld, diag), problem.t, st.n_rows)
                    first, used, uphill, f_first = _scan_chunk(self, F_arr, k)
                    A_first = st.swap_matrices([pos[k + first]], [rank[k + first]])[0] if first < used else None
                else:
                    A_without = self._A_without
                    if A_without is None:  # A minus each member's own matrix: one gather per proposal
                        A_without = self._A_without = st.A - gram_of(members)
                    A_new = A_without[self.pos_arr[k:e]]
                    A_new += gram_of(incoming)
                    F_arr = costs(A_new, st.n_rows)
                    first, used, uphill, f_first = _scan_chunk(self, F_arr, k)
                    A_first = A_new[first] if first < used else None
                c = self.counts
                c[0] += used
                c[2] += uphill
                accepted = int(A_first is not None)
                if A_first is not None:
                    c[1] += 1
                    c[3] += _delta(f_first, st.cost) > 0
                    self.rejections = 0
                    st.apply_swap(pos[k + first], rank[k + first], A_new=A_first, cost=f_first)
                    self._state_changed()
                    self._note_best()
                else:
                    self.rejections += used
                    if patience is not None and self.rejections >= patience:
                        self.stopped = True
            self.evaluations += e - k
            self.p_accept = 0.8 * self.p_accept + 0.2 * accepted / used
            self.slot = k + used


def _scan_chunk(run: Run, F: Array, k: int) -> tuple[int, int, int, float]:
    """For a chunk of proposals k.. evaluated against the current set, costs F: (index of the first accepted
    one, or the chunk length; proposals used, up to and including it; uphill moves among them; its cost).

    Proposals that F shows clearly rejected (dF at least theta, and more than twice the tie tolerance from
    a tie) are rejected at once; every other one, in order, is decided by the scalar rule `_delta`, so the
    decisions are exactly those of one-at-a-time evaluation.
    """
    cur, n = run.state.cost, F.size
    theta = run.theta_arr[k:k + n]
    if not math.isfinite(cur):  # a singular current set: decide every proposal by the scalar rule
        check = list(range(n))
        certain = np.zeros(n, dtype=bool)
    else:
        d = F - cur
        band = 2.0 * TIE_RTOL * abs(cur)
        certain = (d >= theta + band) & (d > band)  # clearly uphill and rejected
        check = np.flatnonzero(~certain).tolist()
    first, uphill_checked, f_first = n, 0, math.nan
    for j in check:
        f = float(F[j])
        dj = _delta(f, cur)
        uphill_checked += dj > 0
        if dj < run.theta[k + j]:
            first, f_first = j, f
            break
    used = min(n, first + 1)
    return first, used, int(certain[:used].sum()) + uphill_checked, f_first


def run_lockstep(runs: list[Run]) -> None:
    """Advance several runs through their current blocks together, one proposal each per step.

    Each step gathers every run's next proposal, evaluates them in one batched call, and applies each
    run's decision: the same decisions each run would take alone. No patience applies (annealing stage).
    """
    problem = runs[0].problem
    gram_of = problem.gram_of
    costs = runs[0].state.gram_cost.costs
    n_rows = runs[0].state.n_rows
    active = [r for r in runs if r.in_block]
    A_all = np.stack([r.state.A for r in active]) if active else np.zeros((0, problem.t, problem.t))
    while active:
        na = len(active)
        ins, outs = [], []
        for run in active:
            j, st = run.slot, run.state
            ins.append(st.outside[run.rank[j]])
            outs.append(st.members[run.pos[j]])
        X = gram_of(ins + outs)
        A_new = X[:na] - X[na:]
        A_new += A_all
        F = costs(A_new, n_rows).tolist()
        ended = False
        for i, run in enumerate(active):
            st, j, f = run.state, run.slot, F[i]
            run.slot = j + 1
            run.evaluations += 1
            if run._decide(_delta(f, st.cost), j, None):
                run._swap(run.pos[j], run.rank[j])
                A_all[i] = A_new[i]
                st.A, st.cost = A_all[i], f
                run._state_changed()
                run._note_best()
            if j + 1 >= len(run.pos):
                ended = True
        if ended:
            active = [r for r in active if r.in_block]
            A_all = np.stack([r.state.A for r in active]) if active else A_all

