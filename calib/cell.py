"""Calibration cells on disk: load, validate and save the robocal-cell/1 format (DESIGN.md section 4).

A cell is a directory:

    cell.json           what is calibrated and how it is measured
    robot.urdf          nominal robot (or model.json: a kinematic table)
    measurements.csv    one row per robot configuration
    camera.json         optional: intrinsics
    images/             optional: raw images referenced from measurements.csv
    truth.json          optional: the true parameters (simulated cells only)

Everything in a :class:`Cell` is SI (metres, radians; a prismatic joint reading is a length); the
units declared in cell.json apply only to measurements.csv, which is converted on load and converted
back on save, so a mm/deg cell stays mm/deg. Quaternions are (w, x, y, z).

Every problem with a cell raises :class:`calib.errors.CellError` naming the file, the 1-based data row
(the header is row 0) and the column, and saying what to do. Every file is written atomically, so an
interrupted save never leaves a half-written cell behind.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import functools
import io
import json
import math
import os
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, cast, get_args

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.errors import CalibrationError, CellError
from calib.io import jsonable, load_urdf_checked, parse_number, save_json_atomic, write_bytes_atomic, write_text_atomic
from calib.models import Joint, KinematicModel, model_from_dict, model_to_dict, urdf_model_from_urdf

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
    return _to_si(pts, _units(config)[0])
#: How far a quaternion's norm may be from 1 before the row is rejected (the contract's tolerance).
QUATERNION_NORM_TOL = 1e-6



# --------------------------------------------------------------------------------------------------
# Unit conversion at the CSV boundary.


def _to_si(values: Array, unit: str) -> Array:
    if unit == "mm":
        return values / 1000.0
    if unit == "deg":
        return np.deg2rad(values)
    return values


def _from_si(values: Array, unit: str) -> Array:
    if unit == "mm":
        return values * 1000.0
    if unit == "deg":
        return np.rad2deg(values)
    return values


# --------------------------------------------------------------------------------------------------
# The cell.


def _frozen(values: npt.ArrayLike, shape: tuple[int, ...], what: str) -> Array:
    a = np.array(values, dtype=np.float64)
    if a.shape != shape:
        raise CellError(f"cell {what}: expected shape {shape}, got {a.shape}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False, repr=False)
class Cell:
    """A calibration cell in memory: nominal robot, measurement set and the cell.json settings, SI units.

    Update with :func:`dataclasses.replace` or :meth:`with_rows`; the arrays are read-only and
    validated on construction (shapes, finiteness of measured rows, unit quaternions, weights >= 0).

    Attributes:
        path: the cell directory it was loaded from or saved to, or None for a cell built in memory.
        name: a human-readable name (cell.json "name").
        robot: the cell.json "robot" object: {"urdf", "base_link", "tool_link"} or {"model": "model.json"}.
        kind: what each row measures: "pose" (6-D pose of the measured frame in the world frame),
            "position" (a point in the world frame), "points" (several known points of the measured frame,
            each in the world frame) or "image" (an image of a board).
        joint_names: the n actuated joints of the chain, base to tool (the CSV joint columns).
        joint_limits: (n, 2) lower and upper limit of each joint reading, rad or m.
        ids: (N,) unique row identifiers.
        splits: (N,) "calibration", "verification" or "candidate" (no measurement yet).
        q: (N, n) joint readings, rad (revolute) or m (prismatic).
        positions: (N, 3) measured positions in the world frame, m; NaN rows where nothing is measured.
        quaternions: (N, 4) measured orientations (w, x, y, z) for a pose cell (NaN rows where nothing
            is measured), None for the other kinds.
        weights: (N,) non-negative weight of each row in identification, 1 by default.
        config: the whole cell.json, so that keys this module does not know survive a save.
        truth: truth.json contents (simulated cells), or None.
        joint_kinds: (n,) "revolute" or "prismatic" per joint; empty means "ask the robot model".
        images: (N,) image file per row, relative to the cell directory ("" where none), for an image
            cell; None for the other kinds.
        extra_columns: CSV columns kept verbatim (notes, URDF joints outside the chain), each (N,) text.
        robot_text: contents of the robot file (URDF or model.json), so that a cell saves anywhere.
        camera: camera.json contents, or None.
        points: (N, k, 3) the measured world positions of the k known points (points cell; NaN rows where
            nothing is measured; `positions` holds the first point), None for the other kinds.
    """

    path: Path | None
    name: str
    robot: dict[str, Any]
    kind: Kind
    joint_names: tuple[str, ...]
    joint_limits: Array
    ids: tuple[str, ...]
    splits: tuple[str, ...]
    q: Array
    positions: Array
    quaternions: Array | None
    weights: Array
    config: dict[str, Any] = field(default_factory=dict)
    truth: dict[str, Any] | None = None
    joint_kinds: tuple[str, ...] = ()
    images: tuple[str, ...] | None = None
    extra_columns: dict[str, tuple[str, ...]] = field(default_factory=dict)
    robot_text: str | None = None
    camera: dict[str, Any] | None = None
    points: Array | None = None

    def __post_init__(self) -> None:
        set_ = functools.partial(object.__setattr__, self)
        if self.path is not None:
            set_("path", Path(self.path))
        if self.kind not in KINDS:
            raise CellError(f"cell: measurement kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        set_("joint_names", tuple(self.joint_names))
        set_("ids", tuple(str(i) for i in self.ids))
        set_("splits", tuple(self.splits))
        set_("joint_kinds", tuple(self.joint_kinds))
        n, N = len(self.joint_names), len(self.ids)
        set_("joint_limits", _frozen(self.joint_limits, (n, 2), "joint_limits"))
        set_("q", _frozen(self.q, (N, n), "q"))
        set_("positions", _frozen(self.positions, (N, 3), "positions"))
        set_("weights", _frozen(self.weights, (N,), "weights"))
        if self.kind == "pose":
            if self.quaternions is None:
                raise CellError("cell: a pose cell needs quaternions, shape (N, 4)")
            set_("quaternions", _frozen(self.quaternions, (N, 4), "quaternions"))
        elif self.quaternions is not None:
            raise CellError(f"cell: a {self.kind} cell has no quaternions; pass quaternions=None")
        if self.kind == "image":
            images = ("",) * N if self.images is None else tuple(str(s) for s in self.images)
            if len(images) != N:
                raise CellError(f"cell images: expected {N} entries, got {len(images)}")
            set_("images", images)
        elif self.images is not None:
            raise CellError(f"cell: a {self.kind} cell has no images; pass images=None")
        if self.kind == "points":
            pts = np.asarray(self.points if self.points is not None else np.zeros((N, 0, 3)), dtype=np.float64)
            if pts.ndim != 3 or pts.shape[0] != N or pts.shape[1] < 1 or pts.shape[2] != 3:
                raise CellError(f"cell points: a points cell needs points of shape (N, k, 3), got {pts.shape}")
            set_("points", _frozen(pts, pts.shape, "points"))
        elif self.points is not None:
            raise CellError(f"cell: a {self.kind} cell has no points; pass points=None")
        set_("extra_columns", {str(k): tuple(str(v) for v in vals) for k, vals in self.extra_columns.items()})
        for col, vals in self.extra_columns.items():
            if len(vals) != N:
                raise CellError(f"cell extra column {col!r}: expected {N} values, got {len(vals)}")
        self._check_values()

    def _check_values(self) -> None:
        N = len(self.ids)
        if len(self.splits) != N:
            raise CellError(f"cell splits: expected {N} entries, got {len(self.splits)}")
        bad = sorted({s for s in self.splits if s not in SPLITS})
        if bad:
            raise CellError(f"cell splits must be {', '.join(SPLITS)}; got {', '.join(map(repr, bad))}")
        if len(set(self.ids)) != N:
            dup = sorted({i for i in self.ids if self.ids.count(i) > 1})
            raise CellError(f"cell ids must be unique; repeated: {', '.join(dup)}")
        if len(set(self.joint_names)) != len(self.joint_names):
            raise CellError(f"cell joint names must be unique, got {self.joint_names}")
        if self.joint_kinds and (len(self.joint_kinds) != len(self.joint_names)
                                 or set(self.joint_kinds) - {"revolute", "prismatic"}):
            raise CellError(f"cell joint_kinds: expected one of revolute/prismatic per joint, got {self.joint_kinds}")
        if not np.all(np.isfinite(self.q)):
            raise CellError("cell q: joint readings must be finite in every row, candidates included")
        if not np.all(np.isfinite(self.weights)) or np.any(self.weights < 0):
            raise CellError("cell weights must be finite and non-negative")
        measured = self.splits_array != "candidate"
        if self.kind != "image" and not np.all(np.isfinite(self.positions[measured])):
            raise CellError("cell positions: every calibration and verification row needs a finite position")
        if self.quaternions is not None:
            Q = self.quaternions[measured]
            if not np.all(np.isfinite(Q)):
                raise CellError("cell quaternions: every calibration and verification row needs a finite quaternion")
            norm_error = np.abs(np.linalg.norm(Q, axis=1) - 1.0)
            if np.any(norm_error > QUATERNION_NORM_TOL):
                raise CellError(f"cell quaternions: norms are off 1 by up to {norm_error.max():.3g}; normalise them")
        if self.points is not None and not np.all(np.isfinite(self.points[measured])):
            raise CellError("cell points: every calibration and verification row needs all its points")
        if self.images is not None and any(not self.images[i] for i in np.flatnonzero(measured)):
            raise CellError("cell images: every calibration and verification row of an image cell needs an image")

    def __repr__(self) -> str:
        return (f"Cell({self.name!r}, kind={self.kind!r}, rows={len(self)}, joints={len(self.joint_names)}, "
                f"path={None if self.path is None else str(self.path)!r})")

    def __len__(self) -> int:
        return len(self.ids)

    # ----------------------------------------------------------------------------------------------
    # Derived views.

    @property
    def splits_array(self) -> npt.NDArray[np.str_]:
        """(N,) the splits as a numpy string array, for masks such as ``cell.splits_array == "verification"``."""
        return np.array(self.splits, dtype=str)

    @property
    def measured(self) -> npt.NDArray[np.bool_]:
        """(N,) True for rows that hold a measurement (all calibration/verification rows, some candidates)."""
        if self.kind == "image":
            assert self.images is not None
            return np.array([bool(s) for s in self.images], dtype=bool)
        ok = np.all(np.isfinite(self.positions), axis=1)
        if self.points is not None:
            ok &= np.all(np.isfinite(self.points), axis=(1, 2))
        if self.quaternions is not None:
            ok &= np.all(np.isfinite(self.quaternions), axis=1)
        return ok

    @property
    def length_unit(self) -> LengthUnit:
        """The length unit of measurements.csv ("m" or "mm"); the arrays here are always metres."""
        return cast(LengthUnit, _units(self.config)[0])

    @property
    def angle_unit(self) -> AngleUnit:
        """The angle unit of measurements.csv ("rad" or "deg"); the arrays here are always radians."""
        return cast(AngleUnit, _units(self.config)[1])

    @functools.cached_property
    def row_of(self) -> dict[str, int]:
        """The row index of each id."""
        return {rid: i for i, rid in enumerate(self.ids)}

    def rows_of(self, ids: Sequence[str]) -> npt.NDArray[np.intp]:
        """The row indices of `ids`, in their order; ids the cell does not have are skipped."""
        row_of = self.row_of
        return np.array([row_of[i] for i in ids if i in row_of], dtype=np.intp)

    def split_counts(self) -> dict[str, int]:
        """Rows per split, {"calibration": n, "verification": n, "candidate": n}."""
        return {s: int(np.sum(self.splits_array == s)) for s in SPLITS}

    def indices(self, split: Split) -> npt.NDArray[np.intp]:
        """Row indices (ascending) of the rows in `split` ("calibration", "verification" or "candidate").

        Raises:
            CellError: `split` is not one of the three.
        """
        if split not in SPLITS:
            raise CellError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
        return np.flatnonzero(self.splits_array == split)

    def Ts_world_measured(self) -> Array:
        """(N, 4, 4) measured pose of the measured frame in the world frame, m; NaN where not measured.

        Raises:
            CellError: the cell does not measure poses.
        """
        if self.quaternions is None:
            raise CellError(f"cell {self.name!r} measures {self.kind}s, not poses: it has no measured orientation")
        Ts = np.full((len(self), 4, 4), np.nan)
        rows = self.measured
        if np.any(rows):
            Ts[rows] = se3.transform_from_pq(self.positions[rows], self.quaternions[rows])
        return Ts

    @functools.cached_property
    def _model(self) -> KinematicModel:
        text = self.robot_text
        label = _robot_file(self.robot)
        if text is None:
            if self.path is None:
                raise CellError("the cell has neither robot_text nor a directory to read the robot from; "
                                "build it with new_cell or load_cell", file=label)
            text = _read_text(self.path / label, label)
        model, _ = _model_from_text(self.robot, text, label)
        return model

    def robot_model(self) -> KinematicModel:
        """The nominal kinematic model of the robot (URDF joint-origin model or the model.json table).

        Raises:
            CellError: the robot file is missing or invalid.
        """
        return self._model

    def resolved_joint_kinds(self) -> tuple[str, ...]:
        """(n,) "revolute" or "prismatic" per joint, from `joint_kinds` or else the robot model."""
        return self.joint_kinds or tuple(j.kind for j in self.robot_model().joints)

    def replace(self, **changes: Any) -> Cell:
        """`dataclasses.replace`, keeping the parsed robot model when the robot is unchanged (the same text
        and chain; a renamed robot file is the same robot)."""
        new = dataclasses.replace(self, **changes)
        if "_model" in self.__dict__ and new.robot_text == self.robot_text and _chain(new.robot) == _chain(self.robot):
            new.__dict__["_model"] = self.__dict__["_model"]
        return new

    def with_rows(self, rows: npt.ArrayLike | slice) -> Cell:
        """A copy holding only `rows` (indices in the wanted order, a boolean (N,) mask, or a slice)."""
        all_rows = np.arange(len(self))
        if isinstance(rows, slice):
            index = all_rows[rows]
        else:
            key = np.asarray(rows)
            # An empty list arrives as float64, which numpy refuses as an index.
            index = all_rows[key if key.dtype == bool else key.astype(np.intp)]
        pick = [int(i) for i in np.atleast_1d(index)]
        return self.replace(
            ids=tuple(self.ids[i] for i in pick),
            splits=tuple(self.splits[i] for i in pick),
            q=self.q[pick], positions=self.positions[pick], weights=self.weights[pick],
            quaternions=None if self.quaternions is None else self.quaternions[pick],
            images=None if self.images is None else tuple(self.images[i] for i in pick),
            points=None if self.points is None else self.points[pick],
            extra_columns={k: tuple(v[i] for i in pick) for k, v in self.extra_columns.items()})

    def with_units(self, *, length: LengthUnit | None = None, angle: AngleUnit | None = None) -> Cell:
        """A copy that saves measurements.csv in other units; the SI arrays are unchanged."""
        length_unit, angle_unit = _units(self.config)
        units = {"length": length or length_unit, "angle": angle or angle_unit}
        if units["length"] not in LENGTH_UNITS or units["angle"] not in ANGLE_UNITS:
            raise CellError(f"units must be length {'/'.join(LENGTH_UNITS)} and angle {'/'.join(ANGLE_UNITS)}, "
                            f"got {units}")
        return self.replace(config={**self.config, "units": units})


def joints_outside_limits(cell: Cell, *, tol: float = 0.0) -> list[tuple[str, str, float]]:
    """Joint readings beyond the robot's limits, as (row id, joint name, value in rad or m).

    Load accepts such rows (a technician may have jogged past a soft limit); identification reports
    them. A reading counts as outside when it passes a limit by more than `tol` (rad or m).
    """
    lower = cell.joint_limits[:, 0] - tol
    upper = cell.joint_limits[:, 1] + tol
    out: list[tuple[str, str, float]] = []
    for r, c in zip(*np.nonzero((cell.q < lower) | (cell.q > upper)), strict=True):
        out.append((cell.ids[r], cell.joint_names[c], float(cell.q[r, c])))
    return out


# --------------------------------------------------------------------------------------------------
# Building a cell in memory.


def new_cell(*, name: str, kind: Kind, q: npt.ArrayLike, positions: npt.ArrayLike | None = None,
             quaternions: npt.ArrayLike | None = None, ids: Sequence[str] | None = None,
             splits: Sequence[str] | None = None, weights: npt.ArrayLike | None = None,
             urdf: str | None = None, base_link: str = "base_link", tool_link: str = "tool0",
             model: KinematicModel | None = None, length_unit: LengthUnit = "m", angle_unit: AngleUnit = "rad",
             truth: dict[str, Any] | None = None, images: Sequence[str] | None = None,
             camera: dict[str, Any] | None = None, config: dict[str, Any] | None = None,
             points: npt.ArrayLike | None = None, tool_points: npt.ArrayLike | None = None) -> Cell:
    """Build a cell from arrays (for simulation and import), ready for :func:`save_cell`.

    Give the robot either as URDF text (`urdf`, with `base_link` and `tool_link`; saved as robot.urdf)
    or as a kinematic model (`model`; saved as model.json, joints named as in the model).

    Args:
        name: human-readable cell name.
        kind: "pose", "position" or "image".
        q: (N, n) joint readings, rad or m.
        positions: (N, 3) measured positions in the world frame, m (NaN rows for candidates); None
            for an image cell.
        quaternions: (N, 4) measured orientations (w, x, y, z) for a pose cell.
        ids: (N,) unique row ids; default "0001", "0002", ...
        splits: (N,) splits; default all "calibration".
        weights: (N,) row weights; default 1.
        urdf: URDF text of the nominal robot.
        base_link: URDF link the chain starts from.
        tool_link: URDF link whose frame is measured.
        model: the nominal robot as a kinematic model instead of a URDF.
        length_unit: length unit measurements.csv is written in.
        angle_unit: angle unit measurements.csv is written in.
        truth: truth.json contents, for simulated cells.
        images: (N,) image paths relative to the cell directory, for an image cell.
        camera: camera.json contents.
        points: (N, k, 3) measured world positions of the known points, m, for a points cell.
        tool_points: (k, 3) those points in the measured frame, m (stored in cell.json, in the cell's
            length unit).
        config: further cell.json keys (for example "base" or "tool" transforms).

    Raises:
        CellError: inconsistent arguments or invalid values.
    """
    if (urdf is None) == (model is None):
        raise CellError("new_cell: give the robot either as urdf text or as a kinematic model, exactly one")
    if urdf is not None:
        robot: dict[str, Any] = {"urdf": "robot.urdf", "base_link": base_link, "tool_link": tool_link}
        text = urdf
        nominal, _ = _model_from_text(robot, text, "robot.urdf")
    else:
        assert model is not None
        robot = {"model": "model.json"}
        text = json.dumps(jsonable(model_to_dict(model, name=name)), indent=2) + "\n"
        nominal = model
    q_arr = np.atleast_2d(np.asarray(q, dtype=np.float64))
    N = q_arr.shape[0]
    cfg = copy.deepcopy(config) if config else {}
    cfg.update({"format": CELL_FORMAT, "name": name, "robot": robot,
                "measurement": {**cfg.get("measurement", {}), "kind": kind},
                "units": {"length": length_unit, "angle": angle_unit}})
    _units(cfg)  # validates the units
    if kind == "points":
        if tool_points is None or points is None:
            raise CellError("new_cell: a points cell needs points (N, k, 3) and tool_points (k, 3)")
        cfg["measurement"]["points"] = _from_si(np.asarray(tool_points, dtype=np.float64), length_unit).tolist()
        positions = np.asarray(points, dtype=np.float64)[:, 0, :]
    cell = Cell(
        path=None, name=name, robot=robot, kind=kind, joint_names=nominal.joint_names,
        joint_limits=nominal.joint_limits,
        ids=tuple(f"{i + 1:04d}" for i in range(N)) if ids is None else tuple(ids),
        splits=("calibration",) * N if splits is None else tuple(splits),
        q=q_arr, positions=np.full((N, 3), np.nan) if positions is None else np.asarray(positions, dtype=np.float64),
        quaternions=None if quaternions is None else np.asarray(quaternions, dtype=np.float64),
        weights=np.ones(N) if weights is None else np.asarray(weights, dtype=np.float64),
        config=cfg, truth=copy.deepcopy(truth), joint_kinds=tuple(j.kind for j in nominal.joints),
        images=None if images is None else tuple(images), robot_text=text, camera=copy.deepcopy(camera),
        points=None if points is None else np.asarray(points, dtype=np.float64))
    cell.__dict__["_model"] = nominal
    return cell


# --------------------------------------------------------------------------------------------------
# Reading files.


def _read_bytes(path: Path, label: str) -> bytes:
    if not path.is_file():
        raise CellError(f"file not found at {path}; a cell directory must contain it", file=label)
    try:
        return path.read_bytes()
    except OSError as exc:
        raise CellError(f"cannot read the file ({exc.strerror or exc}); check its permissions", file=label) from exc


def _read_text(path: Path, label: str) -> str:
    data = _read_bytes(path, label)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise CellError(f"is not UTF-8 text (byte {exc.start}); save it as UTF-8", file=label) from exc


def _read_json(path: Path, label: str) -> Any:
    text = _read_text(path, label)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise CellError(f"is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}; fix the syntax",
                        file=label) from exc


def _read_json_object(path: Path, label: str) -> dict[str, Any]:
    data = _read_json(path, label)
    if not isinstance(data, dict):
        raise CellError(f"must hold a JSON object, got a {type(data).__name__}", file=label)
    return data


def _units(config: dict[str, Any]) -> tuple[str, str]:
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


def _robot_file(robot: dict[str, Any]) -> str:
    return str(robot["urdf"] if "urdf" in robot else robot["model"])


def _check_robot(robot: Any) -> dict[str, Any]:
    example = ('{"urdf": "robot.urdf", "base_link": "base_link", "tool_link": "tool0"} or '
               '{"model": "model.json"}')
    if not isinstance(robot, dict) or ("urdf" in robot) == ("model" in robot):
        raise CellError(f'"robot" must be {example}, got {robot!r}', file=CELL_JSON)
    keys = ("urdf", "base_link", "tool_link") if "urdf" in robot else ("model",)
    for key in keys:
        if not isinstance(robot.get(key), str) or not robot[key]:
            raise CellError(f'robot.{key} must be a non-empty string; "robot" must be {example}', file=CELL_JSON)
    return robot


def _chain(robot: dict[str, Any]) -> dict[str, Any]:
    """What of cell.json "robot" the model depends on: the kind of file and the chain's links, not its name."""
    return {k: ("urdf" if k == "urdf" else "model") if k in ("urdf", "model") else v for k, v in robot.items()}


