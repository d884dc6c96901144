"""robocal check: validate a cell and summarise it."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from calib.cli import command


def _check_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("cell", type=Path, help="cell directory")


@command("check", "validate a cell and summarise it")(_check_args)
def check_cmd(args: argparse.Namespace) -> int:
    from calib.cell import joints_outside_limits, load_cell

    cell = load_cell(args.cell)
    counts = cell.split_counts()
    print(f"{args.cell}: {cell.name}; kind {cell.kind}; {len(cell.joint_names)} joints; "
          + ", ".join(f"{n} {s}" for s, n in counts.items()))
    outside = joints_outside_limits(cell)
    for row_id, joint, value in outside:
        print(f"warning: row {row_id}: joint {joint} = {value:.6g} is outside its limits", file=sys.stderr)
    return 0
