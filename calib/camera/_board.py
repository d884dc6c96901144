"""Calibration boards: the robocal-board/1 file (DESIGN.md section 4a) and each board's points.

A :class:`Board` describes one printed target. Its object points are in the board frame: origin at
point 0, x along a row (the cols direction, to the right as printed), y along a column (down as
printed), z = x cross y into the board, away from a viewer of the printed face. Lengths are metres.

Point numbering per type (k is the point's index in :meth:`Board.object_points` and its id):

- ``chessboard``: cols x rows inner corners (OpenCV's patternSize); point k = j*cols + i at
  (i*square, j*square, 0). Exactly one of cols, rows must be even, so that the board has an odd number
  of squares one way and is not symmetric under a half turn; printed with its top-left square black,
  point 0 is the inner corner of that square (the only black outer corner square for which z points
  into the board).
- ``charuco``: cols x rows squares; inner corner k (OpenCV's ChArUco corner id) at
  ((k mod (cols-1))*square, (k div (cols-1))*square, 0): the origin is the first inner corner, one
  square in from OpenCV's own ChArUco origin (its outer corner). `legacy` selects OpenCV's pre-4.6
  layout, which differs from the current one only when rows is even (the top-left square is white).
- ``circles`` and ``dots``: cols x rows centres, point k = j*cols + i at (i*square, j*square, 0), in
  the order cv2.findCirclesGrid returns them for patternSize (cols, rows) (mirrored when needed so that
  z points into the board). A symmetric grid looks the same after a half turn (and a square one after a
  quarter turn), so its print cannot fix which centre is point 0: it is the one OpenCV puts first.
  ``dots`` is the book's dot grid, whose `dot_radius` the perspective-bias correction needs (section
  2.IX); for ``circles`` it is optional (printed radius, default square/4).
- ``asymmetric-circles``: rows of cols centres, point k = j*cols + i at ((2i + j mod 2)*square,
  j*square, 0), OpenCV's asymmetric grid: neighbouring rows are `square` apart and shifted by `square`,
  centres in a row 2*square apart.
- ``marker``: one ArUco or AprilTag marker of `dictionary` and `id` whose black square has side `size`;
  points 0-3 are its corners in the order OpenCV's detector returns them (top-left, top-right,
  bottom-right, bottom-left as printed) at (-s/2, -s/2, 0), (s/2, -s/2, 0), (s/2, s/2, 0), (-s/2, s/2, 0).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, get_args

import numpy as np
import numpy.typing as npt

from calib.errors import CellError

Array = npt.NDArray[np.float64]
BoardType = Literal["chessboard", "charuco", "circles", "asymmetric-circles", "dots", "marker"]
BOARD_TYPES: tuple[str, ...] = get_args(BoardType)
BOARD_FORMAT = "robocal-board/1"
BOARD_JSON = "board.json"
#: Lengths beyond this are a unit mistake (mm written as m), not a board.
MAX_BOARD_LENGTH_M = 5.0
_GRID_TYPES = ("chessboard", "charuco", "circles", "asymmetric-circles", "dots")
#: The keys board.json may hold per type, besides format, type and units.
_KEYS: dict[str, tuple[str, ...]] = {
    "chessboard": ("cols", "rows", "square"),
    "charuco": ("cols", "rows", "square", "marker", "dictionary", "legacy"),
    "circles": ("cols", "rows", "square", "dot_radius"),
    "asymmetric-circles": ("cols", "rows", "square", "dot_radius"),
    "dots": ("cols", "rows", "square", "dot_radius"),
    "marker": ("dictionary", "id", "size"),
}
#: The keys each type needs.
REQUIRED_KEYS: dict[str, tuple[str, ...]] = {
    "chessboard": ("cols", "rows", "square"),
    "charuco": ("cols", "rows", "square", "marker", "dictionary"),
    "circles": ("cols", "rows", "square"),
    "asymmetric-circles": ("cols", "rows", "square"),
    "dots": ("cols", "rows", "square", "dot_radius"),
    "marker": ("dictionary", "id", "size"),
}
_LENGTH_KEYS = ("square", "marker", "dot_radius", "size")
_EXAMPLES: dict[str, str] = {
    "chessboard": '{"format": "robocal-board/1", "type": "chessboard", "cols": 9, "rows": 6, "square": 0.025, '
                  '"units": "m"}',
    "charuco": '{"format": "robocal-board/1", "type": "charuco", "cols": 7, "rows": 5, "square": 0.04, '
               '"marker": 0.03, "dictionary": "DICT_5X5_100", "legacy": false, "units": "m"}',
    "circles": '{"format": "robocal-board/1", "type": "circles", "cols": 7, "rows": 6, "square": 0.03, "units": "m"}',
    "asymmetric-circles": '{"format": "robocal-board/1", "type": "asymmetric-circles", "cols": 4, "rows": 11, '
                          '"square": 0.02, "units": "m"}',
    "dots": '{"format": "robocal-board/1", "type": "dots", "cols": 10, "rows": 10, "square": 0.01, '
            '"dot_radius": 0.001, "units": "m"}',
    "marker": '{"format": "robocal-board/1", "type": "marker", "dictionary": "DICT_APRILTAG_36h11", "id": 10, '
              '"size": 0.048, "units": "m"}',
}


class BoardError(CellError):
    """A board description (board.json or a Board's arguments) is invalid; the message says how to fix it."""


def aruco_dictionary(name: str) -> Any:
    """OpenCV's predefined ArUco/AprilTag dictionary named `name` (such as "DICT_5X5_100").

    Raises:
        BoardError: no such dictionary.
    """
    import cv2

    value = getattr(cv2.aruco, name, None) if name.startswith("DICT_") else None
    if not isinstance(value, int):
        names = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_") and not n.endswith(("H5", "H9", "H10",
                                                                                                   "H11", "H12")))
        raise BoardError(f"unknown marker dictionary {name!r}; use one of OpenCV's: {', '.join(names)}")
    return cv2.aruco.getPredefinedDictionary(value)