def _model_from_text(robot: dict[str, Any], text: str, label: str) -> tuple[KinematicModel, tuple[str, ...]]:
    """The nominal model and the robot's other actuated joints (URDF joints outside the chain)."""
    if "urdf" not in robot:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise CellError(f"is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}",
                            file=label) from exc
        if not isinstance(data, dict):
            raise CellError("must hold a JSON object written by calib.models.model_to_dict", file=label)
        try:
            return model_from_dict(data, where=label), ()
        except CalibrationError as exc:
            raise CellError(f"is not a usable kinematic model: {exc}", file=label) from exc
    urdf = load_urdf_checked(text.encode("utf-8"), label)
    links = sorted(urdf.link_map)
    for role in ("base_link", "tool_link"):
        if robot[role] not in urdf.link_map:
            raise CellError(f"has no link {robot[role]!r} (cell.json robot.{role}); its links are: "
                            f"{', '.join(links)}; set robot.{role} to one of them", file=label)
    try:
        model = urdf_model_from_urdf(urdf, robot["base_link"], robot["tool_link"])
    except CalibrationError as exc:
        raise CellError(f"{exc}; fix the URDF or robot.base_link/robot.tool_link in cell.json", file=label) from exc
    others = tuple(j for j in urdf.actuated_joint_names if j not in model.joint_names)
    return model, others


