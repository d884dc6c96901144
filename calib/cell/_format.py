"""The robocal-cell/1 format (DESIGN.md section 4): file names, kinds, splits, columns and units.

The units declared in cell.json apply only to measurements.csv; everything in memory is SI, converted
at the CSV boundary by :func:`to_si` and :func:`from_si`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Literal, get_args

import numpy as np
import numpy.typing as npt

from calib.errors import CellError

Array = npt.NDArray[np.float64]
Kind = Literal["pose", "position", "points", "image"]
Split = Literal["calibration", "verification", "candidate"]
LengthUnit = Literal["m", "mm"]
AngleUnit = Literal["rad", "deg"]

CELL_FORMAT = "robocal-cell/1"
KINDS: tuple[str, ...] = get_args(Kind)
SPLITS: tuple[str, ...] = get_args(Split)
LENGTH_UNITS: tuple[str, ...] = get_args(LengthUnit)
ANGLE_UNITS: tuple[str, ...] = get_args(AngleUnit)

CELL_JSON = "cell.json"
MEASUREMENTS_CSV = "measurements.csv"
TRUTH_JSON = "truth.json"
CAMERA_JSON = "camera.json"
#: Written into the cell by `robocal identify` (record_in_cell) and `robocal select --write-cell`; read by
#: `robocal report` and the workbench (cell.json latest_identification, latest_selection point at them).
RESULT_FILE = "identification.json"
SELECTION_FILE = "selection.json"

POSITION_COLUMNS: tuple[str, ...] = ("x", "y", "z")
QUATERNION_COLUMNS: tuple[str, ...] = ("qw", "qx", "qy", "qz")
IMAGE_COLUMNS: tuple[str, ...] = ("image",)
#: The measurement columns of each kind, in the order they are written.
MEASUREMENT_COLUMNS: dict[str, tuple[str, ...]] = {
    "pose": POSITION_COLUMNS + QUATERNION_COLUMNS, "position": POSITION_COLUMNS, "image": IMAGE_COLUMNS}


#: The components of a row's measurement error whose covariance a pose or position cell may carry: the
#: position difference and the rotation vector of R_measured R_true^T, both in the world frame (the
#: perturbation of calib.se3.pose_error, which identification whitens by).
COVARIANCE_COMPONENTS: dict[str, tuple[str, ...]] = {"pose": ("x", "y", "z", "rx", "ry", "rz"),
                                                     "position": ("x", "y", "z")}


def covariance_columns(kind: str) -> tuple[str, ...]:
    """The optional per-row covariance columns of a kind, cov_<a>_<b> for the upper triangle (a before b),
    in the units of the measurement columns squared (m^2, m rad, rad^2 for an SI cell); () for other kinds."""
    comps = COVARIANCE_COMPONENTS.get(kind, ())
    return tuple(f"cov_{a}_{b}" for i, a in enumerate(comps) for b in comps[i:])


def covariance_scale(kind: str, length_unit: str, angle_unit: str) -> Array:
    """(m, m) the factors that turn a covariance in the file's units into SI (elementwise)."""
    to_si_factor = {"mm": 1e-3, "m": 1.0, "deg": math.pi / 180.0, "rad": 1.0}
    f = np.array([to_si_factor[angle_unit if c.startswith("r") else length_unit]
                  for c in COVARIANCE_COMPONENTS[kind]])
    return np.outer(f, f)


def measurement_columns(kind: str, n_points: int = 0) -> tuple[str, ...]:
    """The measurement columns of a kind; a points cell has x1,y1,z1, ..., xk,yk,zk for its k points."""
    if kind == "points":
        return tuple(f"{axis}{i + 1}" for i in range(n_points) for axis in "xyz")
    return MEASUREMENT_COLUMNS[kind]


def tool_points_from_config(config: dict[str, Any]) -> Array:
    """(k, 3) the known points on the measured frame of a points cell (cell.json measurement.points), m.

    Raises:
        CellError: the list is missing, empty or not numbers.
    """
    raw = (config.get("measurement") or {}).get("points")
    try:
        pts: Array = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError):
        pts = np.zeros((0, 0))
    if pts.ndim != 2 or pts.shape[0] < 1 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
        raise CellError('a points cell needs "measurement": {"kind": "points", "points": [[x, y, z], ...]}: the '
                        "known points in the measured frame, in the cell's length unit, at least one",
                        file=CELL_JSON)
    pts = to_si(pts, units_of(config)[0])
    if np.any(np.abs(pts) > MAX_LENGTH_M):
        raise CellError(f"measurement.points: a coordinate is {np.abs(pts).max():.3g} m, beyond any cell "
                        f"({MAX_LENGTH_M:g} m); check the numbers and units.length", file=CELL_JSON)
    return pts


