"""The :class:`Cell` object: a calibration cell in memory, SI units, validated on construction; and
:func:`new_cell`, which builds one from arrays."""

from __future__ import annotations

import copy
import dataclasses
import functools
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.cell._files import cell_file, model_from_text, read_text, robot_chain, robot_file
from calib.cell._format import (
    ANGLE_UNITS,
    CELL_FORMAT,
    COVARIANCE_COMPONENTS,
    KINDS,
    LENGTH_UNITS,
    MAX_ANGLE_RAD,
    MAX_LENGTH_M,
    MAX_WEIGHT,
    QUATERNION_NORM_TOL,
    SPLITS,
    AngleUnit,
    Array,
    Kind,
    LengthUnit,
    Split,
    check_accuracy_target,
    check_noise,
    from_si,
    units_of,
)
from calib.errors import CellError
from calib.io import jsonable
from calib.models import KinematicModel, model_to_dict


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
        covariances: (N, m, m) each measured row's error covariance, SI (m = 6 for a pose cell: position and
            rotation vector, in the world frame, as calib.se3.pose_error; m = 3 for a position cell), NaN for
            candidates; None when the rows share the cell's measurement.noise (the usual case). Measuring an
            image cell gives each pose its own, from the corner noise.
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
    covariances: Array | None = None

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
        if self.covariances is not None:
            m = len(COVARIANCE_COMPONENTS.get(self.kind, ()))
            if not m:
                raise CellError(f"cell: a {self.kind} cell has no per-row covariances; pass covariances=None")
            set_("covariances", _frozen(self.covariances, (N, m, m), "covariances"))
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
        check_noise(self.config.get("measurement"))
        check_accuracy_target(self.config)
        # MAX_LENGTH_M and MAX_ANGLE_RAD are both 1e3: one bound for revolute and prismatic readings.
        if not np.all(np.isfinite(self.q)) or np.any(np.abs(self.q) > MAX_ANGLE_RAD):
            raise CellError(f"cell q: joint readings must be finite and within +-{MAX_ANGLE_RAD:g} (rad or m) in every "
                            "row, candidates included")
        if not np.all(np.isfinite(self.weights)) or np.any(self.weights < 0):
            raise CellError("cell weights must be finite and non-negative")
        measured = self.splits_array != "candidate"
        if self.kind != "image" and not np.all(np.isfinite(self.positions[measured])):
            raise CellError("cell positions: every calibration and verification row needs a finite position")
        if np.any(np.abs(self.positions) > MAX_LENGTH_M) or (
                self.points is not None and np.any(np.abs(self.points) > MAX_LENGTH_M)):
            raise CellError(f"cell positions: a coordinate is beyond any cell ({MAX_LENGTH_M:g} m); check its units")
        if self.quaternions is not None:
            Q = self.quaternions[measured]
            if not np.all(np.isfinite(Q)):
                raise CellError("cell quaternions: every calibration and verification row needs a finite quaternion")
            norm_error = np.abs(np.linalg.norm(Q, axis=1) - 1.0)
            if np.any(norm_error > QUATERNION_NORM_TOL):
                raise CellError(f"cell quaternions: norms are off 1 by up to {norm_error.max():.3g}; normalise them")
        if self.points is not None and not np.all(np.isfinite(self.points[measured])):
            raise CellError("cell points: every calibration and verification row needs all its points")
        if self.covariances is not None:
            C = self.covariances[measured]
            if not np.all(np.isfinite(C)) or not np.allclose(C, np.swapaxes(C, 1, 2), rtol=1e-9, atol=0.0) or (
                    len(C) and np.min(np.linalg.eigvalsh(C)) <= 0):
                raise CellError("cell covariances: every measured row needs a finite, symmetric, positive definite "
                                "covariance")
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
        return cast(LengthUnit, units_of(self.config)[0])

    @property
    def angle_unit(self) -> AngleUnit:
        """The angle unit of measurements.csv ("rad" or "deg"); the arrays here are always radians."""
        return cast(AngleUnit, units_of(self.config)[1])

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
        label = robot_file(self.robot)
        if text is None:
            if self.path is None:
                raise CellError("the cell has neither robot_text nor a directory to read the robot from; "
                                "build it with new_cell or load_cell", file=label)
            text = read_text(cell_file(self.path, label, label), label)
        model, _ = model_from_text(self.robot, text, label)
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
        same_robot = new.robot_text == self.robot_text and robot_chain(new.robot) == robot_chain(self.robot)
        if "_model" in self.__dict__ and same_robot:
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
            covariances=None if self.covariances is None else self.covariances[pick],
            extra_columns={k: tuple(v[i] for i in pick) for k, v in self.extra_columns.items()})

    def with_weights(self, weights: Mapping[str, float]) -> Cell:
        """A copy with the weights of the rows named in `weights` ({row id: weight}) changed.

        Weight 0 excludes a row from identification and from the verification figures (the row stays in
        the cell, and a weight > 0 brings it back); other weights scale a calibration row's share of the fit.

        Raises:
            CellError: an id the cell does not have, a candidate row (it has no measurement to weigh), or a
                weight outside 0..MAX_WEIGHT.
        """
        new = np.array(self.weights)
        for rid, weight in weights.items():
            row = self.row_of.get(rid)
            if row is None:
                raise CellError(f"the cell has no row {rid!r}; choose one of its calibration or verification rows")
            if self.splits[row] == "candidate":
                raise CellError(f"row {rid!r} is a candidate (not measured): only calibration and verification "
                                "rows can be excluded or reweighted")
            if isinstance(weight, bool) or not (isinstance(weight, int | float) and 0 <= weight <= MAX_WEIGHT):
                raise CellError(f"the weight of row {rid!r} must be a number from 0 (exclude the row) to "
                                f"{MAX_WEIGHT:g}, got {weight!r}; 1 is a normal row")
            new[row] = float(weight)
        return self.replace(weights=new)

    def with_units(self, *, length: LengthUnit | None = None, angle: AngleUnit | None = None) -> Cell:
        """A copy that saves measurements.csv in other units; the SI arrays are unchanged."""
        length_unit, angle_unit = units_of(self.config)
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
        nominal, _ = model_from_text(robot, text, "robot.urdf")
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
    units_of(cfg)  # validates the units
    if kind == "points":
        if tool_points is None or points is None:
            raise CellError("new_cell: a points cell needs points (N, k, 3) and tool_points (k, 3)")
        cfg["measurement"]["points"] = from_si(np.asarray(tool_points, dtype=np.float64), length_unit).tolist()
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