@dataclass(frozen=True, eq=False)
class Measurements:
    """The parsed rows of measurements.csv, SI units; see :class:`Cell` for the meaning and shapes."""

    ids: tuple[str, ...]
    splits: tuple[str, ...]
    q: Array
    positions: Array
    quaternions: Array | None
    weights: Array
    images: tuple[str, ...] | None
    extra_columns: dict[str, tuple[str, ...]]
    points: Array | None = None


def read_measurements_csv(path: str | os.PathLike[str], *, joints: Sequence[Joint], kind: Kind,
                          length_unit: LengthUnit = "m", angle_unit: AngleUnit = "rad",
                          other_columns: Collection[str] = (), root: str | os.PathLike[str] | None = None,
                          label: str | None = None, n_points: int = 0) -> Measurements:
    """Read and validate a measurements CSV, converting to SI.

    Args:
        path: the CSV file.
        joints: the chain's joints, whose names are the joint columns (required) and whose kinds pick
            the unit of each reading (revolute: `angle_unit`, prismatic: `length_unit`).
        kind: the measurement kind, which fixes the measurement columns.
        length_unit: unit of x, y, z and of prismatic readings in the file.
        angle_unit: unit of revolute readings in the file.
        other_columns: further allowed columns kept verbatim (the robot's joints outside the chain).
        root: directory that image paths are relative to (image cells); default the CSV's directory.
        label: the file name used in error messages; default the file name.

    Raises:
        CellError: naming the file, the 1-based data row and the column, and what to do.
    """
    p = Path(path)
    label = label or p.name
    text = _read_text(p, label)
    root_dir = Path(root) if root is not None else p.parent
    records = list(csv.reader(io.StringIO(text, newline="")))
    if not records or all(not "".join(r).strip() for r in records):
        raise CellError("is empty; it needs a header line such as id,split,<joint names>,x,y,z,... and one line "
                        "per configuration", file=label)
    header = [h.strip() for h in records[0]]
    joint_names = [j.name for j in joints]
    meas_cols = measurement_columns(kind, n_points)
    expected = ",".join(["id", "split", *joint_names, *meas_cols])
    seen: set[str] = set()
    for name in header:
        if not name:
            raise CellError(f"a header field is empty; name every column (expected {expected})",
                            file=label, row=0, column=name)
        if name in seen:
            raise CellError("the column appears twice in the header; keep one", file=label, row=0, column=name)
        seen.add(name)
    missing = [c for c in ("id", *joint_names, *meas_cols) if c not in seen]
    if missing:
        raise CellError(f"missing column(s) {', '.join(missing)} for a {kind} cell; the header should read "
                        f"{expected}", file=label, row=0, column=missing[0])
    other_meas = {c for k, cols in MEASUREMENT_COLUMNS.items() if k != kind for c in cols} - set(meas_cols)
    extra: list[str] = []
    for name in header:
        if name in ("id", "split", "weight", *joint_names, *meas_cols):
            continue
        if name.startswith("note") or name in other_columns:
            extra.append(name)
        elif name in other_meas:
            raise CellError(f"is a measurement column of another kind, but this cell's measurement kind is "
                            f"{kind!r}; remove the column or change measurement.kind in cell.json",
                            file=label, row=0, column=name)
        else:
            raise CellError(f"unknown joint {name!r}: the robot's joints are {', '.join(joint_names)}; rename the "
                            "column to one of them, or start its name with 'note' to keep it as a comment",
                            file=label, row=0, column=name)
    col = {name: i for i, name in enumerate(header)}

    ids: list[str] = []
    first_row: dict[str, int] = {}
    splits: list[str] = []
    q_rows: list[list[float]] = []
    meas_rows: list[list[float]] = []
    weights: list[float] = []
    images: list[str] = []
    extras: dict[str, list[str]] = {name: [] for name in extra}
    for row, record in enumerate(records[1:], start=1):
        if not "".join(record).strip():
            continue  # blank lines (a trailing newline, spacing) carry nothing
        if len(record) != len(header):
            raise CellError(f"has {len(record)} fields but the header has {len(header)}; check for a missing "
                            "value, a stray comma or a decimal comma", file=label, row=row)
        fields = {name: record[i].strip() for name, i in col.items()}
        rid = fields["id"]
        if not rid:
            raise CellError("id is empty; give every row a unique id", file=label, row=row, column="id")
        if rid in first_row:
            raise CellError(f"duplicate id {rid!r} (first used in row {first_row[rid]}); ids must be unique",
                            file=label, row=row, column="id")
        first_row[rid] = row
        split = fields.get("split", "") or "calibration"
        if split not in SPLITS:
            raise CellError(f"split {split!r} is not one of {', '.join(SPLITS)} (empty means calibration)",
                            file=label, row=row, column="split")
        qs: list[float] = []
        for name in joint_names:
            if not fields[name]:
                raise CellError("joint reading is empty; every row, candidates included, needs all joint "
                                "readings", file=label, row=row, column=name)
            qs.append(parse_number(fields[name], label, row, name))
        values = [fields[c] for c in meas_cols]
        filled = [bool(v) for v in values]
        if split == "candidate" and not any(filled):
            meas = [math.nan] * len(meas_cols)
            image = ""
        else:
            if not all(filled):
                empty = meas_cols[filled.index(False)]
                hint = ("fill all of them or leave them all empty" if split == "candidate"
                        else "fill it, or set split to candidate if this configuration has not been measured yet")
                raise CellError(f"measurement value is empty in a {split} row; {hint}",
                                file=label, row=row, column=empty)
            if kind == "image":
                image = values[0]
                _check_image(image, root_dir, label, row)
                meas = []
            else:
                image = ""
                meas = [parse_number(v, label, row, c) for v, c in zip(values, meas_cols, strict=True)]
                if kind == "pose":
                    norm = math.sqrt(sum(v * v for v in meas[3:]))
                    if abs(norm - 1.0) > QUATERNION_NORM_TOL:
                        raise CellError(
                            f"quaternion (qw, qx, qy, qz) has norm {norm:.9g}, not 1 (tolerance "
                            f"{QUATERNION_NORM_TOL:g}); normalise it (divide the four values by their norm)",
                            file=label, row=row, column="qw")
        weight = 1.0
        if fields.get("weight"):
            weight = parse_number(fields["weight"], label, row, "weight")
            if weight < 0:
                raise CellError(f"weight {weight!r} is negative; use 0 to ignore the row, or a positive weight",
                                file=label, row=row, column="weight")
        ids.append(rid)
        splits.append(split)
        q_rows.append(qs)
        meas_rows.append(meas)
        weights.append(weight)
        images.append(image)
        for name in extra:
            extras[name].append(record[col[name]])
    if not ids:
        raise CellError("has a header but no data rows; add one line per robot configuration", file=label, row=1)

    N = len(ids)
    q_raw = np.array(q_rows, dtype=np.float64).reshape(N, len(joints))
    q = np.column_stack([_to_si(q_raw[:, i], length_unit if j.kind == "prismatic" else angle_unit)
                         for i, j in enumerate(joints)]) if joints else q_raw
    if kind == "image":
        positions = np.full((N, 3), np.nan)
        quaternions = None
    else:
        M = np.array(meas_rows, dtype=np.float64).reshape(N, len(meas_cols))
        positions = _to_si(M[:, :3], length_unit)
        quaternions = M[:, 3:7] if kind == "pose" else None
    points = _to_si(np.array(meas_rows, dtype=np.float64).reshape(N, n_points, 3), length_unit) \
        if kind == "points" else None
    return Measurements(ids=tuple(ids), splits=tuple(splits), q=q, positions=positions, quaternions=quaternions,
                        weights=np.array(weights), images=tuple(images) if kind == "image" else None,
                        extra_columns={k: tuple(v) for k, v in extras.items()}, points=points)


