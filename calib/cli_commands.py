"""The library's `robocal` sub-commands; importing this module registers them (see calib.cli).

The workbench adds `serve` from app.cli, so that calib never imports app.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from calib.cli import command
from calib.errors import CalibrationError

if TYPE_CHECKING:
    from calib.cell import Cell
    from calib.identify import MeasurementNoise


def _simulate_args(p: argparse.ArgumentParser) -> None:
    from calib.models.robots import ROBOTS
    from calib.sim import NOISE_PRESETS

    p.add_argument("--robot", default="puma560", choices=sorted(ROBOTS), help="robot library key")
    p.add_argument("--poses", type=int, default=40, help="calibration rows (measured)")
    p.add_argument("--verify", type=int, default=10, help="verification rows (measured, never fitted)")
    p.add_argument("--candidates", type=int, default=200, help="candidate configurations (not measured)")
    p.add_argument("--noise", default="II", choices=list(NOISE_PRESETS),
                   help="measurement noise preset: I, II, III of Table 13.3.4, handeye-* of Table 8.5.1")
    p.add_argument("--noise-mm", type=float, help="custom position noise half-width, mm (overrides --noise)")
    p.add_argument("--noise-mrad", type=float, help="custom orientation noise half-width, mrad")
    p.add_argument("--gaussian", action="store_true", help="gaussian noise with those standard deviations")
    p.add_argument("--kind", default="pose", choices=["pose", "position", "points"],
                   help="what is measured per row: the pose, a position, or three known points of the tool")
    p.add_argument("--errors", default="random", choices=["random", "book"],
                   help="kinematic errors: random U[+-size], or the book's 'actual' table (puma560)")
    p.add_argument("--error-mm", type=float, default=2.0, help="random length error half-width, mm")
    p.add_argument("--error-mrad", type=float, default=5.0, help="random angle error half-width, mrad")
    p.add_argument("--camera", default="fixed", choices=["fixed", "none"],
                   help="measure with a stationary camera that must see the measured frame (written to cell.json "
                        "planning), or from anywhere")
    p.add_argument("--units", default="m", choices=["m", "mm"], help="length unit of measurements.csv")
    p.add_argument("--angle-units", default="rad", choices=["rad", "deg"], help="angle unit of measurements.csv")
    p.add_argument("--seed", type=int, default=0, help="random seed (the cell is reproducible)")
    p.add_argument("--out", required=True, type=Path, help="cell directory to write")


@command("simulate", "write a simulated cell (robocal-cell/1) with known errors, base, tool and noise")(_simulate_args)
def simulate_cmd(args: argparse.Namespace) -> int:
    from calib.sim import NoiseModel, noise_preset, simulate, write_simulated_cell

    noise = noise_preset(args.noise)
    if args.noise_mm is not None or args.noise_mrad is not None or args.gaussian:
        noise = NoiseModel(
            position_m=(args.noise_mm if args.noise_mm is not None else noise.position_m * 1e3) * 1e-3,
            orientation_rad=(args.noise_mrad if args.noise_mrad is not None else noise.orientation_rad * 1e3) * 1e-3,
            distribution="gaussian" if args.gaussian else "uniform", name="custom")
    if args.out.exists() and any(args.out.iterdir()) and not (args.out / "cell.json").exists():
        raise CalibrationError(f"{args.out} exists and is not a cell; choose an empty or new directory")
    sim = simulate(args.robot, n_calibration=args.poses, n_verification=args.verify, n_candidates=args.candidates,
                   noise=noise, rng=np.random.default_rng(args.seed), kind=args.kind, errors=args.errors,
                   length_m=args.error_mm * 1e-3, angle_rad=args.error_mrad * 1e-3, camera=args.camera, seed=args.seed)
    cell = write_simulated_cell(sim, args.out, length_unit=args.units, angle_unit=args.angle_units)
    print(f"wrote {args.out}: {cell.name}; {args.poses} calibration, {args.verify} verification, "
          f"{args.candidates} candidate rows; truth in truth.json")
    return 0


def _robots_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="machine-readable output")


@command("robots", "list the robot library")(_robots_args)
def robots_cmd(args: argparse.Namespace) -> int:
    from calib.models.robots import ROBOTS

    rows = []
    for key, entry in ROBOTS.items():
        model = entry.nominal()
        rows.append({"key": key, "title": entry.title, "source": entry.source, "convention": model.convention,
                     "joints": "".join("R" if j.kind == "revolute" else "P" for j in model.joints),
                     "complete_count": model.complete_count()})
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        for r in rows:
            print(f"{r['key']:16s} {r['joints']:8s} {r['convention']:6s} {r['complete_count']:3d} params  "
                  f"{r['title']} ({r['source']})")
    return 0


def _model_args(p: argparse.ArgumentParser) -> None:
    from calib.models import CONVENTIONS

    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--robot", help="robot library key")
    src.add_argument("--cell", type=Path, help="a cell directory: its nominal robot")
    src.add_argument("--model", type=Path, help="a model.json file")
    p.add_argument("--to", choices=CONVENTIONS, help="convert to this convention (FK is checked)")
    p.add_argument("--out", type=Path, help="write the model as model.json")
    p.add_argument("--export-urdf", type=Path, help="write the model as a URDF with primitive geometry")


@command("model", "show, check, convert and export a kinematic model")(_model_args)
def model_cmd(args: argparse.Namespace) -> int:
    from calib.cell import load_cell
    from calib.io import save_json_atomic, write_text_atomic
    from calib.models import (
        convert,
        max_fk_difference,
        model_from_dict,
        model_to_dict,
        random_configurations,
        urdf_from_model,
    )
    from calib.models.robots import robot

    if args.robot:
        model, name = robot(args.robot).nominal(), args.robot
    elif args.cell:
        cell = load_cell(args.cell)
        model, name = cell.robot_model(), cell.name
    else:
        try:
            data = json.loads(args.model.read_text())
        except (OSError, ValueError) as exc:
            raise CalibrationError(f"cannot read {args.model}: {exc}") from exc
        model, name = model_from_dict(data, where=str(args.model)), data.get("name", args.model.stem)
    if args.to:
        converted = convert(model, args.to)
        dp, dr = max_fk_difference(model, converted, random_configurations(model, 200, np.random.default_rng(0)))
        print(f"converted {model.convention} -> {args.to}: FK agrees to {dp:.1e} m, {dr:.1e} rad on 200 "
              "random configurations")
        model = converted
    print(f"{name}: {model.convention}, joints {''.join('R' if j.kind == 'revolute' else 'P' for j in model.joints)}"
          f", {model.n_params} parameters, complete set {model.complete_count()}")
    redundant = model.redundant()
    for pname, unit, value in zip(model.param_names, model.param_units, model.nominal, strict=True):
        role = f"  (fixed: {redundant[pname]})" if pname in redundant else ""
        print(f"  {pname:24s} {value: .9g} {unit}{role}")
    for s in model.singularities():
        print(f"warning: {s.message}", file=sys.stderr)
    if args.out:
        save_json_atomic(args.out, model_to_dict(model, name=name))
        print(f"wrote {args.out}")
    if args.export_urdf:
        write_text_atomic(args.export_urdf, urdf_from_model(model, name=str(name)))
        print(f"wrote {args.export_urdf}")
    return 0


def _noise(cell: Cell, args: argparse.Namespace) -> MeasurementNoise:
    """The cell's stated measurement noise, overridden by --noise-mm / --noise-mrad (standard deviations)."""
    from calib.identify import MeasurementNoise, noise_from_cell

    noise = noise_from_cell(cell)
    if args.noise_mm is None and args.noise_mrad is None:
        return noise
    return MeasurementNoise(
        (args.noise_mm if args.noise_mm is not None else noise.position_m * 1e3) * 1e-3,
        (args.noise_mrad if args.noise_mrad is not None else noise.orientation_rad * 1e3) * 1e-3, given=True)


