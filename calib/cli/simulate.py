"""robocal simulate: write a simulated cell with known errors, base, tool and noise (calib.sim)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from calib.cli import command
from calib.errors import CalibrationError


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
    p.add_argument("--camera", default="fixed", choices=["fixed", "hand", "none"],
                   help="measure with a stationary camera that must see the measured frame (written to cell.json "
                        "planning), or from anywhere; with --measure images: a stationary camera watching a board "
                        "on the flange (fixed) or a camera on the flange watching a fixed board (hand)")
    p.add_argument("--measure", default="pose", choices=["pose", "images"],
                   help="what the cell holds: measurements (--kind), or the camera's images of the board (an image "
                        "cell: camera.json, board.json, images/; measure it with robocal measure)")
    p.add_argument("--stereo", action="store_true",
                   help="with --measure images: a stereo rig instead of one camera (camera.json's camera2 and "
                        "T_camera_camera2, a second image per row in measurements.csv's image2 column); the mount's "
                        "camera is the rig's first")
    p.add_argument("--image-px", type=int, nargs=2, metavar=("W", "H"), default=[1280, 1024],
                   help="image size with --measure images, px")
    p.add_argument("--blur-px", type=float, default=1.0, help="image defocus blur (Gaussian sigma), px")
    p.add_argument("--image-noise", type=float, default=6.0, help="image noise standard deviation, grey levels")
    p.add_argument("--camera-error", type=float, nargs="?", const=0.005, default=0.0, metavar="FRACTION",
                   help="state a slightly wrong camera in camera.json: focal lengths off by FRACTION, the principal "
                        "point by FRACTION of half the image, k1 by 10 FRACTION (0.005 when given alone)")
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
    if args.measure == "images":
        return _simulate_images(args)
    if args.stereo:
        raise CalibrationError("--stereo simulates a stereo rig's images: add --measure images")
    if args.camera == "hand":
        raise CalibrationError("a hand camera is simulated with its images: add --measure images (or use --camera "
                               "fixed or none for a pose cell)")
    sim = simulate(args.robot, n_calibration=args.poses, n_verification=args.verify, n_candidates=args.candidates,
                   noise=noise, rng=np.random.default_rng(args.seed), kind=args.kind, errors=args.errors,
                   length_m=args.error_mm * 1e-3, angle_rad=args.error_mrad * 1e-3, camera=args.camera, seed=args.seed)
    cell = write_simulated_cell(sim, args.out, length_unit=args.units, angle_unit=args.angle_units)
    print(f"wrote {args.out}: {cell.name}; {args.poses} calibration, {args.verify} verification, "
          f"{args.candidates} candidate rows; truth in truth.json")
    return 0


def _simulate_images(args: argparse.Namespace) -> int:
    from calib.cli._common import progress_bar
    from calib.sim import RenderOptions, simulate_image_cell, write_image_cell

    if args.camera == "none":
        raise CalibrationError("an image cell needs a camera: --camera hand (on the flange) or --camera fixed")
    if args.kind != "pose" or args.noise_mm is not None or args.noise_mrad is not None or args.gaussian:
        raise CalibrationError("an image cell's measurements are its images, and their noise the images' own: drop "
                               "--kind and the pose noise options, and set --image-noise and --blur-px instead")
    options = RenderOptions(image_size_px=(args.image_px[0], args.image_px[1]), blur_px=args.blur_px,
                            noise_std=args.image_noise)
    sim = simulate_image_cell(args.robot, mount=args.camera, n_calibration=args.poses, n_verification=args.verify,
                              n_candidates=args.candidates, rng=np.random.default_rng(args.seed), options=options,
                              camera_error=args.camera_error, errors=args.errors, length_m=args.error_mm * 1e-3,
                              angle_rad=args.error_mrad * 1e-3, stereo=args.stereo, seed=args.seed)
    with progress_bar("rendering", total=args.poses + args.verify, unit="image") as bar:
        def advance(*_: object) -> None:
            bar.update(1)

        cell = write_image_cell(sim, args.out, length_unit=args.units, angle_unit=args.angle_units, progress=advance)
    what = "stereo pair" if args.stereo else "camera"
    where = f"a {what} on the flange watching a fixed board" if args.camera == "hand" else \
        f"a fixed {what} watching a board on the flange"
    print(f"wrote {args.out}: {cell.name}; {where}; {args.poses} calibration and {args.verify} verification "
          f"{'image pairs' if args.stereo else 'images'} "
          f"({args.image_px[0]} x {args.image_px[1]} px) in images/, {args.candidates} candidate rows; "
          f"camera.json ({'slightly wrong' if args.camera_error else 'the true camera'}), board.json; truth in "
          f"truth.json; measure it with: robocal measure {args.out} --out POSE_CELL")
    return 0