def _check_image(image: str, root: Path, label: str, row: int) -> None:
    if not _inside(image):
        raise CellError(f"image path {image!r} must be relative to the cell directory and inside it (such as "
                        "images/0001.png); copy the image into the cell", file=label, row=row, column="image")
    if not (root / image).is_file():
        raise CellError(f"image file {image!r} not found in the cell directory; copy it there or fix the path",
                        file=label, row=row, column="image")


def load_cell(path: str | os.PathLike[str]) -> Cell:
    """Load and validate a cell directory (or its cell.json).

    Joint readings outside the robot's limits are accepted here; see :func:`joints_outside_limits`.

    Raises:
        CellError: naming the file (relative to the cell), the 1-based data row and the column of the
            first problem found, and what to do about it.
    """
    directory = Path(path)
    if directory.name == CELL_JSON and directory.is_file():
        directory = directory.parent
    if not directory.is_dir():
        raise CellError("cell directory not found; give the path of a directory holding cell.json and "
                        "measurements.csv", file=str(directory))
    config = _read_json_object(directory / CELL_JSON, CELL_JSON)
    if config.get("format") != CELL_FORMAT:
        raise CellError(f'"format" must be "{CELL_FORMAT}", got {config.get("format")!r}; this is not a '
                        "robocal cell, or it was written by an incompatible version", file=CELL_JSON)
    name = config.get("name", directory.name)
    if not isinstance(name, str):
        raise CellError(f'"name" must be a string, got {name!r}', file=CELL_JSON)
    measurement = config.get("measurement")
    kind = measurement.get("kind") if isinstance(measurement, dict) else None
    if kind not in KINDS:
        raise CellError(f'unknown measurement kind {kind!r}; set "measurement": {{"kind": ...}} to one of '
                        f"{', '.join(KINDS)}", file=CELL_JSON)
    length_unit, angle_unit = _units(config)
    robot = _check_robot(config.get("robot"))
    robot_label = _robot_file(robot)
    robot_text = _read_text(directory / robot_label, robot_label)
    model, other_joints = _model_from_text(robot, robot_text, robot_label)

    n_points = tool_points_from_config(config).shape[0] if kind == "points" else 0
    m = read_measurements_csv(directory / MEASUREMENTS_CSV, joints=model.joints, kind=cast(Kind, kind),
                              length_unit=cast(LengthUnit, length_unit), angle_unit=cast(AngleUnit, angle_unit),
                              other_columns=other_joints, root=directory, label=MEASUREMENTS_CSV, n_points=n_points)
    truth = _read_json_object(directory / TRUTH_JSON, TRUTH_JSON) if (directory / TRUTH_JSON).exists() else None
    camera = _read_json_object(directory / CAMERA_JSON, CAMERA_JSON) if (directory / CAMERA_JSON).exists() else None
    cell = Cell(path=directory, name=name, robot=copy.deepcopy(robot), kind=cast(Kind, kind),
                joint_names=model.joint_names, joint_limits=model.joint_limits, ids=m.ids, splits=m.splits, q=m.q,
                positions=m.positions, quaternions=m.quaternions, weights=m.weights, config=config, truth=truth,
                joint_kinds=tuple(j.kind for j in model.joints), images=m.images, extra_columns=m.extra_columns,
                robot_text=robot_text, camera=camera, points=m.points)
    cell.__dict__["_model"] = model
    return cell


