"""robocal compensate: joint commands and redefined targets that put the calibrated robot on target poses
(book chapter 11; DESIGN.md 4a), with a per-target status and predicted error (calib.compensate)."""

from __future__ import annotations

import argparse
from pathlib import Path

from calib.cli import command
from calib.cli._common import check_output, progress_bar


def _compensate_args(p: argparse.ArgumentParser) -> None:
    from calib.compensate import DEFAULT_METHOD, METHODS

    p.add_argument("cell", type=Path, help="cell directory (or its cell.json)")
    p.add_argument("--targets", required=True, type=Path,
                   help="targets.csv: id and the desired tool pose x,y,z,qw,qx,qy,qz (or x,y,z) in the cell's world "
                        "frame and units; optional joint columns give each target's start configuration")
    p.add_argument("--out", required=True, type=Path, help="corrected CSV to write (a JSON beside it, same name)")
    p.add_argument("--method", default=DEFAULT_METHOD, choices=METHODS,
                   help=f"compensation method (default {DEFAULT_METHOD}: damped least squares iterated on the "
                        "identified robot, which reaches what Newton-Raphson reaches and stays bounded near "
                        "singularities and inside the joint limits)")
    p.add_argument("--result", type=Path, help="identification result JSON (default: the cell's latest)")
    p.add_argument("--k-p", type=float, default=1.0, help="position weight k_p of eq. 11.4.26")
    p.add_argument("--k-o", type=float, default=1.0, help="orientation weight k_o of eq. 11.4.26")
    p.add_argument("--gamma", type=float, default=1e-4, help="joint damping gamma of eq. 11.4.27 (dls, lqr)")


@command("compensate", "compensate target poses with the identified robot: corrected joints and redefined targets "
         "for a nominal controller")(_compensate_args)
def compensate_cmd(args: argparse.Namespace) -> int:
    import numpy as np

    from calib.cell import load_cell
    from calib.compensate import (
        STATUS_TEXT,
        SolverOptions,
        compensate,
        compensation_json,
        load_result,
        read_targets,
        result_path_of,
        setup_from_result,
        write_compensation_csv,
    )
    from calib.io import save_json_atomic

    check_output(args.out, "--out")
    cell = load_cell(args.cell)
    result_path = result_path_of(cell, args.result)
    setup = setup_from_result(cell, load_result(result_path))
    targets = read_targets(args.targets, cell)
    options = SolverOptions(k_p=args.k_p, k_o=args.k_o, gamma=args.gamma)
    with progress_bar("compensate", total=len(targets), unit="target") as bar:
        def advance(done: int, total: int) -> None:
            bar.update(done - bar.n)

        comp = compensate(setup, targets, method=args.method, options=options, progress=advance)
    write_compensation_csv(args.out, comp, cell)
    json_path = args.out.with_suffix(".json")
    save_json_atomic(json_path, compensation_json(comp, cell, result_path=str(result_path)))
    s = comp.summary()
    counts = ", ".join(f"{n} {k}" for k, n in s["status"].items() if n)
    print(f"compensated {s['n']} targets with {args.method} ({counts}); wrote {args.out} and {json_path}")
    pm, pr = s["predicted_error_m"], s["predicted_error_rad"]
    if pm["max"] is not None:
        orient = "" if pr["max"] is None else f", {pr['rms'] * 1e3:.4f} mrad RMS (max {pr['max'] * 1e3:.4f})"
        print(f"predicted error of the reached targets: {pm['rms'] * 1e3:.4f} mm RMS (max {pm['max'] * 1e3:.4f})"
              f"{orient}")
    for status in ("unreachable", "joint-limit", "singular"):
        ids = [comp.ids[i] for i in np.flatnonzero(comp.status == status)]
        if ids:
            print(f"{status}: {', '.join(ids[:10])}{' ...' if len(ids) > 10 else ''}: {STATUS_TEXT[status]}")
    return 0