@dataclass(frozen=True)
class Board:
    """A calibration board (DESIGN.md section 4a); lengths in metres. See the module docstring.

    Attributes:
        type: one of BOARD_TYPES.
        cols: chessboard: inner corners along a row; charuco: squares along a row; circle grids: centres
            along a row (0 for a marker).
        rows: the same down a column.
        square: the square side (chessboard, charuco) or the grid spacing (circle grids), m.
        marker: ChArUco marker side, m (smaller than square).
        dictionary: the ArUco/AprilTag dictionary name, such as "DICT_5X5_100" or "DICT_APRILTAG_36h11".
        legacy: ChArUco: OpenCV's pre-4.6 layout.
        dot_radius: circle radius, m (dots: required; circle grids: optional, default square/4).
        id: marker: the marker's id in its dictionary.
        size: marker: the side of its black square, m.
    """

    type: BoardType
    cols: int = 0
    rows: int = 0
    square: float = 0.0
    marker: float | None = None
    dictionary: str | None = None
    legacy: bool = False
    dot_radius: float | None = None
    id: int | None = None
    size: float | None = None

    def __post_init__(self) -> None:
        t = self.type
        if t not in BOARD_TYPES:
            raise BoardError(f"unknown board type {t!r}; use one of {', '.join(BOARD_TYPES)}")
        # cols, rows and square default to 0 (a marker has none); the other keys to None (or False).
        given = {k for k in ("cols", "rows", "square") if getattr(self, k) != 0}
        given |= {k for k in ("marker", "dictionary", "dot_radius", "id", "size") if getattr(self, k) is not None}
        if self.legacy:
            given.add("legacy")
        extra = sorted(given - set(_KEYS[t]))
        if extra:
            raise BoardError(f"a {t} board has no {', '.join(extra)}; its keys are {', '.join(_KEYS[t])}, as in "
                             f"{_EXAMPLES[t]}")
        missing = [k for k in REQUIRED_KEYS[t] if k not in given and k not in ("cols", "rows")]
        if missing:
            raise BoardError(f"a {t} board needs {', '.join(missing)}, as in {_EXAMPLES[t]}")
        for key in _LENGTH_KEYS:
            value = getattr(self, key)
            if key in given:
                _check_length(key, value)
        if t == "marker":
            self._check_marker()
            return
        for key in ("cols", "rows"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int | np.integer):
                raise BoardError(f"{key} must be a whole number, got {value!r}")
        lowest = {"chessboard": 3, "charuco": 3, "circles": 3, "dots": 3, "asymmetric-circles": 2}[t]
        if min(self.cols, self.rows) < lowest or max(self.cols, self.rows) > 200:
            what = "squares" if t == "charuco" else "inner corners" if t == "chessboard" else "centres"
            raise BoardError(f"a {t} board needs {lowest} to 200 {what} each way (cols and rows), got "
                             f"{self.cols} x {self.rows}")
        if t == "asymmetric-circles" and self.rows < 3:
            raise BoardError(f"an asymmetric-circles board needs at least 3 rows, got {self.rows}")
        if t == "chessboard" and (self.cols % 2 == 0) == (self.rows % 2 == 0):
            raise BoardError(f"a {self.cols} x {self.rows} chessboard looks the same after a half turn, so no image "
                             "can tell which corner is point 0; use a board with exactly one of cols, rows even "
                             "(inner corners), such as 9 x 6")
        if t == "charuco":
            self._check_charuco()
        if self.dot_radius is not None:
            spacing = self.square * (math.sqrt(2.0) if t == "asymmetric-circles" else 1.0)
            if self.dot_radius >= 0.5 * spacing:
                raise BoardError(f"dot_radius {self.dot_radius * 1e3:g} mm: neighbouring circles, "
                                 f"{spacing * 1e3:g} mm apart, would touch; use a radius below "
                                 f"{0.4 * spacing * 1e3:.3g} mm")

    def _check_marker(self) -> None:
        assert self.dictionary is not None
        dictionary = aruco_dictionary(self.dictionary)
        n = dictionary.bytesList.shape[0]
        if isinstance(self.id, bool) or not isinstance(self.id, int | np.integer) or not 0 <= self.id < n:
            raise BoardError(f"id must be a whole number from 0 to {n - 1} ({self.dictionary} has {n} markers), "
                             f"got {self.id!r}")

    def _check_charuco(self) -> None:
        assert self.dictionary is not None and self.marker is not None
        if self.marker >= self.square:
            raise BoardError(f"marker {self.marker * 1e3:g} mm must be smaller than square {self.square * 1e3:g} mm "
                             "(a ChArUco marker sits inside a white square; 0.75 x square is usual)")
        n = aruco_dictionary(self.dictionary).bytesList.shape[0]
        needed = self.cols * self.rows // 2
        if needed > n:
            raise BoardError(f"a {self.cols} x {self.rows} ChArUco board needs {needed} markers but "
                             f"{self.dictionary} has {n}; use a larger dictionary such as DICT_5X5_1000")
        if not isinstance(self.legacy, bool):
            raise BoardError(f"legacy must be true or false, got {self.legacy!r}")

    @property
    def n_points(self) -> int:
        """The number of points the board has (its full detection)."""
        if self.type == "marker":
            return 4
        if self.type == "charuco":
            return (self.cols - 1) * (self.rows - 1)
        return self.cols * self.rows

    @property
    def point_pitch(self) -> float:
        """The smallest distance between two points of the board, m (the marker's side for a marker)."""
        if self.type == "marker":
            assert self.size is not None
            return self.size
        return self.square * (math.sqrt(2.0) if self.type == "asymmetric-circles" else 1.0)

    @property
    def circle_radius(self) -> float:
        """The printed circle radius of a circle or dot grid, m (dot_radius, or square/4 when not given)."""
        if self.type not in ("circles", "asymmetric-circles", "dots"):
            raise BoardError(f"a {self.type} board has no circles")
        return self.dot_radius if self.dot_radius is not None else 0.25 * self.square

    def object_points(self) -> Array:
        """(n_points, 3) every point of the board in the board frame, m, row k being point (and id) k."""
        if self.type == "marker":
            assert self.size is not None
            h = 0.5 * self.size
            return np.array([[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]])
        cols = self.cols - 1 if self.type == "charuco" else self.cols
        rows = self.rows - 1 if self.type == "charuco" else self.rows
        j, i = np.divmod(np.arange(cols * rows), cols)
        x = 2.0 * i + (j % 2) if self.type == "asymmetric-circles" else i.astype(np.float64)
        return np.column_stack([x * self.square, j * self.square, np.zeros(cols * rows)])

    def extent(self) -> tuple[Array, Array]:
        """The printed pattern's rectangle in the board frame: its (x, y) minimum and maximum corners, m.

        Chessboard and ChArUco: the outer edge of the squares; circle grids: the centres' bounding box
        grown by one spacing (half a spacing more than a circle); marker: its black square.
        """
        pts = self.object_points()[:, :2]
        pad = 0.0 if self.type == "marker" else self.square
        return pts.min(axis=0) - pad, pts.max(axis=0) + pad

    def describe(self) -> str:
        """One line for people: the type, size and lengths in mm (printed on the board, shown in messages)."""
        if self.type == "marker":
            assert self.size is not None
            return f"marker {self.dictionary} id {self.id}, {self.size * 1e3:g} mm"
        what = {"chessboard": "inner corners", "charuco": "squares"}.get(self.type, "centres")
        pitch = "square" if self.type in ("chessboard", "charuco") else "spacing"
        text = f"{self.type} {self.cols} x {self.rows} {what}, {pitch} {self.square * 1e3:g} mm"
        if self.type == "charuco":
            assert self.marker is not None
            text += f", marker {self.marker * 1e3:g} mm, {self.dictionary}" + (", legacy layout" if self.legacy
                                                                                 else "")
        if self.dot_radius is not None:
            text += f", dot radius {self.dot_radius * 1e3:g} mm"
        return text

    def to_dict(self) -> dict[str, Any]:
        """The board.json object (metres)."""
        out: dict[str, Any] = {"format": BOARD_FORMAT, "type": self.type}
        for key in _KEYS[self.type]:
            value = getattr(self, key)
            if key == "legacy":
                out[key] = bool(value)
            elif key == "dictionary":
                out[key] = value
            elif value is not None:
                out[key] = int(value) if key in ("cols", "rows", "id") else float(value)
        out["units"] = "m"
        return out