# --------------------------------------------------------------------------------------------------
# Writing files.


def _fmt(value: float) -> str:
    # repr is the shortest text that reads back to the same double, so the SI round trip is exact.
    return "" if math.isnan(value) else repr(float(value))


def measurements_csv_text(cell: Cell) -> str:
    """measurements.csv for `cell`, in the cell's declared units (floats in repr precision)."""
    length_unit, angle_unit = _units(cell.config)
    kinds = cell.resolved_joint_kinds()
    q = np.column_stack([_from_si(cell.q[:, i], length_unit if k == "prismatic" else angle_unit)
                         for i, k in enumerate(kinds)]) if kinds else cell.q
    positions = _from_si(cell.positions, length_unit)
    write_weight = bool(np.any(cell.weights != 1.0))
    n_points = 0 if cell.points is None else cell.points.shape[1]
    meas_cols = measurement_columns(cell.kind, n_points)
    header = ["id", "split", *cell.joint_names, *meas_cols, *(["weight"] if write_weight else []),
              *cell.extra_columns]
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(header)
    for r in range(len(cell)):
        row = [cell.ids[r], cell.splits[r], *(_fmt(v) for v in q[r])]
        if cell.kind == "image":
            assert cell.images is not None
            row.append(cell.images[r])
        elif cell.points is not None:
            row += [_fmt(v) for v in _from_si(cell.points[r], length_unit).reshape(-1)]
        else:
            row += [_fmt(v) for v in positions[r]]
            if cell.quaternions is not None:
                row += [_fmt(v) for v in cell.quaternions[r]]
        if write_weight:
            row.append(_fmt(cell.weights[r]))
        row += [vals[r] for vals in cell.extra_columns.values()]
        writer.writerow(row)
    return out.getvalue()