#: A cell's quaternions are unit to this tolerance (the contract's); a Cell refuses anything further off.
QUATERNION_NORM_TOL = 1e-6
#: A quaternion read from measurements.csv whose norm is off 1 by less than this (rounded output, float32
#: loggers) is normalised with a warning; one further off is refused as a wrong or mistyped value.
QUATERNION_RENORMALISE_TOL = 1e-3
#: No calibration cell is a kilometre across: a coordinate (or prismatic reading) beyond this many metres,
#: or a revolute reading beyond this many radians (160 turns), is a wrong unit or a mistyped exponent, and
#: refused before it overflows the solver.
MAX_LENGTH_M = 1e3
MAX_ANGLE_RAD = 1e3
#: Row weights are relative; a weight beyond this is a mistake (it would drown every other row).
MAX_WEIGHT = 1e6


def check_noise(measurement: Any) -> None:
    """cell.json measurement.noise, when given: {"position_m": s, "orientation_rad": s}, standard deviations.

    Raises:
        CellError: naming cell.json and the key, for a missing, non-numeric or implausible value.
    """
    noise = measurement.get("noise") if isinstance(measurement, dict) else None
    if noise is None:
        return
    example = '{"position_m": 5e-05, "orientation_rad": 0.0003} (standard deviations in m and rad)'
    if not isinstance(noise, dict):
        raise CellError(f"measurement.noise must be an object such as {example}, got {noise!r}", file=CELL_JSON)
    _check_position_orientation(noise, "measurement.noise", low=1e-12,
                                advice=f"with no unit in the text (0.05 mm is 5e-05); such as {example}")


def check_accuracy_target(config: dict[str, Any]) -> None:
    """cell.json accuracy_target, when given: {"position_m": t, "orientation_rad": t}, the held-out RMS errors
    the calibration must reach (orientation optional).

    Raises:
        CellError: naming cell.json and the key, for a missing, non-numeric or implausible value.
    """
    target = config.get("accuracy_target")
    if target is None:
        return
    example = '{"position_m": 0.0002, "orientation_rad": 0.001} (held-out RMS errors in m and rad)'
    if not isinstance(target, dict):
        raise CellError(f"accuracy_target must be an object such as {example}, got {target!r}", file=CELL_JSON)
    unknown = sorted(set(target) - {"position_m", "orientation_rad"})
    if unknown:
        raise CellError(f"accuracy_target has unknown key(s) {', '.join(map(repr, unknown))}; it takes position_m "
                        f"and optionally orientation_rad, such as {example}", file=CELL_JSON)
    _check_position_orientation(target, "accuracy_target", low=1e-9,
                                advice=f"with no unit in the text (0.2 mm is 0.0002); such as {example}, or remove "
                                       "accuracy_target for no target")


def _check_position_orientation(values: dict[str, Any], name: str, *, low: float, advice: str) -> None:
    """`values`["position_m"] (required) and ["orientation_rad"] (optional): plain numbers in [low, 1 m] and
    [low, pi rad]; otherwise a CellError naming `name`.key, ending with `advice`."""
    for key, unit, high, required in (("position_m", "m", 1.0, True), ("orientation_rad", "rad", math.pi, False)):
        if key not in values and not required:
            continue
        value = values.get(key)
        # bool is an int to Python, and a string such as "0.05mm" is what a hand-edited file holds.
        if isinstance(value, bool) or not isinstance(value, int | float) or not low <= value <= high:
            what = "is missing" if key not in values else f"is {value!r}"
            raise CellError(f"{name}.{key} {what}: it must be a number of {unit} between {low:.0e} and "
                            f"{high:.4g} {advice}", file=CELL_JSON)


def units_of(config: dict[str, Any]) -> tuple[str, str]:
    units = config.get("units", {})
    if not isinstance(units, dict):
        raise CellError(f'"units" must be an object such as {{"length": "m", "angle": "rad"}}, got {units!r}',
                        file=CELL_JSON)
    length, angle = units.get("length", "m"), units.get("angle", "rad")
    if length not in LENGTH_UNITS:
        raise CellError(f"units.length must be \"m\" or \"mm\", got {length!r}; set it to the unit of x, y, z "
                        "and of prismatic joint readings in measurements.csv", file=CELL_JSON)
    if angle not in ANGLE_UNITS:
        raise CellError(f"units.angle must be \"rad\" or \"deg\", got {angle!r}; set it to the unit of the "
                        "revolute joint readings in measurements.csv", file=CELL_JSON)
    return length, angle


def to_si(values: Array, unit: str) -> Array:
    if unit == "mm":
        return values / 1000.0
    if unit == "deg":
        return np.deg2rad(values)
    return values


def from_si(values: Array, unit: str) -> Array:
    if unit == "mm":
        return values * 1000.0
    if unit == "deg":
        return np.rad2deg(values)
    return values


def is_inside(rel: str) -> bool:
    p = Path(rel)
    return not p.is_absolute() and ".." not in p.parts
