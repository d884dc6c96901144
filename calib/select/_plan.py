"""Configuration selection on a cell: what `robocal select` runs, its selection.json, and writing it back.

The pipeline: the cell's nominal robot in the chosen convention (BASE/TOOL as cell.json "planning" gives
them), the candidate rows as the pool, the feasibility filters, an optional verification set drawn from
the pool and set aside, the planning problem (whitened Jacobian, redundant parameters removed), a random
subset as the "before" figure, and the search.

Writing the selection into the cell keeps every measurement: a chosen candidate that already holds a
measurement becomes a calibration (or verification) row; one that does not stays a candidate, since
robocal-cell/1 requires calibration and verification rows to be measured, and is marked in the "note_plan"
column ("calibration" or "verification") until it is measured. cell.json "planning.selection" records
the choice.
"""

from __future__ import annotations

import csv
import dataclasses
import io
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from calib import __version__
from calib.cell import SELECTION_FILE
from calib.identify import MeasurementNoise, noise_from_cell, nominal_model
from calib.io import finite_or_none
from calib.select._anneal import AnnealSettings, anneal
from calib.select._base import Cancel, Progress, SelectionResult
from calib.select._measures import Measures, SelectionError, check_measure
from calib.select._pool import CandidatePool, apply_filters, cell_pool, draw_verification, planning_inputs
from calib.select._problem import PlanningProblem, planning_problem
from calib.select._search import detmax, exhaustive_search, pairwise_exchange, random_search

if TYPE_CHECKING:
    from calib.cell import Cell

METHODS: tuple[str, ...] = ("sa", "pairwise", "pairwise-systematic", "random", "detmax", "exhaustive")
PLAN_COLUMN = "note_plan"  # a "note..." column: kept verbatim by the cell format


def select(problem: PlanningProblem, m: int, *, method: str = "sa", measure: str = "O1", rng: np.random.Generator,
           settings: AnnealSettings | None = None, n_subsets: int = 1000, progress: Progress | None = None,
           cancel: Cancel = None) -> SelectionResult:
    """Choose m configurations of `problem` with `method` (one of METHODS) for `measure`.

    `settings` applies to "sa"; `n_subsets` to "random". See `anneal`, `pairwise_exchange`,
    `random_search`, `detmax` and `exhaustive_search`.
    """
    check_measure(measure)
    common: dict[str, Any] = {"measure": measure, "progress": progress, "cancel": cancel}
    if method == "sa":
        return anneal(problem, m, rng=rng, settings=settings, **common)
    if method in ("pairwise", "pairwise-systematic"):
        return pairwise_exchange(problem, m, rng=rng, variant=1 if method == "pairwise" else 2, **common)
    if method == "random":
        return random_search(problem, m, rng=rng, n_subsets=n_subsets, **common)
    if method == "detmax":
        return detmax(problem, m, rng=rng, **common)
    if method == "exhaustive":
        return exhaustive_search(problem, m, **common)
    raise SelectionError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")


@dataclass(frozen=True, eq=False)
class CellSelection:
    """A selection made on a cell.

    Attributes:
        cell_name: the cell's name.
        problem: the planning problem of the search pool (verification picks excluded).
        pool: the filtered pool (verification picks included), with the filter record.
        verification: the candidates set aside for verification.
        result: the search result.
        before_ids: the random subset of the same size the "before" figures are of.
        before: its measures.
        seed: the seed, when the run was seeded by number.
        notes: remarks (model choice, measurement kind, skipped filters).
    """

    cell_name: str
    problem: PlanningProblem
    pool: CandidatePool
    verification: CandidatePool
    result: SelectionResult
    before_ids: tuple[str, ...]
    before: Measures
    seed: int | None = None
    notes: list[str] = field(default_factory=list)


