"""robocal identify: the kinematic parameters of a cell, verified on its held-out rows (calib.identify)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from calib.cli import command
from calib.cli._common import StageBars, add_noise_args, check_output, noise_from_args, print_verdict


def _prior_strength(text: str) -> float | None:
    if text.strip().lower() == "none":
        return None
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number or none, got {text!r}") from None
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a positive number or none, got {text!r}")
    return value


def _positive_mm(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number of mm such as 0.2, got {text!r}") from None
    if not 1e-6 <= value <= 1000.0:
        raise argparse.ArgumentTypeError(f"expected a number of mm between 1e-06 and 1000, got {text!r}")
    return value


def _identify_args(p: argparse.ArgumentParser) -> None:
    from calib.identify import CAMERA_MODES, LOSSES, SCALINGS, SUBSETS
    from calib.models import CONVENTIONS

    p.add_argument("cell", type=Path, help="cell directory (or its cell.json)")
    p.add_argument("--model", default="auto", choices=["auto", *CONVENTIONS],
                   help="kinematic convention to identify in (auto: CPC, or URDF where CPC is singular)")
    p.add_argument("--params", default="complete",
                   help=f"parameter subset: {', '.join(SUBSETS)}, comma-separated parameter names, or auto (the "
                        "subset and prior strength that cross-validation recommends)")
    p.add_argument("--prior", default="none", type=_prior_strength, metavar="STRENGTH|none",
                   help="a prior on deviations from nominal of STRENGTH times the manufacturing tolerances "
                        "(1 mm, 0.1 deg; a MAP fit), or none (ignored with --params auto, which chooses it)")
    p.add_argument("--method", default="auto", choices=["auto", "error-model", "linear", "linear+error-model"],
                   help="error-model: from the nominal robot; linear: the linear solution of book chapter 6 (full "
                        "poses, rows releasing one joint at a time); linear+error-model: the error model started "
                        "from the linear solution; auto: the error model, or linear+error-model when the error "
                        "model from the nominal fails or ends far above the noise")
    p.add_argument("--loss", default="linear", choices=LOSSES, help="linear (Levenberg-Marquardt) or robust")
    p.add_argument("--scaling", default="unit", choices=SCALINGS, help="Jacobian column scaling for observability")
    add_noise_args(p)
    p.add_argument("--cross-validation", default="auto", choices=["auto", "always", "never"],
                   help="compare subsets on held-out rows (auto: for fewer than 40 calibration rows)")
    p.add_argument("--folds", type=int,
                   help="cross-validation folds (default: leave-one-out up to 40 rows, 10 folds beyond)")
    p.add_argument("--seed", type=int, default=0, help="seed of the cross-validation folds")
    p.add_argument("--out", required=True, type=Path, help="result JSON to write")
    p.add_argument("--export-urdf", type=Path, help="write the calibrated robot as a URDF")
    p.add_argument("--no-record", action="store_true", help="do not record the result in the cell")
    p.add_argument("--allow-large-changes", action="store_true",
                   help="accept kinematic parameters that move more than a calibration can (a modified robot)")
    p.add_argument("--target-mm", type=_positive_mm, metavar="MM",
                   help="judge the verdict against this held-out position RMS accuracy target, in mm, instead of "
                        "the cell's accuracy_target")
    p.add_argument("--handeye", type=Path, metavar="HANDEYE_JSON",
                   help="start BASE and TOOL from this hand/eye solution (robocal handeye --out) instead of the "
                        "closed form from the data")
    p.add_argument("--pose-study", action="store_true",
                   help="also report verification error against the number of calibration poses (Fig. 13.3.2)")
    p.add_argument("--one-stage", action="store_true",
                   help="image cells: calibrate robot and camera together from the image points (book chapter 7); "
                        "--params is then the level: tool, base-tool, offsets-lengths or complete")
    p.add_argument("--refine-camera", default="auto", choices=CAMERA_MODES,
                   help="with --one-stage: which intrinsics to refine (auto: the mode cross-validation recommends, "
                        "else the most the views determine; intrinsics: fx, fy, cx, cy; all: also the distortion)")


@command("identify", "identify the robot's kinematic parameters from a cell and verify them on held-out rows"
         )(_identify_args)
def identify_cmd(args: argparse.Namespace) -> int:
    from calib.cell import load_cell
    from calib.cell._files import read_json_object
    from calib.identify import calibrate_cell, record_in_cell, run_to_json
    from calib.io import save_json_atomic, write_text_atomic
    from calib.models import urdf_from_model

    check_output(args.out, "--out")
    check_output(args.export_urdf, "--export-urdf")
    cell = load_cell(args.cell)
    cell_dir = cell.path  # the directory, also when args.cell names its cell.json
    assert cell_dir is not None
    if args.one_stage:
        from calib.cli._identify_one_stage import one_stage_cmd

        return one_stage_cmd(args, cell)
    noise = noise_from_args(cell, args)
    with StageBars("identify") as bars:
        run = calibrate_cell(cell, convention=args.model, subset=args.params, loss=args.loss, scaling=args.scaling,
                             noise=noise, cross_validation=args.cross_validation, folds=args.folds, seed=args.seed,
                             progress=lambda stage, p: bars.update(stage, getattr(p, "iteration", 0),
                                                                   getattr(p, "max_iterations", 0),
                                                                   getattr(p, "cost", 0.0)),
                             pose_study=args.pose_study,
                             allow_large_changes=args.allow_large_changes, prior=args.prior, method=args.method,
                             handeye=None if args.handeye is None else read_json_object(args.handeye,
                                                                                       args.handeye.name))
    result = run_to_json(run, cell_path=str(cell_dir))
    save_json_atomic(args.out, result)
    if not args.no_record:
        record_in_cell(cell_dir, result)
    if args.export_urdf:
        after = run.after
        write_text_atomic(args.export_urdf, urdf_from_model(after.world_urdf_model(),
                                                            name=f"{cell.name} (calibrated)"))
    _print_result(result)
    print_verdict(result, cell.config, args.target_mm)
    return 0


def _print_result(r: dict) -> None:
    obs = r["observability"]
    cond = "inf" if obs["cond"] is None else f"{obs['cond']:.4g}"
    print(f"{r['model']} model, {r['subset']} subset: {obs['n_parameters']} parameters identified "
          f"(rank {obs['rank']}, cond {cond} with {obs['scaling']} scaling, O1 {obs['O1']:.4g}); "
          f"{r['iterations']} iterations, {r['convergence']['reason']}")
    choice = r.get("model_choice") or {}
    for w in choice.get("warnings", []):  # first and plainly: a convention that cannot represent this robot
        print(f"warning: {w}", file=sys.stderr)
    if choice:
        print(f"model: {choice['reason']}")
        for c in choice.get("frame_choices", []):
            print(f"  frame: {c}")
    method = r.get("method")
    if method:
        print(f"method: {method['used']} ({method['reason']})")
    prior = r.get("prior")
    print("prior: none" if not prior else f"prior: {prior['strength']:g} times the manufacturing tolerances "
          "(deviations from nominal held softly: a MAP fit)")
    _print_noise(r["noise"])
    c = r["calibration"]
    orient = "" if c["orientation_rms_rad"] is None else f", {c['orientation_rms_rad'] * 1e3:.4f} mrad"
    print(f"calibration ({c['n']} rows): {c['position_rms_m'] * 1e3:.4f} mm RMS{orient}")
    for w in (r.get("data") or {}).get("weighted_rows", []):
        error = "" if w.get("position_m") is None else f"; its error under this fit {w['position_m'] * 1e3:.4f} mm"
        print(f"row {w['id']} ({w['split']}): " + (f"excluded (weight 0){error}" if w["weight"] == 0 else
                                                  f"weight {w['weight']:g}"))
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
            print(f"cross-validation {res.get('label', res['subset']):27s} ({res['folds']} folds, "
                  f"{res['n_parameters']} params): "
                  f"held-out {h['position_rms_m'] * 1e3:.4f} mm{o}; in-sample "
                  f"{res['in_sample']['position_rms_m'] * 1e3:.4f} mm")
        print(f"recommended: {cv.get('recommended_label', cv['recommended'])} ({cv['reason']})")
        for flag in cv["overfitting"]:
            print(f"warning: {flag}", file=sys.stderr)
    for row in r.get("pose_study", []):
        mean = row["position_mean_m"]
        print(f"pose study: {row['n_poses']:3d} poses -> verification position error "
              + ("failed" if mean is None else f"{mean * 1e3:.4f} +- {row['position_std_m'] * 1e3:.4f} mm"))
    for w in r["warnings"]:
        if w not in choice.get("warnings", []):
            print(f"warning: {w}", file=sys.stderr)
    outliers = r["outliers"]
    if outliers and choice.get("warnings"):  # the convention's own limitation explains them
        print(f"warning: {len(outliers)} rows are outside the noise model ({', '.join(o['id'] for o in outliers[:5])}"
              f"{' ...' if len(outliers) > 5 else ''}): the model, not the data, is the likely cause (first warning)",
              file=sys.stderr)
        outliers = []
    for o in outliers:
        print(f"warning: row {o['id']} is an outlier (chi2 {o['chi2']:.1f} > {o['threshold']:.1f}); check it or "
              "use --loss soft_l1", file=sys.stderr)


def _print_noise(noise: dict) -> None:
    """One line per variance component: declared and tested, or estimated with its uncertainty."""
    scale = {"m": (1e3, "mm"), "rad": (1e3, "mrad")}
    for c in noise.get("components", []):
        k, unit = scale.get(c["unit"], (1.0, c["unit"]))
        if noise.get("source") == "declared":
            test = c.get("test") or {}
            verdict = "" if not test else (f"; the residuals agree (variance factor {test['variance_factor']:.3g})"
                                           if test["passed"] else
                                           f"; the residuals disagree (variance factor {test['variance_factor']:.3g}, "
                                           f"99 % range {test['lower']:.3g}-{test['upper']:.3g})")
            print(f"noise {c['name']}: {c['sigma'] * k:.4g} {unit} declared{verdict}")
        else:
            std = "" if c.get("sigma_std") is None else f" +- {c['sigma_std'] * k:.2g}"
            print(f"noise {c['name']}: {c['sigma'] * k:.4g}{std} {unit} estimated from the residuals "
                  f"(redundancy {c['redundancy']:.1f} of {c['n_equations']} equations)")
