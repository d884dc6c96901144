"""What several sub-commands share: the noise options, the check of output paths and the progress bar."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from calib.errors import CalibrationError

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


def check_output(path: Path | None, option: str) -> None:
    """Refuse an output path that cannot be written at once, before a long computation, not after it."""
    if path is None:
        return
    if path.is_dir():
        raise CalibrationError(f"{option} {path} is a directory; give the name of the file to write in it")
    if not path.parent.is_dir():
        raise CalibrationError(f"{option} {path}: the directory {path.parent} does not exist; create it first")


def progress_bar(desc: str, *, total: int | None = None, unit: str = "it") -> tqdm:
    """A progress bar on stderr that disappears when done and stays off when stderr is not a terminal."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, leave=False, file=sys.stderr, disable=None)


class StageBars:
    """One progress bar per stage of a long run (`prefix stage`), the previous one closed when the next stage
    starts; use as a context manager so that every bar closes, also on an error."""

    def __init__(self, prefix: str) -> None:
        self._prefix = prefix
        self._bars: dict[str, tqdm] = {}

    def update(self, stage: str, iteration: int, total: int, cost: float = 0.0) -> None:
        bar = self._bars.get(stage)
        if bar is None:
            self.close()
            bar = self._bars[stage] = progress_bar(f"{self._prefix} {stage}", total=total)
        bar.update(iteration - bar.n)
        if cost:
            bar.set_postfix(cost=f"{cost:.4g}")

    def close(self) -> None:
        for bar in self._bars.values():
            bar.close()

    def __enter__(self) -> StageBars:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()


def print_verdict(result: dict[str, Any], config: dict[str, Any], target_mm: float | None) -> None:
    """The identification's verdict line (calib.identify.cell_verdict), against `target_mm` when given."""
    from calib.identify import cell_verdict

    v = cell_verdict(result, config, target_position_m=None if target_mm is None else target_mm / 1000.0)
    print(f"verdict: {v.level} ({v.rule}): {v.text()}")