def select_for_cell(cell: Cell, *, m: int = 12, measure: str = "O1", method: str = "sa", convention: str = "auto",
                    subset: str = "complete", n_verify: int = 0, scaling: str = "unit",
                    noise: MeasurementNoise | None = None, rng: np.random.Generator, seed: int | None = None,
                    settings: AnnealSettings | None = None, n_subsets: int = 1000, filters: str = "auto",
                    progress: Progress | None = None, cancel: Cancel = None) -> CellSelection:
    """Select m of a cell's candidate rows (and n_verify more for verification).

    Args:
        cell: the cell (its candidate rows are the pool).
        m: configurations to choose.
        measure: one of MEASURES.
        method: one of METHODS.
        convention: "auto" (CPC, or URDF where CPC is singular), "dh", "hayati", "cpc", "mcpc", "urdf".
        subset: "base-tool", "offsets-lengths", "complete" or comma-separated parameter names.
        n_verify: candidates drawn at random and set aside for verification (disjoint from the choice).
        scaling: column scaling of the measures ("none", "unit", "expected").
        noise: the whitening noise (default: the cell's, else `MeasurementNoise()`).
        rng: the generator for the verification draw, the "before" subset and the search.
        seed: recorded in the result when the caller seeded `rng` by number.
        settings: simulated-annealing settings.
        n_subsets: subsets of random search.
        filters: "auto", "none" or a comma-separated list of FILTERS.
        progress: the search's progress callback.
        cancel: stops the search early (the best set so far is kept).
    """
    check_measure(measure)
    if method not in METHODS:
        raise SelectionError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    model, notes = nominal_model(cell, convention)
    kind = cell.kind
    if kind == "image":
        kind = "pose"
        notes.append("image cell: each configuration is planned as one full board pose (6 equations)")
    inputs = planning_inputs(cell, model, filters=filters)
    params = model.nominal
    if inputs.T_world_base is not None or inputs.T_tool_measured is not None:
        params = model.with_base_tool(params, np.eye(4) if inputs.T_world_base is None else inputs.T_world_base,
                                      np.eye(4) if inputs.T_tool_measured is None else inputs.T_tool_measured)
    pool = apply_filters(cell_pool(cell), model, params, inputs.feasibility)
    if m + n_verify > len(pool):
        raise SelectionError(f"cannot choose {m} configurations plus {n_verify} for verification from the "
                             f"{len(pool)} feasible candidates: use a smaller --m or --verify, or add candidates")
    search_pool, verification = draw_verification(pool, n_verify, rng) if n_verify else (pool, pool.take([]))
    problem = planning_problem(model, search_pool.qs, ids=search_pool.ids, kind=kind, subset=subset, params=params,
                               noise=noise or noise_from_cell(cell), scaling=scaling)
    problem.check_size(m)
    before_idx = sorted(int(i) for i in rng.choice(problem.g, size=m, replace=False))
    before = problem.measures(before_idx)
    result = select(problem, m, method=method, measure=measure, rng=rng, settings=settings, n_subsets=n_subsets,
                    progress=progress, cancel=cancel)
    return CellSelection(cell.name, problem, pool, verification, result, tuple(problem.ids[i] for i in before_idx),
                         before, seed, notes)


def selection_to_json(sel: CellSelection, *, cell_path: str | None = None) -> dict[str, Any]:
    """selection.json: settings, the choice, the figures before and after, the trace and the filters (SI)."""
    r, p = sel.result, sel.problem
    t0 = r.initial_temperature
    sign = 1.0 if r.measure == "cond" else -1.0
    return {
        "format": "robocal-selection/1",
        "software": {"robocal": __version__},
        "cell": {"name": sel.cell_name, "path": cell_path},
        "method": r.method,
        "measure": r.measure,
        "cost": "cond (minimised)" if r.measure == "cond" else f"-{r.measure} (minimised)",
        "scaling": p.scaling,
        "model": p.model.convention,
        "kind": p.kind,
        "subset": p.selection.subset,
        "parameters": list(p.names),
        "held_parameters": p.held,
        "noise": {"position_m": p.noise.position_m, "orientation_rad": p.noise.orientation_rad},
        "m": len(r.members),
        "seed": sel.seed,
        "settings": r.settings,
        "pool": {"candidates": len(sel.pool) + sum(s.removed for s in sel.pool.steps), "feasible": len(sel.pool),
                 "searched": p.g, "verification": len(sel.verification)},
        "filters": sel.pool.report(),
        "chosen_ids": list(r.ids),
        "verification_ids": list(sel.verification.ids),
        "before": {"ids": list(sel.before_ids), "value": finite_or_none(sel.before.value(r.measure)),
                   "measures": sel.before.as_dict()},
        "after": {"value": finite_or_none(r.value), "measures": r.measures.as_dict()},
        "initial_temperature": None if t0 is None else dataclasses.asdict(t0),
        "trace_note": "current and best are values of the measure (the search minimises cond, or minus the others)",
        "trace": [{**tp.as_dict(), "current": finite_or_none(sign * tp.current), "best": finite_or_none(sign * tp.best)}
                  for tp in r.trace],
        "stop_reason": r.stop_reason,
        "iterations": r.iterations,
        "evaluations": r.evaluations,
        "seconds": r.seconds,
        "cancelled": r.cancelled,
        "notes": list(sel.notes),
    }


