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
