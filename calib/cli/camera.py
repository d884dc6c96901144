"""robocal camera calibrate: a folder (or zip) of board images to camera.json and an HTML report.

The work is calib.camera._pipeline's (detection, the method, outliers, held-out figures); this module parses
the options, draws the progress bar, prints the figures and writes camera.json and the report.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from calib.cli import command
from calib.cli._common import check_output, progress_bar
from calib.errors import CalibrationError

if TYPE_CHECKING:
    from calib.camera._pipeline import CameraRun

#: Worst images printed (all of them in the report).
_WORST_SHOWN = 10


def _camera_args(p: argparse.ArgumentParser) -> None:
    from calib.camera._model import MODELS
    from calib.camera._pipeline import CLI_METHODS

    sub = p.add_subparsers(dest="camera_command", required=True)
    cal = sub.add_parser("calibrate", help="calibrate a camera from images of a board: camera.json and a report",
                         description="Detect the board in every image, calibrate the camera, print the RMS, the "
                                     "per-image errors, every parameter with its std, the outlier corners and the "
                                     "held-out error, and write camera.json and an HTML report.")
    cal.add_argument("images", type=Path, help="folder (or .zip) of images of one camera at one resolution")
    cal.add_argument("--board", required=True, type=Path, help="board.json of the printed board")
    cal.add_argument("--out", required=True, type=Path, help="camera.json to write")
    cal.add_argument("--method", default="nonlinear", choices=CLI_METHODS,
                     help="nonlinear: bundle adjustment (default); opencv: cv2.calibrateCamera; tsai, fast-rac, "
                          "perpendicular: the book's method on each view, then the bundle started from their median")
    cal.add_argument("--model", default="opencv5", choices=MODELS,
                     help="distortion model: opencv5 (k1 k2 p1 p2 k3), opencv8 (rational), book (Tsai's radial k)")
    cal.add_argument("--fix", default="", metavar="NAMES",
                     help="comma-separated parameters held at their start: k3, tangential, aspect, principal_point, "
                          "distortion, or any parameter name (skew is always held for the opencv models)")
    cal.add_argument("--camera", type=Path, metavar="PRIOR.json",
                     help="a camera.json to start from; the perpendicular method takes its fx, fy and centre")
    cal.add_argument("--report", type=Path, help="HTML report to write (default: beside --out, with .html)")


@command("camera", "camera calibration from images of a board")(_camera_args)
def camera_cmd(args: argparse.Namespace) -> int:
    from calib.camera import CameraFile, detect_folder, read_board, read_camera_json, write_camera_json
    from calib.camera._pipeline import calibrate_detections
    from calib.camera._report import camera_report_html
    from calib.io import write_text_atomic

    report = args.report if args.report is not None else args.out.with_suffix(".html")
    check_output(args.out, "--out")
    check_output(report, "--report")
    if report.resolve() == args.out.resolve():
        raise CalibrationError(f"--report {report} is the camera file itself; give the report another name")
    if not args.images.exists():
        raise CalibrationError(f"{args.images} does not exist; give the folder (or .zip) of calibration images")
    board = read_board(args.board)
    prior = None if args.camera is None else read_camera_json(args.camera).camera
    fix = ("skew", *(f.strip() for f in args.fix.split(",") if f.strip()))
    bar = progress_bar("detect", unit="image")

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.update(done - bar.n)

    try:
        detections = detect_folder(args.images, board, progress=progress)
    finally:
        bar.close()
    for d in detections:  # before any refusal: the per-image messages say what to fix
        print(f"{d.name}: {d.status}: {d.message}")
    run = calibrate_detections(detections, board, method=args.method, model=args.model, fix=fix, prior=prior)
    _print_run(run)
    write_camera_json(args.out, CameraFile.from_calibration(run.calibration))
    write_text_atomic(report, camera_report_html(run, camera_file=args.out.name))
    print(f"wrote {args.out} and the report {report}")
    return 0


def _pm(std: dict[str, float], name: str, fmt: str = ".2f") -> str:
    """" +- std" of an estimated parameter, "" for one held fixed."""
    return f" +- {format(std[name], fmt)}" if name in std else ""


def _print_run(run: CameraRun) -> None:
    cal = run.calibration
    cam = cal.camera
    for v in run.book_views:
        if v.result is None:
            print(f"{run.method} {v.name}: failed: {v.message}")
        else:
            c, std = v.result.camera, v.result.std
            print(f"{run.method} {v.name}: fx {c.fx_px:.2f}{_pm(std, 'fx')} fy {c.fy_px:.2f}{_pm(std, 'fy')} cx "
                  f"{c.cx_px:.2f}{_pm(std, 'cx')} cy {c.cy_px:.2f}{_pm(std, 'cy')} k {c.k_per_px2:.4g}"
                  f"{_pm(std, 'k', '.2g')}/px^2, RMS {v.result.rms_px:.4f} px")
    n_used = len(cal.names)
    print(f"{run.method}, {cam.model} model: {n_used} of {len(run.detections)} images, RMS {cal.rms_px:.4f} px "
          f"(noise per coordinate {cal.sigma_px:.4f} px)")
    order = sorted(range(n_used), key=lambda i: -cal.view_rms_px[i])
    held = dict(run.heldout)
    for i in order[:_WORST_SHOWN]:
        h = held.get(cal.names[i])
        print(f"  {cal.names[i]}: {cal.view_rms_px[i]:.4f} px" + ("" if h is None else f" (held out {h:.4f} px)"))
    if n_used > _WORST_SHOWN:
        print(f"  ... {n_used - _WORST_SHOWN} more in the report")
    for name, value in zip(cal.parameter_names, cam.intrinsics(), strict=True):
        std = "held" if name in cal.fixed else f"+- {cal.std[name]:.4g}"
        print(f"  {name:5s} {value:14.8g}  {std}")
    outliers = run.outliers.outliers
    if outliers:
        print(f"outlier corners (beyond {run.outliers.threshold:g} sigma): "
              + ", ".join(f"{o.name} point {o.index} ({o.normalized:.1f} sigma)" for o in outliers[:_WORST_SHOWN])
              + (f" and {len(outliers) - _WORST_SHOWN} more" if len(outliers) > _WORST_SHOWN else ""))
    else:
        print(f"outlier corners: none beyond {run.outliers.threshold:g} sigma")
    if run.cross_validation is not None and run.heldout_rms_px is not None:
        print(f"held out: {run.heldout_rms_px:.4f} px RMS (each half of the images scored by the camera calibrated "
              f"on the other half); the two cameras differ by {run.cross_validation.ratio:.2f} times their predicted "
              "spread (about 1 when the model fits)")
    else:
        print("held out: not computed (fewer than 6 usable images)")
