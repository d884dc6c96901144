"""robocal import: measurements from another tool's format as a cell (calib.importers)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from calib.cli import command


def _import_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("format", choices=["figaroh"], help="the source format: figaroh (x1,y1,z1,phix1,... CSV)")
    p.add_argument("csv", type=Path, help="the calibration CSV file")
    p.add_argument("--urdf", required=True, type=Path, help="the nominal robot URDF (copied into the cell with "
                   "the meshes it references)")
    p.add_argument("--base-link", required=True, help="URDF link the chain starts from")
    p.add_argument("--tool-link", required=True, help="URDF link the measured marker is attached to")
    p.add_argument("--out", required=True, type=Path, help="cell directory to write (new or empty, or an "
                   "earlier import, which is replaced)")
    p.add_argument("--verify-fraction", type=float, default=0.25,
                   help="share of the rows held out as verification, 0 to 0.9 (default 0.25)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the verification split (default 0)")
    p.add_argument("--name", help="cell name (default: robot and file name)")
    p.add_argument("--marker", type=int, help="the marker to import when the file has several (x2, y2, ...)")


@command("import", "import measurements from another tool's format as a cell (robocal-cell/1)")(_import_args)
def import_cmd(args: argparse.Namespace) -> int:
    from calib.importers.figaroh import import_figaroh

    cell = import_figaroh(args.csv, args.urdf, base_link=args.base_link, tool_link=args.tool_link,
                          out_dir=args.out, verify_fraction=args.verify_fraction, rng=args.seed, name=args.name,
                          marker=args.marker)
    record = cell.config.get("import", {})
    counts = {s: len(cell.indices(s)) for s in ("calibration", "verification")}
    print(f"wrote {args.out}: {cell.name}; {cell.kind} measurements of marker {record.get('marker')}, "
          f"{counts['calibration']} calibration, {counts['verification']} verification rows; "
          f"{record.get('meshes_copied', 0)} mesh file(s) copied")
    warnings = record.get("warnings", [])
    if warnings:
        print(f"{len(warnings)} warning(s), listed above and in cell.json under import.warnings", file=sys.stderr)
    return 0
