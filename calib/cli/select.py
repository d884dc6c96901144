"""robocal select: measurement configuration selection from a cell's candidates (calib.select, book chapter 12)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from calib.cli import command
from calib.cli._common import add_noise_args, check_output, noise_from_args, progress_bar


def _select_args(p: argparse.ArgumentParser) -> None:
    from calib.identify import SCALINGS, SUBSETS
    from calib.models import CONVENTIONS
    from calib.select import FILTERS, MEASURES, METHODS

    p.add_argument("cell", type=Path, help="cell directory (its candidate rows are the pool)")
    p.add_argument("--measure", default="O1", choices=list(MEASURES),
                   help="observability measure to optimise: O1 (Borm-Menq), cond, O2..O5, D (log det)")
    p.add_argument("--method", default="sa", choices=list(METHODS),
                   help="sa (simulated annealing), pairwise (variant 1), pairwise-systematic (variant 2), random, "
                        "detmax, exhaustive (small pools)")
    p.add_argument("--m", type=int, default=12, help="configurations to choose (default 12)")
    p.add_argument("--model", default="auto", choices=["auto", *CONVENTIONS],
                   help="kinematic convention of the identification (auto: CPC, or URDF where CPC is singular)")
    p.add_argument("--params", default="complete",
                   help=f"parameter subset: {', '.join(SUBSETS)}, or comma-separated parameter names")
    p.add_argument("--scaling", default="unit", choices=SCALINGS, help="Jacobian column scaling of the measures")
    p.add_argument("--verify", type=int, default=0, help="candidates set aside for verification (default 0)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--filters", default="auto",
                   help=f"feasibility filters: auto, none, or a comma-separated list of {', '.join(FILTERS)}")
    p.add_argument("--restarts", type=int, default=1, help="simulated annealing restarts (run together)")
    p.add_argument("--chains", type=int, default=100, help="simulated annealing chains before the greedy finish")
    p.add_argument("--chi0", type=float, default=0.9, help="target initial acceptance ratio, in (0.5, 1)")
    p.add_argument("--G", type=float, help="schedule constant G of T_l = G / ln(l k_s + 2) (default: from chi0)")
    p.add_argument("--ks", type=float, default=1.0, help="cooling speed k_s (default 1)")
    p.add_argument("--subsets", type=int, default=1000, help="subsets tried by random search (default 1000)")
    add_noise_args(p)
    p.add_argument("--out", required=True, type=Path, help="selection JSON to write")
    p.add_argument("--write-cell", action="store_true",
                   help="record the choice in the cell: measured picks become calibration/verification rows, the "
                        "others are marked in its note_plan column")
    p.add_argument("--plan-csv", type=Path, help="write the joint configurations to drive to, in drive order")


@command("select", "choose measurement configurations from a cell's candidates (observability, simulated annealing)"
         )(_select_args)
def select_cmd(args: argparse.Namespace) -> int:
    from calib.cell import load_cell
    from calib.io import save_json_atomic, write_text_atomic
    from calib.select import AnnealSettings, plan_csv_text, select_for_cell, selection_to_json, write_selection_to_cell

    check_output(args.out, "--out")
    check_output(args.plan_csv, "--plan-csv")
    cell = load_cell(args.cell)
    noise = noise_from_args(cell, args)
    settings = AnnealSettings(G=args.G, chi0=args.chi0, k_s=args.ks, max_chains=args.chains, restarts=args.restarts)
    sign = 1.0 if args.measure == "cond" else -1.0  # the trace holds costs: cond, or minus the measure
    bar = progress_bar(f"select {args.method}", unit=" moves")
    moves: dict[int, int] = {}

    def progress(point: object) -> None:
        moves[getattr(point, "restart", 0)] = getattr(point, "iteration", 0)
        bar.update(max(0, sum(moves.values()) - bar.n))
        bar.set_postfix(T=f"{getattr(point, 'temperature', 0.0):.3g}", best=f"{sign * getattr(point, 'best', 0.0):.5g}",
                        acc=f"{getattr(point, 'acceptance', 0.0):.2f}")

    try:
        sel = select_for_cell(cell, m=args.m, measure=args.measure, method=args.method, convention=args.model,
                              subset=args.params, n_verify=args.verify, scaling=args.scaling, noise=noise,
                              rng=np.random.default_rng(args.seed), seed=args.seed, settings=settings,
                              n_subsets=args.subsets, filters=args.filters, progress=progress)
    finally:
        bar.close()
    data = selection_to_json(sel, cell_path=str(cell.path))
    save_json_atomic(args.out, data)
    r = sel.result
    for step in sel.pool.steps:
        why = f" ({', '.join(f'{k}: {v}' for k, v in step.reasons.items())})" if step.reasons else ""
        note = f"; {step.note}" if step.note else ""
        print(f"filter {step.name}: removed {step.removed} of {step.before}{why}{note}")
    print(f"{r.method} on {sel.problem.g} candidates, {sel.problem.t} parameters ({sel.problem.model.convention}, "
          f"{sel.problem.kind}, {sel.problem.scaling} scaling): {r.iterations} moves in {r.seconds:.2f} s; "
          f"{r.stop_reason}")
    print(f"chosen ({len(r.ids)}): {' '.join(r.ids)}")
    if sel.verification.ids:
        print(f"verification ({len(sel.verification.ids)}): {' '.join(sel.verification.ids)}")
    print(f"{args.measure} before (a random set of {len(r.ids)}): {sel.before.value(args.measure):.6g}; "
          f"after: {r.value:.6g}")
    for note in sel.notes:
        print(f"note: {note}", file=sys.stderr)
    if args.plan_csv:
        write_text_atomic(args.plan_csv, plan_csv_text(cell, sel))
        print(f"wrote {args.plan_csv}")
    if args.write_cell:
        saved, counts = write_selection_to_cell(cell, sel, record=data)
        planned = counts["planned_calibration"] + counts["planned_verification"]
        print(f"updated {args.cell} ({len(saved)} rows, measurements unchanged): {counts['calibration']} calibration "
              f"and {counts['verification']} verification rows (already measured); {planned} rows marked in the "
              "note_plan column, to be measured; the selection is the cell's selection.json")
    print(f"wrote {args.out}")
    return 0