def _identify_args(p: argparse.ArgumentParser) -> None:
    from calib.identify import LOSSES, SCALINGS, SUBSETS
    from calib.models import CONVENTIONS

    p.add_argument("cell", type=Path, help="cell directory")
    p.add_argument("--model", default="auto", choices=["auto", *CONVENTIONS],
                   help="kinematic convention to identify in (auto: CPC, or URDF where CPC is singular)")
    p.add_argument("--params", default="complete",
                   help=f"parameter subset: {', '.join(SUBSETS)}, or comma-separated parameter names")
    p.add_argument("--loss", default="linear", choices=LOSSES, help="linear (Levenberg-Marquardt) or robust")
    p.add_argument("--scaling", default="unit", choices=SCALINGS, help="Jacobian column scaling for observability")
    p.add_argument("--noise-mm", type=float, help="position noise standard deviation, mm (default: from the cell)")
    p.add_argument("--noise-mrad", type=float, help="orientation noise standard deviation, mrad")
    p.add_argument("--cross-validation", default="auto", choices=["auto", "always", "never"],
                   help="compare subsets on held-out rows (auto: for fewer than 40 calibration rows)")
    p.add_argument("--folds", type=int, help="cross-validation folds (default: leave-one-out)")
    p.add_argument("--seed", type=int, default=0, help="seed of the cross-validation folds")
    p.add_argument("--out", required=True, type=Path, help="result JSON to write")
    p.add_argument("--export-urdf", type=Path, help="write the calibrated robot as a URDF")
    p.add_argument("--no-record", action="store_true", help="do not record the result in the cell")
    p.add_argument("--pose-study", action="store_true",
                   help="also report verification error against the number of calibration poses (Fig. 13.3.2)")


