"""What several sub-commands share: the noise options and the progress bar."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from tqdm import tqdm

    from calib.cell import Cell
    from calib.identify import MeasurementNoise


def add_noise_args(p: argparse.ArgumentParser) -> None:
    """--noise-mm and --noise-mrad: the measurement noise standard deviations, overriding the cell's."""
    p.add_argument("--noise-mm", type=float, help="position noise standard deviation, mm (default: from the cell)")
    p.add_argument("--noise-mrad", type=float, help="orientation noise standard deviation, mrad")


def noise_from_args(cell: Cell, args: argparse.Namespace) -> MeasurementNoise:
    """The cell's stated measurement noise, overridden by --noise-mm / --noise-mrad (standard deviations)."""
    from calib.identify import MeasurementNoise, noise_from_cell

    noise = noise_from_cell(cell)
    if args.noise_mm is None and args.noise_mrad is None:
        return noise
    return MeasurementNoise(
        (args.noise_mm if args.noise_mm is not None else noise.position_m * 1e3) * 1e-3,
        (args.noise_mrad if args.noise_mrad is not None else noise.orientation_rad * 1e3) * 1e-3, given=True)


def progress_bar(desc: str, *, total: int | None = None, unit: str = "it") -> tqdm:
    """A progress bar on stderr that disappears when done and stays off when stderr is not a terminal."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, leave=False, file=sys.stderr, disable=None)
