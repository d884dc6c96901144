"""robocal check: validate a cell and summarise it, refusing whatever `robocal identify` would refuse."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from calib.cli import command

if TYPE_CHECKING:
    from calib.cell import Cell


def _check_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("cell", type=Path, help="cell directory (or its cell.json)")
    p.add_argument("--params", default="complete",
                   help="the parameter subset identify will be asked for (its row count is checked; default complete)")


def identify_would_refuse(cell: Cell, subset: str = "complete") -> None:
    """Run the checks `robocal identify` makes before it solves, so that `check` refuses the same cells.

    The cell loader has already refused bad files and values; these are the checks of the data as a
    calibration: measured calibration rows exist, not all in one configuration, within the joint limits,
    plausible for the nominal robot (units, joint order; `calib.identify.preflight`), and enough of them
    for the parameters of `subset`.

    Raises:
        CalibrationError: the reason identify would give.
    """
    from calib.identify import (
        MeasurementNoise,
        TooFewMeasurementsError,
        after_exclusions,
        check_row_count,
        nominal_model,
        observations_from_cell,
        preflight,
        select_parameters,
        whitened_jacobian,
    )

    model, _ = nominal_model(cell, "auto")
    obs = observations_from_cell(cell, "calibration")
    preflight(model, obs)
    if subset != "auto":  # auto chooses among the subsets the rows allow
        J = whitened_jacobian(model, model.nominal, obs.qs, obs.kind, MeasurementNoise(), points_tool=obs.points_tool)
        try:
            check_row_count(obs, select_parameters(model, J.reshape(-1, model.n_params), subset))
        except TooFewMeasurementsError as exc:
            n_excluded = int(((cell.splits_array == "calibration") & (cell.weights == 0)).sum())
            raise after_exclusions(exc, n_excluded) from None


@command("check", "validate a cell and summarise it (refuses what identify would refuse)")(_check_args)
def check_cmd(args: argparse.Namespace) -> int:
    import numpy as np

    from calib.cell import joints_outside_limits, load_cell

    cell = load_cell(args.cell)
    planning_only = not cell.measured.any()  # candidates to plan from: valid, nothing to identify yet
    if cell.kind != "image" and not planning_only:
        identify_would_refuse(cell, args.params)
    counts = cell.split_counts()
    print(f"{args.cell}: {cell.name}; kind {cell.kind}; {len(cell.joint_names)} joints; "
          + ", ".join(f"{n} {s}" for s, n in counts.items()))
    for row in np.flatnonzero((cell.splits_array != "candidate") & (cell.weights != 1.0)):
        weight = float(cell.weights[row])
        what = "excluded (weight 0): identify and verification leave it out" if weight == 0 else \
            f"weight {weight:g} in the fit"
        print(f"row {cell.ids[row]} ({cell.splits[row]}): {what}")
    outside = joints_outside_limits(cell)
    for row_id, joint, value in outside:
        print(f"warning: row {row_id}: joint {joint} = {value:.6g} is outside its limits", file=sys.stderr)
    if planning_only:
        print("note: no row is measured yet: plan and measure configurations, then identify", file=sys.stderr)
    if cell.kind == "image":
        print("note: an image cell: measure its images into a pose cell (robocal measure CELL --out POSE_CELL) before "
              "identification", file=sys.stderr)
    return 0