def write_selection_to_cell(cell: Cell, sel: CellSelection, *,
                            record: dict[str, Any] | None = None) -> tuple[Cell, dict[str, int]]:
    """Record the choice in the cell and save it atomically (file by file); returns the saved cell and counts.

    Chosen candidates with a measurement become calibration rows, verification picks with one
    verification rows; the others stay candidates marked in the "note_plan" column. Measurements are never
    changed; other rows keep their split, and an earlier plan is replaced. With `record` (the
    selection.json contents), it is saved as the cell's selection.json and cell.json's
    "latest_selection" points at it (what `robocal report` reads).
    """
    from calib.cell import save_cell
    from calib.io import save_json_atomic

    if cell.path is None:
        raise SelectionError("the cell has no directory to save to; load it with load_cell")
    roles = {i: "calibration" for i in sel.result.ids} | {i: "verification" for i in sel.verification.ids}
    measured = cell.measured
    splits = list(cell.splits)
    old_plan = cell.extra_columns.get(PLAN_COLUMN, ("",) * len(cell))
    plan = list(old_plan)
    counts = {"calibration": 0, "verification": 0, "planned_calibration": 0, "planned_verification": 0}
    for k, row_id in enumerate(cell.ids):
        role = roles.get(row_id)
        if cell.splits[k] == "candidate":
            plan[k] = ""
        if role is None:
            continue
        if measured[k]:
            splits[k] = role
            counts[role] += 1
        else:
            plan[k] = role
            counts[f"planned_{role}"] += 1
    extra = dict(cell.extra_columns)
    if any(plan) or PLAN_COLUMN in extra:
        extra[PLAN_COLUMN] = tuple(plan)
    summary = {"method": sel.result.method, "measure": sel.result.measure, "seed": sel.seed,
              "chosen_ids": list(sel.result.ids), "verification_ids": list(sel.verification.ids),
              "value": finite_or_none(sel.result.value)}
    planning = dict(cell.config.get("planning") or {})
    planning["selection"] = summary
    config = {**cell.config, "planning": planning}
    if record is not None:
        save_json_atomic(cell.path / SELECTION_FILE, record)
        config["latest_selection"] = SELECTION_FILE
    updated = cell.replace(splits=tuple(splits), extra_columns=extra, config=config)
    return save_cell(updated, cell.path), counts


def _drive_order(qs: np.ndarray, span: np.ndarray) -> list[int]:
    """A short drive through configurations: nearest neighbour by the largest joint move (range-normalised),
    starting from the one nearest the middle of the joint ranges."""
    if len(qs) == 0:
        return []
    z = qs / np.where(span > 0, span, 1.0)
    left = list(range(len(qs)))
    centre = z.mean(axis=0)
    cur = min(left, key=lambda i: float(np.abs(z[i] - centre).max()))
    order = [cur]
    left.remove(cur)
    while left:
        cur = min(left, key=lambda i: float(np.abs(z[i] - z[order[-1]]).max()))
        order.append(cur)
        left.remove(cur)
    return order


def plan_csv_text(cell: Cell, sel: CellSelection) -> str:
    """The configurations to drive to, in a short drive order: order, id, role, then each joint in the cell's
    units (the column names carry them), calibration rows first, then verification."""
    rows = {row_id: k for k, row_id in enumerate(cell.ids)}
    kinds = cell.resolved_joint_kinds()
    span = cell.joint_limits[:, 1] - cell.joint_limits[:, 0]
    angle, length = cell.angle_unit, cell.length_unit
    scale = np.array([(180.0 / np.pi if angle == "deg" else 1.0) if k == "revolute" else
                      (1e3 if length == "mm" else 1.0) for k in kinds])
    header = ["order", "id", "role", *(f"{n}_{angle if k == 'revolute' else length}"
                                       for n, k in zip(cell.joint_names, kinds, strict=True))]
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(header)
    n = 0
    for role, ids in (("calibration", sel.result.ids), ("verification", sel.verification.ids)):
        idx = [rows[i] for i in ids]
        for j in _drive_order(cell.q[idx], span):
            n += 1
            k = idx[j]
            writer.writerow([n, cell.ids[k], role, *(repr(float(v)) for v in cell.q[k] * scale)])
    return out.getvalue()
