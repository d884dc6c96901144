"""Step 3's selection of measurement configurations (book chapter 12), as the workbench runs it.

The pipeline is calib.select's (`select_for_cell`: the nominal model in step 2's convention and subset,
the feasibility filters, a random subset as the "before" figure, then random search, pairwise
exchange, DETMAX or simulated annealing) and its selection.json (`selection_to_json`, which
`robocal report` reads). This module only builds the pool the technician chose (the candidate rows,
optionally with the calibration rows, without configurations near a joint limit), turns the search's
progress into ticks for the live plot, and maps the one "Iterations" field onto each method's budget.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from calib.cell import Cell
from calib.select import MEASURES, AnnealSettings, CellSelection, cost_of, select_for_cell, selection_to_json

METHOD_LABELS = {"sa": "simulated annealing", "pairwise": "pairwise exchange (variant 1)",
                 "pairwise-systematic": "pairwise exchange (variant 2)", "detmax": "DETMAX",
                 "random": "random search"}
MEASURE_LABELS = {"cond": "condition number (lower is better)", "O1": "O1, Borm & Menq (higher is better)",
                  "O2": "O2, inverse condition number", "O3": "O3, smallest singular value",
                  "O4": "O4, noise amplification index", "O5": "O5, Sun & Hollerbach", "D": "D-optimality"}
assert set(MEASURE_LABELS) == set(MEASURES), "calib.select's measures changed"


def methods() -> list[str]:
    return list(METHOD_LABELS)


@dataclass(frozen=True)
class Tick:
    """One point of a search's trace, for the live plot: values of the measure (not costs); temperature
    is NaN where the method has none."""

    iteration: int
    total: int
    temperature: float
    current: float
    best: float
    acceptance: float


def pool_cell(cell: Cell, rows: npt.ArrayLike) -> Cell:
    """The cell reduced to the pool rows, all as candidates (what select_for_cell searches)."""
    view = cell.with_rows(np.asarray(rows, dtype=np.intp))
    return view.replace(splits=("candidate",) * len(view))


def run_selection(cell: Cell, rows: npt.ArrayLike, *, convention: str, subset: str, m: int, method: str,
                  measure: str, iterations: int, seed: int, tick: Callable[[Tick], None],
                  cancel: threading.Event) -> CellSelection:
    """Select m of the pool `rows` of `cell` (calib.select.select_for_cell), reporting ticks.

    `iterations` caps the proposals of simulated annealing and pairwise exchange and sets the subsets
    of random search; DETMAX stops on its own. A cancelled search keeps the best set found so far.

    Raises:
        CalibrationError (calib.select.SelectionError): an infeasible m, unobservable parameters, ...
    """
    def progress(point: Any) -> None:  # the trace holds costs, the plot the measure: cost_of is its own inverse
        tick(Tick(int(point.iteration), iterations, float(point.temperature), float(cost_of(measure, point.current)),
                  float(cost_of(measure, point.best)), float(point.acceptance)))

    settings = AnnealSettings(max_iterations=iterations) if method == "sa" else None
    return select_for_cell(pool_cell(cell, rows), m=m, measure=measure, method=method, convention=convention,
                           subset=subset, rng=np.random.default_rng(seed), seed=seed, settings=settings,
                           n_subsets=iterations, progress=progress, cancel=cancel)


def selection_record(sel: CellSelection, *, cell_path: str, pool: str, margin_deg: float) -> dict[str, Any]:
    """selection.json for `sel`, with the workbench's pool choice recorded."""
    record = selection_to_json(sel, cell_path=cell_path)
    record["workbench_pool"] = {"rows": pool, "margin_deg": margin_deg}
    return record


def chosen_ids(selection: dict[str, Any] | None) -> list[str]:
    """The chosen configuration ids of a selection.json (empty without one)."""
    return list((selection or {}).get("chosen_ids") or [])


def trace_columns(selection: dict[str, Any]) -> dict[str, list[float]]:
    """A selection.json trace (a list of points) as columns iteration, current, best, temperature."""
    points = selection.get("trace") or []
    cols: dict[str, list[float]] = {"iteration": [], "current": [], "best": [], "temperature": []}
    for p in points:
        for key, col in cols.items():
            v = p.get(key)
            col.append(float("nan") if v is None else float(v))
    return cols