def _inside(rel: str) -> bool:
    p = Path(rel)
    return not p.is_absolute() and ".." not in p.parts


def save_cell(cell: Cell, path: str | os.PathLike[str]) -> Cell:
    """Save `cell` as a cell directory at `path` (created if needed); returns the cell as saved.

    Writes measurements.csv in the cell's declared units, the robot file (robot.urdf or model.json),
    camera.json and truth.json when the cell has them, the images an image cell references (when
    saving elsewhere), and cell.json last, each atomically. Keys of cell.json this module does not know
    are kept. A robot file referenced from outside the cell directory is copied into it under its base
    name, so the saved cell is self-contained.

    Raises:
        CellError: a file cannot be written, the cell has no rows, or it lacks its robot file.
    """
    directory = Path(path)
    if len(cell) == 0:
        # load_cell rejects a header-only measurements.csv, so refuse to write one.
        raise CellError("the cell has no rows; add at least one configuration before saving", file=str(directory))
    if directory.exists() and not directory.is_dir():
        raise CellError("exists and is not a directory; choose another path for the cell", file=str(directory))
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CellError(f"cannot create the cell directory ({exc.strerror or exc})", file=str(directory)) from exc

    robot = copy.deepcopy(cell.robot)
    key = "urdf" if "urdf" in robot else "model"
    robot_rel = str(robot[key])
    robot_text = cell.robot_text
    if robot_text is None:
        if cell.path is None:
            raise CellError("the cell has no robot file to save; build it with new_cell or load_cell", file=robot_rel)
        robot_text = _read_text(cell.path / robot_rel, robot_rel)
    if not _inside(robot_rel):
        robot_rel = Path(robot_rel).name
        robot[key] = robot_rel

    config = copy.deepcopy(cell.config)
    old_measurement = config.get("measurement")
    measurement: dict[str, Any] = dict(old_measurement) if isinstance(old_measurement, dict) else {}
    length_unit, angle_unit = _units(config)
    units: dict[str, Any] = dict(config.get("units") or {})
    units.update({"length": length_unit, "angle": angle_unit})
    config.update({"format": CELL_FORMAT, "name": cell.name, "robot": robot,
                   "measurement": {**measurement, "kind": cell.kind}, "units": units})
    saved = cell.replace(path=directory, robot=robot, config=config, robot_text=robot_text)

    write_text_atomic(directory / MEASUREMENTS_CSV, measurements_csv_text(saved))
    robot_path = directory / robot_rel
    robot_path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(robot_path, robot_text)
    if cell.images is not None and cell.path is not None and cell.path.resolve() != directory.resolve():
        for image in sorted({s for s in cell.images if s}):
            source = cell.path / image
            if _inside(image) and source.is_file():
                (directory / image).parent.mkdir(parents=True, exist_ok=True)
                write_bytes_atomic(directory / image, _read_bytes(source, image))
    if cell.camera is not None:
        save_json_atomic(directory / CAMERA_JSON, cell.camera)
    if cell.truth is not None:
        save_json_atomic(directory / TRUTH_JSON, cell.truth)
    save_json_atomic(directory / CELL_JSON, config)
    return saved
