"""Excluding and reweighting rows from the workbench, and the undo history of those changes.

The exclusion itself lives in the cell: the row's `weight` in measurements.csv (0 excludes it from the fit,
the verification figures and cross-validation; see :func:`calib.identify.observations_from_cell`). What
the cell format has no place for is kept beside it in `exclusions.json` (format robocal-exclusions/1): the
undo history (each change: what it did in words, the weights it replaced, and whether the result was stale
before it) and the position residual each row had, under the result then shown, when it was excluded. The
file survives a page reload and a restart, as session.json does; :class:`app.state.Session` reads and writes
it under its lock (:meth:`~app.state.Session.set_weights`, :meth:`~app.state.Session.undo`).

The history covers exclusions and reweightings only: selections, measurements and settings have their
own controls (a new selection or measurement replaces the old one).
"""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from calib.cell import Cell
from calib.errors import CalibrationError
from calib.io import save_json_atomic

log = logging.getLogger(__name__)

EXCLUSIONS_FILE = "exclusions.json"
EXCLUSIONS_FORMAT = "robocal-exclusions/1"
#: Changes kept for undo (the oldest are forgotten).
UNDO_LIMIT = 50


@dataclass(frozen=True)
class WeightChange:
    """One exclusion or reweighting, as undo needs it.

    Attributes:
        label: what it did, in words ("exclude ver0032").
        before: {row id: the weight it had}.
        result_stale: whether the result was already stale before the change.
    """

    label: str
    before: dict[str, float]
    result_stale: bool


@dataclass(frozen=True)
class History:
    """The cell's undo history (oldest first) and the residuals rows had when excluded ({id: m})."""

    changes: tuple[WeightChange, ...] = ()
    residual_when_excluded_m: dict[str, float] = dataclasses.field(default_factory=dict)

    @classmethod
    def read(cls, cell_dir: Path) -> History:
        """The history saved in `cell_dir`, or an empty one (a malformed file is logged and ignored)."""
        path = cell_dir / EXCLUSIONS_FILE
        if not path.is_file():
            return cls()
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            if data.get("format") != EXCLUSIONS_FORMAT:
                raise ValueError(f"format {data.get('format')!r}")
            changes = tuple(WeightChange(str(c["label"]), {str(k): float(v) for k, v in c["before"].items()},
                                         bool(c["result_stale"])) for c in data["undo"])
            residuals = {str(k): float(v) for k, v in data["residual_when_excluded_m"].items()}
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            log.warning("%s is unreadable (%s); starting an empty undo history", path, exc)
            return cls()
        return cls(changes, residuals)

    def write(self, cell_dir: Path) -> None:
        save_json_atomic(cell_dir / EXCLUSIONS_FILE, {
            "format": EXCLUSIONS_FORMAT,
            "undo": [dataclasses.asdict(c) for c in self.changes],
            "residual_when_excluded_m": self.residual_when_excluded_m})

    @property
    def last(self) -> WeightChange | None:
        return self.changes[-1] if self.changes else None

    def pushed(self, change: WeightChange, residuals_m: dict[str, float]) -> History:
        return History((*self.changes, change)[-UNDO_LIMIT:], {**self.residual_when_excluded_m, **residuals_m})

    def popped(self) -> History:
        return History(self.changes[:-1], self.residual_when_excluded_m)


def change_label(ids: Sequence[str], weight: float) -> str:
    """A weight change in words: "exclude ver0032", "include cal0003 again", "weight 0.5 for cal0001"."""
    rows = ", ".join(ids[:3]) + (f" and {len(ids) - 3} more" if len(ids) > 3 else "")
    if weight == 0:
        return f"exclude {rows}"
    if weight == 1:
        return f"include {rows} again"
    return f"weight {weight:g} for {rows}"


def residuals_m(cell: Cell, result: dict[str, Any] | None, ids: Sequence[str]) -> dict[str, float]:
    """|d| (m) of rows `ids` under `result`'s identified model ({} without a result that fits the cell)."""
    from app.analysis import identified_models

    rows = cell.rows_of(ids)
    rows = rows[cell.measured[rows]]
    if result is None or not len(rows) or cell.kind not in ("pose", "position"):
        return {}
    try:
        model, params, _ = identified_models(cell, result)
    except (CalibrationError, KeyError, TypeError, ValueError):
        return {}
    d = cell.positions[rows] - model.fk(params, cell.q[rows])[:, :3, 3]
    return {cell.ids[r]: float(e) for r, e in zip(rows, np.linalg.norm(d, axis=1), strict=True)}


def annotate(result: dict[str, Any], cell_dir: Path) -> dict[str, Any]:
    """`result` with each excluded row of `data.weighted_rows` given the residual it had when it was
    excluded (`residual_when_excluded_m`), where the history knows it."""
    known = History.read(cell_dir).residual_when_excluded_m
    data = result.get("data") or {}
    rows = [{**r, "residual_when_excluded_m": known[r["id"]]} if r.get("weight") == 0 and r.get("id") in known
            else r for r in data.get("weighted_rows") or []]
    return {**result, "data": {**data, "weighted_rows": rows}}


def summary(cell: Cell, history: History) -> dict[str, Any]:
    """What GET /api/state and the panels show: the excluded ids, the other non-1 weights, the undo label."""
    rows = np.flatnonzero((cell.splits_array != "candidate") & (cell.weights != 1.0))
    last = history.last
    return {"excluded_ids": [cell.ids[i] for i in rows if cell.weights[i] == 0],
            "weights": {cell.ids[i]: float(cell.weights[i]) for i in rows},
            "undo": None if last is None else last.label}
