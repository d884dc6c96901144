"""robocal measure: an image cell's images to the equivalent pose cell (calib.camera.measure_image_cell)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from calib.cli import command
from calib.errors import CalibrationError


def _measure_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("cell", type=Path, help="image cell directory (or its cell.json)")
    p.add_argument("--out", required=True, type=Path, help="pose cell directory to write")


@command("measure", "measure an image cell: the board's pose in every image, with its covariance, written as a "
                    "pose cell that robocal identify takes")(_measure_args)
def measure_cmd(args: argparse.Namespace) -> int:
    from calib.camera import measure_image_cell, write_measured_cell
    from calib.cell import load_cell
    from calib.cli._common import progress_bar

    source = args.cell.parent if args.cell.name == "cell.json" else args.cell
    if args.out.exists() and (args.out.resolve() == source.resolve() or not args.out.is_dir()
                              or (any(args.out.iterdir()) and not (args.out / "cell.json").exists())):
        raise CalibrationError(f"--out {args.out} is the image cell itself, a file, or a directory that is not a "
                               "cell; choose an empty or new directory for the pose cell")
    cell = load_cell(args.cell)
    total = int(np.sum([s != "candidate" for s in cell.splits]))
    with progress_bar("measuring", total=total, unit="image") as bar:
        def advance(*_: object) -> None:
            bar.update(1)

        measured = measure_image_cell(cell, progress=advance)
    print(f"{cell.name}: mount {measured.mount} (world: the {'board' if measured.mount == 'hand' else 'camera'}, "
          f"measured frame: the {'camera' if measured.mount == 'hand' else 'board'})")
    stereo = measured.stereo
    cams = f" {'camera':>6}" if stereo else ""
    print(f"{'id':<12} {'split':<12} {'status':<12}{cams} {'points':>6} {'rms px':>8} {'std mm':>8} {'std deg':>8}")
    for r in measured.rows:
        cams = f" {r.cameras or '-':>6}" if stereo else ""
        if r.measured:
            print(f"{r.id:<12} {r.split:<12} {r.status:<12}{cams} {r.n_points:>6d} {r.rms_px:>8.3f} "
                  f"{r.position_std_m * 1e3:>8.4f} {np.degrees(r.orientation_std_rad):>8.4f}")
        else:
            print(f"{r.id:<12} {r.split:<12} {r.status:<12}{cams} {r.n_points:>6d} {'-':>8} {'-':>8} {'-':>8}")
    if stereo:
        for r in measured.rows:
            if r.cameras in ("1", "2"):
                print(f"  {r.id}: {r.message}")
    ok = [r for r in measured.rows if r.measured]
    print(f"measured {len(ok)} of {len(measured.rows)} images; RMS {np.sqrt(np.mean([r.rms_px**2 for r in ok])):.3f} "
          f"px; pose std (RMS per axis) {np.sqrt(np.mean([r.position_std_m**2 for r in ok])) * 1e3:.4f} mm, "
          f"{np.degrees(np.sqrt(np.mean([r.orientation_std_rad**2 for r in ok]))):.4f} deg")
    if measured.failed:
        print(f"left out of the pose cell ({len(measured.failed)}):")
        for r in measured.failed:
            print(f"  {r.id} ({r.split}): {r.status}: {r.message}")
    write_measured_cell(measured, args.out)
    print(f"wrote the pose cell {args.out} (each row with its pose covariance, cov_ columns); identify it with: "
          f"robocal identify {args.out} --out result.json")
    return 0