@command("identify", "identify the robot's kinematic parameters from a cell and verify them on held-out rows"
         )(_identify_args)
def identify_cmd(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from calib.cell import load_cell
    from calib.identify import calibrate_cell, record_in_cell, run_to_json
    from calib.io import save_json_atomic, write_text_atomic
    from calib.models import urdf_from_model

    cell = load_cell(args.cell)
    noise = _noise(cell, args)
    bars: dict[str, tqdm] = {}

    def progress(stage: str, p: object) -> None:
        bar = bars.get(stage)
        if bar is None:
            for old in bars.values():
                old.close()
            bar = bars[stage] = tqdm(total=getattr(p, "max_iterations", 0), desc=f"identify {stage}", leave=False,
                                     file=sys.stderr, disable=None)
        bar.update(getattr(p, "iteration", 0) - bar.n)
        if getattr(p, "cost", 0.0):
            bar.set_postfix(cost=f"{getattr(p, 'cost', 0.0):.4g}")

    try:
        run = calibrate_cell(cell, convention=args.model, subset=args.params, loss=args.loss, scaling=args.scaling,
                             noise=noise, cross_validation=args.cross_validation, folds=args.folds, seed=args.seed,
                             progress=progress, pose_study=args.pose_study)
    finally:
        for bar in bars.values():
            bar.close()
    result = run_to_json(run, cell_path=str(args.cell))
    save_json_atomic(args.out, result)
    if not args.no_record:
        record_in_cell(args.cell, result)
    if args.export_urdf:
        after = run.after
        write_text_atomic(args.export_urdf, urdf_from_model(after.world_urdf_model(),
                                                            name=f"{cell.name} (calibrated)"))
    _print_result(result)
    return 0


def _print_result(r: dict) -> None:
    obs = r["observability"]
    cond = "inf" if obs["cond"] is None else f"{obs['cond']:.4g}"
    print(f"{r['model']} model, {r['subset']} subset: {obs['n_parameters']} parameters identified "
          f"(rank {obs['rank']}, cond {cond} with {obs['scaling']} scaling, O1 {obs['O1']:.4g}); "
          f"{r['iterations']} iterations, {r['convergence']['reason']}")
    c = r["calibration"]
    orient = "" if c["orientation_rms_rad"] is None else f", {c['orientation_rms_rad'] * 1e3:.4f} mrad"
    print(f"calibration ({c['n']} rows): {c['position_rms_m'] * 1e3:.4f} mm RMS{orient}")
    v = r["verification"]
    if v["n"]:
        for label in ("before", "after"):
            s = v[label]
            o = "" if s["orientation_rms_rad"] is None else \
                f", {s['orientation_rms_rad'] * 1e3:.4f} mrad RMS (max {s['orientation_max_rad'] * 1e3:.4f})"
            print(f"verification {label:6s} ({v['n']} rows): {s['position_rms_m'] * 1e3:.4f} mm RMS "
                  f"(max {s['position_max_m'] * 1e3:.4f}){o}")
    cv = r.get("cross_validation")
    if cv:
        for res in cv["results"]:
            h = res["held_out"]
            o = "" if h["orientation_rms_rad"] is None else f", {h['orientation_rms_rad'] * 1e3:.4f} mrad"
            print(f"cross-validation {res['subset']:16s} ({res['folds']} folds, {res['n_parameters']} params): "
                  f"held-out {h['position_rms_m'] * 1e3:.4f} mm{o}; in-sample "
                  f"{res['in_sample']['position_rms_m'] * 1e3:.4f} mm")
        print(f"recommended subset: {cv['recommended']} ({cv['reason']})")
        for flag in cv["overfitting"]:
            print(f"warning: {flag}", file=sys.stderr)
    for row in r.get("pose_study", []):
        mean = row["position_mean_m"]
        print(f"pose study: {row['n_poses']:3d} poses -> verification position error "
              + ("failed" if mean is None else f"{mean * 1e3:.4f} +- {row['position_std_m'] * 1e3:.4f} mm"))
    for w in r["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    for o in r["outliers"]:
        print(f"warning: row {o['id']} is an outlier (chi2 {o['chi2']:.1f} > {o['threshold']:.1f}); check it or "
              "use --loss soft_l1", file=sys.stderr)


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


# ---- select: measurement configuration selection (calib.select, book chapter 12) ------------------
# One block; the searches live in calib/select/.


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
    p.add_argument("--noise-mm", type=float, help="position noise standard deviation, mm (default: from the cell)")
    p.add_argument("--noise-mrad", type=float, help="orientation noise standard deviation, mrad")
    p.add_argument("--out", required=True, type=Path, help="selection JSON to write")
    p.add_argument("--write-cell", action="store_true",
                   help="record the choice in the cell: measured picks become calibration/verification rows, the "
                        "others are marked in its note_plan column")
    p.add_argument("--plan-csv", type=Path, help="write the joint configurations to drive to, in drive order")


@command("select", "choose measurement configurations from a cell's candidates (observability, simulated annealing)"
         )(_select_args)
def select_cmd(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from calib.cell import load_cell
    from calib.io import save_json_atomic, write_text_atomic
    from calib.select import AnnealSettings, plan_csv_text, select_for_cell, selection_to_json, write_selection_to_cell

    cell = load_cell(args.cell)
    noise = _noise(cell, args)
    settings = AnnealSettings(G=args.G, chi0=args.chi0, k_s=args.ks, max_chains=args.chains, restarts=args.restarts)
    sign = 1.0 if args.measure == "cond" else -1.0  # the trace holds costs: cond, or minus the measure
    bar = tqdm(desc=f"select {args.method}", unit=" moves", leave=False, file=sys.stderr, disable=None)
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
    data = selection_to_json(sel, cell_path=str(args.cell))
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


# ---- end of the select block ------------------------------------------------------------------


# ---- import: FIGAROH CSV -> cell (calib.figaroh) ------------------------------------------------
# Appended as one block; the importer itself lives in calib/figaroh.py.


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
    from calib.figaroh import import_figaroh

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


# ---- end of the import block ------------------------------------------------------------------


# ---- report: a cell's identification as one HTML file, and a PDF (calib.report) ------------------
# Appended as one block; the report itself lives in calib/report/ and static/report/.


def _report_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("cell", type=Path, help="cell directory (with an identification: robocal identify CELL first)")
    p.add_argument("--out", required=True, type=Path, help="the HTML report to write (one self-contained file)")
    p.add_argument("--pdf", type=Path, help="also print the report to this PDF file (needs chromium)")
    p.add_argument("--result", type=Path, help="report this identification result file instead of the cell's "
                   "latest one (for a run made with --no-record)")
    p.add_argument("--scene-html", type=Path, help="embed this 3D view: a whole HTML document such as viser's "
                   "static scene export (without it the report says that no 3D view is embedded)")
    p.add_argument("--scene-image", type=Path, help="a PNG still of that view, shown in the PDF (a WebGL view "
                   "does not print)")


@command("report", "write the calibration report of a cell: HTML, and optionally PDF")(_report_args)
def report_cmd(args: argparse.Namespace) -> int:
    from calib.io import write_text_atomic
    from calib.report import build_pdf, build_report

    scene = None
    if args.scene_html is not None:
        try:
            scene = args.scene_html.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise CalibrationError(f"cannot read the 3D view {args.scene_html}: {exc}; give an HTML file "
                                   "(UTF-8) such as viser's scene export") from exc
    image = None
    if args.scene_image is not None:
        try:
            image = args.scene_image.read_bytes()
        except OSError as exc:
            raise CalibrationError(f"cannot read the 3D view image {args.scene_image}: {exc}") from exc
    html = build_report(args.cell, scene_html=scene, scene_image=image, result=args.result)
    write_text_atomic(args.out, html)
    print(f"wrote {args.out} ({len(html.encode('utf-8')) / 1e6:.1f} MB, self-contained)")
    if args.pdf is not None:
        build_pdf(html, args.pdf)
        print(f"wrote {args.pdf}")
    return 0


# ---- end of the report block ------------------------------------------------------------------
