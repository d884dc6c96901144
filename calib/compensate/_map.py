"""Workspace mapping (book section 11.II): measured position errors on a grid, interpolated bilinearly (a
plane, eq. 11.2.1) or trilinearly (a volume), and the command that cancels them.

The robot commanded to a grid node c lands at c + e(c) (e measured minus commanded, world frame). Inside
a cell with fractional offsets a, b (and c) in [0, 1] the error is the weighted mean of its corners,

    e(u, v) = (1-a)(1-b) e00 + a(1-b) e10 + (1-a) b e01 + a b e11          (eq. 11.2.1, each component)

and trilinearly the same over eight corners. The command for a target t solves c + e(c) = t by the
fixed-point iteration c <- t - e(c) (the book's single step is its first iterate). A map never
extrapolates: a target outside the grid is refused per target. The map is valid only for the tool,
approach, payload and temperature it was measured with, and it cannot beat the robot's repeatability,
which is the floor of its predicted error (`CompensationSetup.repeatability_m`).
"""

from __future__ import annotations

import csv
import io
import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from calib.cell._format import to_si
from calib.errors import CalibrationError, CellError
from calib.io import check_comma_separated, field_count_message, parse_number

Array = npt.NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class ErrorMap:
    """Measured position errors on a regular (not necessarily uniform) grid.

    Attributes:
        axes: 2 (x, y: a plane) or 3 (x, y, z) increasing grid coordinates, m, world frame.
        errors: (len(x), len(y)[, len(z)], k) the error measured minus commanded at each node, m, k = 2
            (e_x, e_y: in-plane, as the book's hand-camera map) or 3.
        plane_z_m: the plane's height for a 2-D map (targets must lie on it within `plane_tol_m`).
        plane_tol_m: how far from the plane a target of a 2-D map may be.
    """

    axes: tuple[Array, ...]
    errors: Array
    plane_z_m: float = 0.0
    plane_tol_m: float = 1e-3

    def __post_init__(self) -> None:
        axes = tuple(np.asarray(a, dtype=np.float64) for a in self.axes)
        if len(axes) not in (2, 3):
            raise CalibrationError(f"an error map has 2 or 3 grid axes, got {len(axes)}")
        for name, a in zip("xyz", axes, strict=False):
            if a.ndim != 1 or len(a) < 2 or np.any(np.diff(a) <= 0):
                raise CalibrationError(f"error map axis {name} must have at least 2 increasing values")
        e = np.asarray(self.errors, dtype=np.float64)
        if e.shape[:-1] != tuple(len(a) for a in axes) or e.shape[-1] not in (2, 3):
            raise CalibrationError(f"error map: expected errors of shape {tuple(len(a) for a in axes)} + (2 or 3,), "
                                   f"got {e.shape}")
        object.__setattr__(self, "axes", axes)
        object.__setattr__(self, "errors", e)

    @property
    def dims(self) -> int:
        return len(self.axes)

    def inside(self, points: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """(N,) True where the point lies in the grid (and, for a plane, on it)."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        ok = np.ones(len(p), bool)
        for i, a in enumerate(self.axes):
            ok &= (p[:, i] >= a[0] - 1e-12) & (p[:, i] <= a[-1] + 1e-12)
        if self.dims == 2:
            ok &= np.abs(p[:, 2] - self.plane_z_m) <= self.plane_tol_m
        return ok

    def error_at(self, points: npt.ArrayLike) -> Array:
        """(N, 3) the interpolated error at points (N, 3) (bilinear on a plane, trilinear in a volume; e_z = 0
        for a map of in-plane errors); NaN outside the grid."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        out = np.full((len(p), 3), np.nan)
        ok = self.inside(p)
        if not ok.any():
            return out
        idx, frac = [], []
        for i, a in enumerate(self.axes):
            k = np.clip(np.searchsorted(a, p[ok, i], side="right") - 1, 0, len(a) - 2)
            idx.append(k)
            frac.append((p[ok, i] - a[k]) / (a[k + 1] - a[k]))  # non-unit spacing: scale each axis
        e = np.zeros((int(ok.sum()), self.errors.shape[-1]))
        for corner in itertools.product((0, 1), repeat=self.dims):
            w = np.ones(len(e))
            for c, f in zip(corner, frac, strict=True):
                w *= f if c else 1.0 - f
            node = tuple(k + c for k, c in zip(idx, corner, strict=True))
            e += w[:, None] * self.errors[node]
        out[ok] = 0.0
        out[ok, :e.shape[1]] = e
        return out

    def command(self, targets: npt.ArrayLike, *, iterations: int = 10) -> tuple[Array, npt.NDArray[np.bool_]]:
        """Commands c with c + e(c) = t for targets (N, 3), and which of them the map covers (the others are
        returned unchanged). The fixed point exists when the error varies slowly across the grid."""
        t = np.atleast_2d(np.asarray(targets, dtype=np.float64))
        ok = self.inside(t)
        c = np.array(t)
        for _ in range(iterations):
            e = self.error_at(c[ok])
            inside = np.all(np.isfinite(e), axis=1)
            step = np.where(inside[:, None], t[ok] - e, c[ok])
            c[ok] = step
        ok &= self.inside(c)
        return c, ok


def read_error_map(path: str | Path, *, length_unit: str = "m") -> ErrorMap:
    """An error map from CSV: columns x,y[,z] (the commanded grid node, world frame) and ex,ey[,ez] (measured
    minus commanded), in `length_unit`, one row per node of a complete grid. A map with x,y only is a plane
    at the height given by a constant z column, or z = 0.

    Raises:
        CellError: a missing column, a bad number, or nodes that do not form a complete grid.
    """
    label = Path(path).name
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise CellError(f"cannot be read ({exc.strerror or exc}); check the path", file=str(path)) from exc
    rows = list(csv.reader(io.StringIO(text)))
    header = [h.strip() for h in rows[0]] if rows else []
    check_comma_separated(header, label)
    for c in ("x", "y", "ex", "ey"):
        if c not in header:
            raise CellError(f"has no column {c}; an error map needs x,y[,z],ex,ey[,ez]", file=label, row=0)
    cols = [c for c in ("x", "y", "z", "ex", "ey", "ez") if c in header]
    col = {h: i for i, h in enumerate(header)}
    values = []
    for r, record in enumerate(rows[1:], start=1):
        if not any(f.strip() for f in record):
            continue
        if len(record) != len(header):
            raise CellError(field_count_message(record, len(header)), file=label, row=r)
        values.append([parse_number(record[col[c]].strip(), label, r, c) for c in cols])
    if not values:
        raise CellError("has no rows", file=label)
    v = to_si(np.array(values), length_unit)
    data = dict(zip(cols, v.T, strict=True))
    z = data.get("z")
    volume = z is not None and len(np.unique(z)) > 1
    grid_cols = ("x", "y", "z") if volume else ("x", "y")
    axes = tuple(np.unique(data[c]) for c in grid_cols)
    err_cols = [c for c in ("ex", "ey", "ez") if c in data]
    errors = np.full((*[len(a) for a in axes], len(err_cols)), np.nan)
    index = tuple(np.searchsorted(a, data[c]) for a, c in zip(axes, grid_cols, strict=True))
    errors[index] = np.column_stack([data[c] for c in err_cols])
    if np.isnan(errors).any() or len(values) != errors[..., 0].size:
        shape = " x ".join(str(len(a)) for a in axes)
        raise CellError(f"its {len(values)} nodes do not form a complete grid of {shape} distinct coordinates; "
                        "measure every node once", file=label)
    return ErrorMap(axes, errors, plane_z_m=float(z[0]) if z is not None and not volume else 0.0)


def map_rows(emap: ErrorMap) -> dict[str, Any]:
    """The map's extent and error statistics, for the compensation JSON."""
    e = np.linalg.norm(emap.errors, axis=-1)
    return {"dims": emap.dims, "nodes": int(e.size),
            "extent_m": [[float(a[0]), float(a[-1])] for a in emap.axes],
            "error_rms_m": float(np.sqrt(np.mean(e**2))), "error_max_m": float(e.max())}