def _check_length(key: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
        raise BoardError(f"{key} must be a positive length, got {value!r}")
    if value > MAX_BOARD_LENGTH_M:
        raise BoardError(f"{key} is {value:g} m, larger than any board; check the number and the units")


def board_from_dict(data: Any, *, label: str = BOARD_JSON) -> Board:
    """A Board from the board.json object `data`; lengths in data["units"] ("m" or "mm", default "m").

    Raises:
        BoardError: naming `label` and what is wrong.
    """
    if not isinstance(data, dict):
        raise BoardError(f"must hold a JSON object such as {_EXAMPLES['chessboard']}", file=label)
    if data.get("format") != BOARD_FORMAT:
        raise BoardError(f'"format" must be "{BOARD_FORMAT}", got {data.get("format")!r}', file=label)
    kind = data.get("type")
    if kind not in BOARD_TYPES:
        raise BoardError(f'"type" must be one of {", ".join(BOARD_TYPES)}, got {kind!r}', file=label)
    units = data.get("units", "m")
    if units not in ("m", "mm"):
        raise BoardError(f'"units" must be "m" or "mm", got {units!r}', file=label)
    unknown = sorted(set(data) - {"format", "type", "units", *_KEYS[kind]})
    if unknown:
        raise BoardError(f"unknown key(s) {', '.join(unknown)} for a {kind} board; its keys are "
                         f"{', '.join(_KEYS[kind])}, as in {_EXAMPLES[kind]}", file=label)
    missing = [k for k in REQUIRED_KEYS[kind] if k not in data]
    if missing:
        raise BoardError(f"a {kind} board needs {', '.join(missing)}, as in {_EXAMPLES[kind]}", file=label)
    values: dict[str, Any] = {}
    for key in _KEYS[kind]:
        if key not in data:
            continue
        value = data[key]
        if key in _LENGTH_KEYS:
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise BoardError(f'"{key}" must be a number (a length in {units}), got {value!r}', file=label)
            value = float(value) * (1e-3 if units == "mm" else 1.0)
        elif key == "legacy" and not isinstance(value, bool):
            raise BoardError(f'"legacy" must be true or false, got {value!r}', file=label)
        elif key == "dictionary" and not isinstance(value, str):
            raise BoardError(f'"dictionary" must be a name such as "DICT_5X5_100", got {value!r}', file=label)
        elif key in ("cols", "rows", "id") and (isinstance(value, bool) or not isinstance(value, int)):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                raise BoardError(f'"{key}" must be a whole number, got {value!r}', file=label)
        values[key] = value
    try:
        return Board(type=kind, **values)
    except BoardError as exc:
        raise BoardError(str(exc), file=label) from None


def read_board(path: str | os.PathLike[str]) -> Board:
    """Read board.json (robocal-board/1).

    Raises:
        BoardError: the file is missing, is not JSON or does not describe a valid board (naming the file).
    """
    from calib.cell._files import parse_json

    p = Path(path)
    label = p.name
    if not p.is_file():
        raise BoardError(f"file not found at {p}; write one with `robocal board make` or by hand, such as "
                         f"{_EXAMPLES['chessboard']}", file=label)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise BoardError(f"cannot read the file ({exc.strerror or exc}); check its permissions", file=label) from exc
    except UnicodeDecodeError as exc:
        raise BoardError(f"is not UTF-8 text (byte {exc.start}); save it as UTF-8", file=label) from exc
    try:
        data = parse_json(text, label)
    except CellError as exc:
        raise BoardError(str(exc)) from exc
    return board_from_dict(data, label=label)


def write_board(board: Board, path: str | os.PathLike[str]) -> Path:
    """Write `board` as board.json (robocal-board/1, metres), atomically. Returns the path.

    Raises:
        CellError: the file cannot be written.
    """
    from calib.io import save_json_atomic

    save_json_atomic(path, board.to_dict())
    return Path(path)
