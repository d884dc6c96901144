"""Finding a board in images: OpenCV's detectors, sub-pixel refinement, point ids and a status per image.

:func:`detect` returns a :class:`Detection` with a status:

- ``found``: every point of the board, refined to sub-pixel, numbered as calib.camera._board says
  (image_points[k] is object_points[k], point ids[k] of the board);
- ``partial``: a ChArUco board partly in view (enough corners, not collinear), with the right ids;
- ``not found``: no board (the message says what was seen: nothing, a part of the board at the image
  border, markers of another board);
- ``blurred``: the edges are wider than BLURRED_EDGE_PX (defocus, motion): points are given when found but
  should not be used;
- ``too oblique``: the board is seen at more than TOO_OBLIQUE_DEG from face-on (its grid's
  foreshortening): points are given but their accuracy is poor;
- ``wrong board``: a board was found that does not match board.json (another size, the other ChArUco
  layout, another marker id): the message says what was found.

Detectors: chessboards by cv2.findChessboardCorners (then findChessboardCornersSB, which also measures a
board of another size), corners refined by cv2.cornerSubPix on the image smoothed by a Gaussian of
REFINE_SIGMA_PX (on a sharp image cornerSubPix locks onto the pixel grid by up to 0.1 px; the smoothing
keeps a corner where it is, since a chessboard corner is symmetric about its centre) and reordered to
DESIGN.md 4a's point-0 rule (the square outside point 0 is black, z into the board); ChArUco by
cv2.aruco.CharucoDetector, refined the same way; a single marker by cv2.aruco.ArucoDetector, its corners
refined by intersecting lines fitted to sub-pixel edge points of its four sides; circle grids by
cv2.findCirclesGrid (blob centres) or, for `centres="centroid"` (the book's threshold and centroid,
section 2.X.C), by the grey-level centroid of each dot in a window around the blob: the dot's ink
weighted between the local black and white levels (two-class Otsu threshold of the window). Both
centre estimates carry the perspective bias of section 2.IX; calib.camera._dot_bias corrects it.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from calib.camera._board import Board, aruco_dictionary
from calib.camera._model import CameraError

log = logging.getLogger(__name__)

Array = npt.NDArray[np.float64]
Status = Literal["found", "partial", "not found", "blurred", "too oblique", "wrong board"]
STATUSES: tuple[str, ...] = ("found", "partial", "not found", "blurred", "too oblique", "wrong board")
Centres = Literal["blob", "centroid"]
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")

#: Edges wider than this (10-90 % rise, px) make a view "blurred" (a Gaussian blur of sigma ~2.5 px).
BLURRED_EDGE_PX = 6.5
#: A view more than this far from face-on is "too oblique" (corners smeared along the foreshortened axis).
TOO_OBLIQUE_DEG = 75.0
#: Smoothing before cornerSubPix, px (see the module docstring).
REFINE_SIGMA_PX = 1.5
#: Fewest ChArUco corners for a usable partial view (and they must not lie on one line).
MIN_CHARUCO_CORNERS = 6
#: Intensity spread (grey levels) below which an image is taken as blank.
MIN_CONTRAST = 20.0


class DetectionError(CameraError):
    """A set of images cannot be used (unreadable files, mixed sizes, an empty folder)."""


@dataclass(frozen=True, eq=False)
class Detection:
    """A board's detection in one image.

    Attributes:
        status: one of STATUSES (see the module docstring).
        image_points: (M, 2) detected points, px (u right, v down, origin at the top-left pixel's centre).
        ids: (M,) the board's point ids of image_points (row k of Board.object_points()).
        object_points: (M, 3) the same points in the board frame, m.
        message: what was found, in plain words.
        name: the image's name (file name), or "".
        image_size_px: (width, height) of the image.
        edge_width_px: the sharpness measured: width of the image's sharpest edges, 10-90 % rise, px.
        tilt_deg: the board's angle from face-on estimated from its grid (NaN when not found).
    """

    status: Status
    image_points: Array
    ids: npt.NDArray[np.int64]
    object_points: Array
    message: str
    name: str = ""
    image_size_px: tuple[int, int] = (0, 0)
    edge_width_px: float = math.nan
    tilt_deg: float = math.nan

    @property
    def usable(self) -> bool:
        """True when the points can go into a calibration (found, or a good partial ChArUco view)."""
        return self.status in ("found", "partial")


def _empty(status: Status, message: str, **kw: Any) -> Detection:
    return Detection(status, np.zeros((0, 2)), np.zeros(0, np.int64), np.zeros((0, 3)), message, **kw)


def as_grey(image: npt.ArrayLike) -> npt.NDArray[np.uint8]:
    """`image` as a (H, W) uint8 grey image (colour images are converted as OpenCV does, BGR order)."""
    import cv2

    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if img.ndim != 2 or img.size == 0:
        raise DetectionError(f"an image must be (H, W) grey or (H, W, 3) colour, got shape {img.shape}")
    if img.dtype != np.uint8:
        if img.dtype == np.uint16:
            img = (img / 257.0).round()
        img = np.clip(img, 0, 255)
    return np.asarray(img, dtype=np.uint8)


def _percentile_of_histogram(hist: Array, edges: Array, q: float) -> float:
    """The q-th percentile (0-100) of values binned as `hist` over bin `edges` (linear within a bin)."""
    cdf = np.cumsum(hist) / max(float(hist.sum()), 1.0)
    k = int(np.searchsorted(cdf, q / 100.0))
    return float(edges[min(k + 1, len(edges) - 1)])


def edge_width_px(grey: npt.NDArray[np.uint8]) -> float:
    """The width of the image's sharpest edges, px (10-90 % rise; about 2.56 sigma of a Gaussian blur).

    The image's contrast (1st to 99th percentile) divided by its strong gradients (99.9th percentile of
    the gradient magnitude, grey levels per px), scaled so that a step edge blurred by a Gaussian of
    sigma gives 2.56 sigma. Infinite for a blank image. Percentiles come from histograms (fast on
    megapixel images).
    """
    import cv2

    levels = np.bincount(grey.ravel(), minlength=256).astype(np.float64)
    edges = np.arange(257, dtype=np.float64)
    contrast = _percentile_of_histogram(levels, edges, 99.0) - _percentile_of_histogram(levels, edges, 1.0)
    if contrast < MIN_CONTRAST:
        return math.inf
    gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
    gy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)
    bins_per_level = 16.0  # gradient magnitudes binned at 1/16 grey level per px
    binned = np.minimum(cv2.magnitude(gx, gy) * bins_per_level, 65535.0).astype(np.uint16)
    hist = np.bincount(binned.ravel()).astype(np.float64)
    strong = _percentile_of_histogram(hist, np.arange(len(hist) + 1) / bins_per_level, 99.9)
    # A Gaussian-blurred step's steepest slope is C / (sigma sqrt(2 pi)); its 10-90 % width 2.563 sigma.
    return 2.563 * contrast / (max(strong, 1e-9) * math.sqrt(2.0 * math.pi))


class _Sharpness:
    """An image's edge width (edge_width_px), measured once and only when asked: over the whole image,
    or around the points of a detected board (its bounding box grown by a fifth: faster, and not
    diluted by the background)."""

    def __init__(self, grey: npt.NDArray[np.uint8]) -> None:
        self._grey = grey
        self._whole: float | None = None

    @property
    def whole(self) -> float:
        if self._whole is None:
            self._whole = edge_width_px(self._grey)
        return self._whole

    def around(self, points: Array) -> float:
        h, w = self._grey.shape
        lo, hi = points.min(axis=0), points.max(axis=0)
        grow = 0.2 * (hi - lo) + 8.0
        u0, v0 = np.maximum(np.floor(lo - grow).astype(int), 0)
        u1, v1 = np.minimum(np.ceil(hi + grow).astype(int) + 1, [w, h])
        return edge_width_px(self._grey[v0:v1, u0:u1])


def _tilt_deg(object_xy: Array, image_points: Array) -> float:
    """The board's angle from face-on: arccos of the foreshortening of its grid at the grid's centre.

    The local Jacobian of the board-to-image homography at the centre of the points has singular values
    s1 >= s2; s2 / s1 is the cosine of the tilt for square pixels under weak perspective.
    """
    import cv2

    if len(object_xy) < 4:
        return math.nan
    H, _ = cv2.findHomography(object_xy, image_points, 0)
    if H is None:
        return math.nan
    x, y = object_xy.mean(axis=0)
    w = H[2, 0] * x + H[2, 1] * y + H[2, 2]
    u = (H[0, 0] * x + H[0, 1] * y + H[0, 2]) / w
    v = (H[1, 0] * x + H[1, 1] * y + H[1, 2]) / w
    J = np.array([[H[0, 0] - u * H[2, 0], H[0, 1] - u * H[2, 1]], [H[1, 0] - v * H[2, 0], H[1, 1] - v * H[2, 1]]]) / w
    s = np.linalg.svd(J, compute_uv=False)
    return math.degrees(math.acos(min(1.0, float(s[1] / s[0]))))


def _grid_fit_rms(object_xy: Array, image_points: Array) -> float:
    """RMS px of the homography fitted to a grid's points: near 0 for a grid seen through a lens."""
    import cv2

    H, _ = cv2.findHomography(object_xy, image_points, 0)
    if H is None:
        return math.inf
    proj = cv2.perspectiveTransform(object_xy.reshape(-1, 1, 2), H).reshape(-1, 2)
    return float(np.sqrt(np.mean(np.sum((proj - image_points) ** 2, axis=1))))


def _refine_corners(grey: npt.NDArray[np.uint8], points: Array, clear_px: float) -> Array:
    """cornerSubPix on the smoothed image, its window within `clear_px` of each corner (px free of other
    edges: 0.3 of a square on a chessboard, the white rim around a ChArUco marker)."""
    import cv2

    half = int(np.clip(round(clear_px), 2, 10))
    # Smooth only the board's bounding box (with room for the window and the kernel): fast on large images.
    pad = half + int(4 * REFINE_SIGMA_PX) + 3
    h, w = grey.shape
    u0, v0 = np.maximum(np.floor(points.min(axis=0)).astype(int) - pad, 0)
    u1, v1 = np.minimum(np.ceil(points.max(axis=0)).astype(int) + pad + 1, [w, h])
    smooth = cv2.GaussianBlur(grey[v0:v1, u0:u1].astype(np.float32), (0, 0), REFINE_SIGMA_PX,
                              borderType=cv2.BORDER_REPLICATE)
    pts = np.ascontiguousarray((points - [u0, v0]).reshape(-1, 1, 2), dtype=np.float32)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
    refined = cv2.cornerSubPix(smooth, pts, (half, half), (-1, -1), criteria)
    return refined.reshape(-1, 2).astype(np.float64) + [u0, v0]


def _spacing_px(points: Array, per_row: int) -> float:
    """The median distance between neighbouring points of a row-major grid, px."""
    grid = points.reshape(-1, per_row, 2)
    steps = np.linalg.norm(np.diff(grid, axis=1), axis=-1)
    return float(np.median(steps)) if steps.size else 10.0


def _mean_intensity(grey: npt.NDArray[np.uint8], H: Any, centre_xy: tuple[float, float], half: float) -> float:
    """Mean grey level of a small board-frame square (centre, half side; board units) mapped through H."""
    import cv2

    s = np.linspace(-half, half, 5)
    xs, ys = np.meshgrid(centre_xy[0] + s, centre_xy[1] + s)
    pts = cv2.perspectiveTransform(np.column_stack([xs.ravel(), ys.ravel()]).reshape(-1, 1, 2), H).reshape(-1, 2)
    h, w = grey.shape
    inside = (pts[:, 0] >= 0) & (pts[:, 0] <= w - 1) & (pts[:, 1] >= 0) & (pts[:, 1] <= h - 1)
    if not np.any(inside):
        return math.nan
    p = np.round(pts[inside]).astype(int)
    return float(grey[p[:, 1], p[:, 0]].mean())


def _order_grid(points: Array, per_row: int, n_rows: int, cols: int, rows: int) -> Array:
    """A detected row-major grid (n_rows rows of per_row points) as rows x cols, with z into the board.

    Transposed when the detector's rows run along the board's columns; mirrored when its order is
    left-handed in the image (x cross y must point away from the camera, into the board).
    """
    grid = points.reshape(n_rows, per_row, 2)
    if (per_row, n_rows) != (cols, rows):
        grid = grid.transpose(1, 0, 2)
    dx = grid[:, -1].mean(axis=0) - grid[:, 0].mean(axis=0)
    dy = grid[-1].mean(axis=0) - grid[0].mean(axis=0)
    if dx[0] * dy[1] - dx[1] * dy[0] < 0:
        grid = grid[:, ::-1]
    return grid.reshape(-1, 2)


def _chessboard_point0(grey: npt.NDArray[np.uint8], board: Board, points: Array) -> Array:
    """`points` (rows x cols order, right-handed) turned half a turn when the square outside point 0 is white."""
    import cv2

    ij = board.object_points()[:, :2] / board.square
    H, _ = cv2.findHomography(ij, points, 0)
    first = _mean_intensity(grey, H, (-0.5, -0.5), 0.25)
    last = _mean_intensity(grey, H, (board.cols - 0.5, board.rows - 0.5), 0.25)
    if math.isnan(first) or (not math.isnan(last) and first > last):
        return points[::-1].copy()
    return points


def _finish(grey: npt.NDArray[np.uint8], board: Board, points: Array, ids: npt.NDArray[np.int64], what: str,
            sharp: _Sharpness, status: Status = "found", **kw: Any) -> Detection:
    """The Detection of points found: blurred and too-oblique checks, the message."""
    width = sharp.around(points)
    obj = board.object_points()[ids]
    tilt = _tilt_deg(obj[:, :2], points)
    n = f"{len(ids)}/{board.n_points}"
    if width > BLURRED_EDGE_PX:
        status, message = "blurred", (f"{what}: {n} points, but the image is blurred (edges {width:.1f} px wide, "
                                      f"limit {BLURRED_EDGE_PX:g}); refocus or hold the camera and board still, "
                                      "and retake it")
    elif tilt > TOO_OBLIQUE_DEG:
        status, message = "too oblique", (f"{what}: {n} points, but the board is about {tilt:.0f} deg from face-on "
                                          f"(limit {TOO_OBLIQUE_DEG:g}); turn it towards the camera")
    else:
        message = f"{what}: {n} points, board about {tilt:.0f} deg from face-on, edges {width:.1f} px wide"
    return Detection(status, points, ids, obj, message, edge_width_px=width, tilt_deg=tilt, **kw)


def _not_found(board: Board, sharp: _Sharpness, detail: str, **kw: Any) -> Detection:
    width = sharp.whole
    if math.isinf(width):
        return _empty("not found", "the image is blank (no contrast): check the exposure, the lens cap and the "
                      "lighting", edge_width_px=width, **kw)
    if width > BLURRED_EDGE_PX:
        return _empty("blurred", f"no {board.type} found and the image is blurred (edges {width:.1f} px wide, limit "
                      f"{BLURRED_EDGE_PX:g}); refocus or hold the camera still, and retake it", edge_width_px=width,
                      **kw)
    return _empty("not found", detail, edge_width_px=width, **kw)


def _touches_border(points: Array, shape: tuple[int, ...], margin_px: float) -> bool:
    h, w = shape[:2]
    return bool(np.any(points.min(axis=0) < margin_px) or points[:, 0].max() > w - 1 - margin_px
                or points[:, 1].max() > h - 1 - margin_px)


def _detect_chessboard(grey: npt.NDArray[np.uint8], board: Board, sharp: _Sharpness, **kw: Any) -> Detection:
    import cv2

    size = (board.cols, board.rows)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, corners = cv2.findChessboardCorners(grey, size, flags=flags)
    per_row, n_rows = size
    if not ok:
        # The sector-based detector finds boards the classic one misses and, allowed a larger board,
        # measures the board that is there.
        ok, corners, meta = cv2.findChessboardCornersSBWithMeta(
            grey, (3, 3), cv2.CALIB_CB_LARGER | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE)
        if not ok or corners is None:
            return _not_found(board, sharp, f"no {board.cols} x {board.rows} chessboard found; the whole board must "
                              "be in the image, lit evenly, without glare", **kw)
        n_rows, per_row = meta.shape[:2]
        pts = corners.reshape(-1, 2).astype(np.float64)
        if {per_row, n_rows} != set(size):
            spacing = _spacing_px(pts, per_row)
            j, i = np.divmod(np.arange(per_row * n_rows), per_row)
            ij = np.column_stack([i, j]).astype(np.float64)
            if _grid_fit_rms(ij, pts) > 0.05 * spacing:  # not a grid seen in perspective: a false detection
                return _not_found(board, sharp, f"no {board.cols} x {board.rows} chessboard found; the whole board "
                                  "must be in the image, lit evenly, without glare", **kw)
            tilt = _tilt_deg(ij, pts)
            if per_row * n_rows < board.n_points and tilt > TOO_OBLIQUE_DEG:
                return _empty("too oblique", f"only {per_row} x {n_rows} corners of the chessboard are readable: the "
                              f"board is about {tilt:.0f} deg from face-on (limit {TOO_OBLIQUE_DEG:g}); turn it "
                              "towards the camera", edge_width_px=sharp.whole, tilt_deg=tilt, **kw)
            if _touches_border(pts, grey.shape, 1.5 * spacing):
                return _not_found(board, sharp, f"only part of the chessboard is in the image ({per_row} x {n_rows} "
                                  f"inner corners seen, the board has {board.cols} x {board.rows}); the whole board "
                                  "must be in view", **kw)
            return _empty("wrong board", f"found a {max(per_row, n_rows)} x {min(per_row, n_rows)} chessboard (inner "
                          f"corners) but board.json says {board.cols} x {board.rows}; count the inner corners of the "
                          "printed board and fix cols and rows in board.json", edge_width_px=sharp.whole, **kw)
    pts = corners.reshape(-1, 2).astype(np.float64)
    pts = _order_grid(pts, per_row, n_rows, board.cols, board.rows)
    pts = _refine_corners(grey, pts, 0.3 * _spacing_px(pts, board.cols))
    pts = _chessboard_point0(grey, board, pts)
    return _finish(grey, board, pts, np.arange(board.n_points), "chessboard", sharp, **kw)


def _marker_fit_rms(cv_board: Any, marker_corners: Sequence[Any], marker_ids: Any) -> float:
    """RMS px of a homography fitted to the detected marker corners at their places on `cv_board`."""
    index = {int(m): k for k, m in enumerate(np.asarray(cv_board.getIds()).ravel())}
    obj_all = cv_board.getObjPoints()
    obj, img = [], []
    for corners, m in zip(marker_corners, marker_ids.ravel(), strict=True):
        if int(m) in index:
            obj.append(np.asarray(obj_all[index[int(m)]])[:, :2])
            img.append(np.asarray(corners).reshape(-1, 2))
    if len(obj) < 3:
        return math.nan
    return _grid_fit_rms(np.concatenate(obj).astype(np.float64), np.concatenate(img).astype(np.float64))


def _detect_charuco(grey: npt.NDArray[np.uint8], board: Board, sharp: _Sharpness, **kw: Any) -> Detection:
    import cv2

    from calib.camera._print import opencv_charuco_board

    cv_board = opencv_charuco_board(board)
    detector = cv2.aruco.CharucoDetector(cv_board)
    corners, ids, marker_corners, marker_ids = detector.detectBoard(grey)
    if marker_ids is None or len(marker_ids) == 0:
        return _not_found(board, sharp, f"no {board.dictionary} markers found, so no ChArUco board; check the "
                          "dictionary in board.json and that the board is in view and lit evenly", **kw)
    own = {int(m) for m in np.asarray(cv_board.getIds()).ravel()}
    seen = sorted({int(m) for m in np.asarray(marker_ids).ravel()})
    if not own.intersection(seen):
        return _empty("wrong board", f"found {board.dictionary} markers {', '.join(map(str, seen[:8]))}"
                      f"{' ...' if len(seen) > 8 else ''} but this board's are {min(own)}-{max(own)}; check that "
                      "board.json describes the printed board", edge_width_px=sharp.whole, **kw)
    problem = _charuco_layout_problem(board, cv_board, marker_corners, marker_ids, seen, own, sharp, **kw)
    if problem is not None:
        return problem
    if corners is None or ids is None or len(ids) < MIN_CHARUCO_CORNERS:
        n = 0 if ids is None else len(ids)
        return _not_found(board, sharp, f"ChArUco markers found but only {n} corners (at least "
                          f"{MIN_CHARUCO_CORNERS} needed); show more of the board", **kw)
    ids_ = np.asarray(ids, np.int64).ravel()
    pts = corners.reshape(-1, 2).astype(np.float64)
    order = np.argsort(ids_)
    ids_, pts = ids_[order], pts[order]
    if cv_board.checkCharucoCornersCollinear(ids_.astype(np.int32).reshape(-1, 1)):
        return _not_found(board, sharp, f"the {len(ids_)} ChArUco corners seen lie on one line; show more of the "
                          "board", **kw)
    assert board.marker is not None
    rim = 0.5 * (board.square - board.marker) / board.square  # white around a marker, in squares
    pts = _refine_corners(grey, pts, 0.7 * rim * _charuco_spacing(board, ids_, pts))
    status: Status = "found" if len(ids_) == board.n_points else "partial"
    return _finish(grey, board, pts, ids_, "ChArUco" + (" (partial view)" if status == "partial" else ""), sharp,
                   status, **kw)


def _charuco_layout_problem(board: Board, cv_board: Any, marker_corners: Sequence[Any], marker_ids: Any,
                            seen: list[int], own: set[int], sharp: _Sharpness, **kw: Any) -> Detection | None:
    """A "wrong board" Detection when the markers seen do not sit where board.json puts them, else None."""
    from calib.camera._print import opencv_charuco_board

    # The board's markers seen must sit where board.json puts them (up to a homography; the tolerance
    # leaves room for lens distortion): a wrong size, marker ratio or layout moves them.
    tolerance_px = 0.15 * _marker_side_px(marker_corners)
    rms_own = _marker_fit_rms(cv_board, marker_corners, marker_ids)
    if not rms_own > tolerance_px:  # also NaN: fewer than 3 of the board's markers cannot tell
        return None
    if board.rows % 2 == 0:
        # The two layouts put the markers on different squares when rows is even.
        other = opencv_charuco_board(dataclasses.replace(board, legacy=not board.legacy))
        rms_other = _marker_fit_rms(other, marker_corners, marker_ids)
        if rms_other <= tolerance_px:
            printed = "OpenCV's pre-4.6 (legacy)" if not board.legacy else "the current (OpenCV 4.6 and later)"
            return _empty("wrong board", f"the printed ChArUco board has {printed} layout, board.json the other "
                          f"one (its markers fit that layout to {rms_other:.1f} px, this one to {rms_own:.1f} px); "
                          f'set "legacy": {"true" if not board.legacy else "false"} in board.json',
                          edge_width_px=sharp.whole, **kw)
    foreign = sorted(set(seen) - own)
    if foreign:
        return _empty("wrong board", f"found {board.dictionary} markers {', '.join(map(str, foreign[:8]))}"
                      f"{' ...' if len(foreign) > 8 else ''}, which a {board.cols} x {board.rows} ChArUco board "
                      f"does not have (its markers are {min(own)}-{max(own)}); the printed board is another one: "
                      "count its squares and fix board.json", edge_width_px=sharp.whole, **kw)
    return _empty("wrong board", f"the {board.dictionary} markers found do not sit where a {board.describe()} "
                  f"board has them (they fit its layout to {rms_own:.1f} px only); check cols, rows, square and "
                  "marker in board.json against the print", edge_width_px=sharp.whole, **kw)


def _marker_side_px(marker_corners: Sequence[Any]) -> float:
    quads = np.concatenate([np.asarray(c).reshape(-1, 4, 2) for c in marker_corners])
    return float(np.median(np.linalg.norm(quads - np.roll(quads, 1, axis=1), axis=-1)))


def _charuco_spacing(board: Board, ids: npt.NDArray[np.int64], pts: Array) -> float:
    """The median image distance between two ChArUco corners one square apart, px."""
    per_row = board.cols - 1
    steps = [np.linalg.norm(pts[a] - pts[b]) for a in range(len(ids)) for b in range(a + 1, len(ids))
             if (ids[b] - ids[a] == 1 and ids[a] // per_row == ids[b] // per_row) or ids[b] - ids[a] == per_row]
    return float(np.median(steps)) if steps else 10.0


def _edge_points(grey_f: npt.NDArray[np.float32], a: Array, b: Array, half_px: float) -> Array:
    """Sub-pixel points on the straight edge from corner a to corner b of a dark square (dark on the right
    of a -> b in the image, which is inside for the clockwise order top-left, top-right, ...)."""
    import cv2

    direction = (b - a) / np.linalg.norm(b - a)
    normal = np.array([direction[1], -direction[0]])  # points out of the square (to the left of a -> b)
    ts = np.linspace(0.12, 0.88, 39)
    offsets = np.linspace(-half_px, half_px, 41)
    pts = a[None, None, :] + ((b - a)[None, None, :] * ts[:, None, None]) + offsets[None, :, None] * normal
    prof = cv2.remap(grey_f, pts[..., 0].astype(np.float32), pts[..., 1].astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE)
    out = []
    for k in range(len(ts)):
        p = prof[k].astype(np.float64)
        level = 0.5 * (p[:5].mean() + p[-5:].mean())
        above = np.nonzero(np.diff(np.sign(p - level)) > 0)[0]
        if len(above) != 1:
            continue
        j = above[0]
        frac = (level - p[j]) / (p[j + 1] - p[j])
        out.append((ts[k], *(pts[k, 0] + (offsets[j] + frac * (offsets[1] - offsets[0]) - offsets[0]) * normal)))
    return np.array(out).reshape(-1, 3)


def _refine_quad(grey: npt.NDArray[np.uint8], corners: Array, bits: int) -> Array:
    """A marker's 4 corners (clockwise from top-left) refined as the intersections of lines fitted to
    sub-pixel points of its 4 edges (the 50 % crossing between its black border and the white around it).

    Each corner joins lines fitted to the halves of its two edges next to it, which keeps the error of
    edges curved by lens distortion small."""
    grey_f = grey.astype(np.float32)
    side = float(np.mean(np.linalg.norm(corners - np.roll(corners, -1, axis=0), axis=1)))
    half = float(np.clip(0.7 * side / bits, 1.5, 6.0))
    edges = [_edge_points(grey_f, corners[k], corners[(k + 1) % 4], half) for k in range(4)]

    def line(points: Array) -> tuple[Array, float]:
        centre = points.mean(axis=0)
        n = np.linalg.svd(points - centre)[2][1]
        return n, float(n @ centre)

    refined = np.empty((4, 2))
    for k in range(4):
        before, after = edges[(k - 1) % 4], edges[k]  # corner k ends edge k-1 and starts edge k
        near_end, near_start = before[before[:, 0] >= 0.5, 1:], after[after[:, 0] <= 0.5, 1:]
        if len(near_end) < 4 or len(near_start) < 4:
            return corners
        (n1, c1), (n2, c2) = line(near_end), line(near_start)
        refined[k] = np.linalg.solve(np.array([n1, n2]), np.array([c1, c2]))
    if np.max(np.linalg.norm(refined - corners, axis=1)) > 0.5 * side / bits:
        return corners  # the fit went astray (occlusion, glare): keep OpenCV's corners
    return refined


def _detect_marker(grey: npt.NDArray[np.uint8], board: Board, sharp: _Sharpness, **kw: Any) -> Detection:
    import cv2

    assert board.dictionary is not None
    dictionary = aruco_dictionary(board.dictionary)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    corners, ids, _ = cv2.aruco.ArucoDetector(dictionary, params).detectMarkers(grey)
    seen = [] if ids is None else [int(i) for i in ids.ravel()]
    if board.id not in seen:
        if seen:
            return _empty("wrong board", f"found {board.dictionary} marker id {', '.join(map(str, sorted(seen)))} but "
                          f"board.json says id {board.id}; fix the id in board.json or show the right marker",
                          edge_width_px=sharp.whole, **kw)
        return _not_found(board, sharp, f"no {board.dictionary} marker found; check the dictionary in board.json, "
                          "and that the marker with its white border is in view", **kw)
    quad = corners[seen.index(int(board.id))].reshape(4, 2).astype(np.float64)
    quad = _refine_quad(grey, quad, dictionary.markerSize + 2)
    return _finish(grey, board, quad, np.arange(4), f"marker id {board.id}", sharp, **kw)


def _dot_centroids(grey: npt.NDArray[np.uint8], centres: Array, spacing_px: float) -> Array:
    """Grey-level centroids of the dark dots around `centres`: each pixel weighted by its ink, between
    the window's white and black levels (Otsu's two classes), within 0.45 spacing of the blob centre."""
    import cv2

    radius = max(2.0, 0.45 * spacing_px)
    r = int(math.ceil(radius))
    h, w = grey.shape
    out = centres.copy()
    for k, (u, v) in enumerate(centres):
        u0, v0 = int(round(u)), int(round(v))
        if u0 - r < 0 or v0 - r < 0 or u0 + r >= w or v0 + r >= h:
            continue
        win = grey[v0 - r:v0 + r + 1, u0 - r:u0 + r + 1]
        yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
        disc = xx**2 + yy**2 <= radius**2
        thresh, _ = cv2.threshold(win[disc].reshape(1, -1), 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
        values = win.astype(np.float64)
        dark, light = values[disc & (values <= thresh)], values[disc & (values > thresh)]
        if dark.size == 0 or light.size == 0:
            continue
        black, white = float(np.median(dark)), float(np.median(light))
        ink = np.clip((white - values) / max(white - black, 1.0), 0.0, 1.0) * disc
        mass = ink.sum()
        if mass > 0:
            out[k] = (u0 + (ink * xx).sum() / mass, v0 + (ink * yy).sum() / mass)
    return out


def _grid_continues(grey: npt.NDArray[np.uint8], board: Board, points: Array) -> list[str]:
    """The sides of a detected circle grid past which the print has more dots (a larger grid than board.json's).

    The grid's homography predicts where a further row or column of dots would be; a side continues
    when most of those places hold a dot: dark at the centre (nearer the grid's dots than its paper)
    and paper around it (half a spacing away), which a dark background off the sheet is not.
    """
    import cv2

    xy = board.object_points()[:, :2] / board.square
    H, _ = cv2.findHomography(xy, points, 0)
    if H is None:
        return []
    # The next dot along a row, and the next row of the same shift, are 2 squares away on an asymmetric grid.
    step = 2.0 if board.type == "asymmetric-circles" else 1.0
    h, w = grey.shape
    probe = max(1, int(0.1 * _spacing_px(points, board.cols) / step))

    def darkness(board_xy: Array) -> Array:
        img = cv2.perspectiveTransform(board_xy.reshape(-1, 1, 2), H).reshape(-1, 2)
        values = np.full(len(img), np.nan)
        for k, (u, v) in enumerate(np.round(img).astype(int)):
            if probe <= u < w - probe and probe <= v < h - probe:
                values[k] = grey[v - probe:v + probe + 1, u - probe:u + probe + 1].mean()
        return values

    grid = xy.reshape(board.rows, board.cols, 2)
    dots = float(np.nanmean(darkness(xy)))
    paper = float(np.nanmean(darkness(0.5 * (grid[:-1, :-1] + grid[1:, 1:]).reshape(-1, 2))))
    sides = {"left": grid[:, 0] - [step, 0.0], "right": grid[:, -1] + [step, 0.0],
             "top": grid[0] - [0.0, step], "bottom": grid[-1] + [0.0, step]}
    level = 0.5 * (dots + paper)
    out = []
    for name, places in sides.items():
        centre = darkness(np.asarray(places, dtype=np.float64))
        around = np.min([darkness(np.asarray(places, dtype=np.float64) + d) for d in
                         ([0.5, 0.0], [-0.5, 0.0], [0.0, 0.5], [0.0, -0.5])], axis=0)
        seen = np.isfinite(centre) & np.isfinite(around)
        if seen.sum() >= 2 and np.mean((centre < level) & (around > level), where=seen) > 0.5:
            out.append(name)
    return out


def _detect_circles(grey: npt.NDArray[np.uint8], board: Board, sharp: _Sharpness, centres: Centres,
                    **kw: Any) -> Detection:
    import cv2

    asym = board.type == "asymmetric-circles"
    flags = cv2.CALIB_CB_ASYMMETRIC_GRID if asym else cv2.CALIB_CB_SYMMETRIC_GRID
    ok, found = cv2.findCirclesGrid(grey, (board.cols, board.rows), flags=flags)
    if not ok and not asym and board.cols != board.rows:
        ok, found = cv2.findCirclesGrid(grey, (board.rows, board.cols), flags=flags)
        per_row, n_rows = board.rows, board.cols
    else:
        per_row, n_rows = board.cols, board.rows
    if not ok:
        blobs = len(cv2.SimpleBlobDetector.create().detect(grey))
        return _not_found(board, sharp, f"no {board.cols} x {board.rows} {board.type} grid found ({blobs} dark dots "
                          f"seen, the board has {board.n_points}); the whole grid must be in view, lit evenly, with "
                          "dark dots on a light background", **kw)
    pts = found.reshape(-1, 2).astype(np.float64)
    if not asym:
        pts = _order_grid(pts, per_row, n_rows, board.cols, board.rows)
    beyond = _grid_continues(grey, board, pts)
    if beyond:
        return _empty("wrong board", f"found a {board.type} grid that goes on beyond {board.cols} x {board.rows} "
                      f"(more dots past its {' and '.join(beyond)}); count the printed grid's dots and fix cols and "
                      "rows in board.json", edge_width_px=sharp.whole, **kw)
    if centres == "centroid":
        # Neighbours in a row of an asymmetric grid are 2 squares apart, the nearest ones sqrt(2).
        pts = _dot_centroids(grey, pts, _spacing_px(pts, board.cols) * (math.sqrt(0.5) if asym else 1.0))
    return _finish(grey, board, pts, np.arange(board.n_points), f"{board.type} ({centres} centres)", sharp, **kw)


def detect(image: npt.ArrayLike, board: Board, *, name: str = "", centres: Centres | None = None) -> Detection:
    """Find `board` in `image`.

    Args:
        image: (H, W) grey or (H, W, 3) BGR image, uint8 (uint16 is scaled).
        board: the board to look for.
        name: the image's name, kept in the Detection.
        centres: circle grids: "blob" (cv2.findCirclesGrid's blob centres, the default for circles) or
            "centroid" (the book's threshold and centroid, the default for dots).

    Returns:
        The Detection (see the module docstring for the statuses); never raises for an image without
        the board.

    Raises:
        DetectionError: `image` is not an image.
    """
    grey = as_grey(image)
    kw: dict[str, Any] = {"name": name, "image_size_px": (grey.shape[1], grey.shape[0])}
    sharp = _Sharpness(grey)
    if board.type == "chessboard":
        return _detect_chessboard(grey, board, sharp, **kw)
    if board.type == "charuco":
        return _detect_charuco(grey, board, sharp, **kw)
    if board.type == "marker":
        return _detect_marker(grey, board, sharp, **kw)
    method: Centres = centres or ("centroid" if board.type == "dots" else "blob")
    return _detect_circles(grey, board, sharp, method, **kw)


def _read_images(source: Path) -> list[tuple[str, bytes]]:
    if source.is_dir():
        files = sorted(p for p in source.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
        return [(p.name, p.read_bytes()) for p in files]
    if source.is_file() and zipfile.is_zipfile(source):
        with zipfile.ZipFile(source) as z:
            names = sorted(n for n in z.namelist() if not n.endswith("/") and Path(n).suffix.lower() in IMAGE_SUFFIXES
                           and not Path(n).name.startswith("."))
            return [(n, z.read(n)) for n in names]
    raise DetectionError(f"{source} is neither a folder nor a zip file of images; give the folder (or a .zip) that "
                         "holds the calibration images")


def detect_folder(source: str | os.PathLike[str], board: Board, *, centres: Centres | None = None,
                  progress: Callable[[int, int], None] | None = None) -> tuple[Detection, ...]:
    """Detect `board` in every image of a folder or zip file (PNG, JPEG, BMP, TIFF, PGM), in name order.

    Args:
        source: the folder or .zip file.
        board: the board to look for.
        centres: circle grids' centre estimate (see :func:`detect`).
        progress: called as progress(done, total) after each image is detected.

    Returns:
        One Detection per image, named by file name (the path inside the zip).

    Raises:
        DetectionError: no images, an image that cannot be decoded, or images of different sizes (one
            camera at one resolution per calibration).
    """
    import cv2

    src = Path(source)
    items = _read_images(src)
    if not items:
        raise DetectionError(f"{src} holds no images ({', '.join(IMAGE_SUFFIXES)}); add the calibration images")
    images = []
    for name, data in items:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise DetectionError(f"{name} cannot be read as an image (damaged or not really "
                                 f"{Path(name).suffix.lstrip('.').upper()}); remove or replace it")
        images.append((name, img))
    sizes: dict[tuple[int, int], list[str]] = {}
    for name, img in images:
        sizes.setdefault((img.shape[1], img.shape[0]), []).append(name)
    if len(sizes) > 1:
        parts = [f"{len(v)} of {w} x {h} px ({', '.join(v[:3])}{' ...' if len(v) > 3 else ''})"
                 for (w, h), v in sorted(sizes.items(), key=lambda kv: -len(kv[1]))]
        raise DetectionError(f"the images have different sizes: {'; '.join(parts)}; a calibration needs one camera at "
                             "one resolution: put each size in its own folder")
    found: list[Detection] = []
    for name, img in images:
        found.append(detect(img, board, name=name, centres=centres))
        if progress is not None:
            progress(len(found), len(images))
    log.info("detected %s in %d images: %d usable", board.describe(), len(found), sum(d.usable for d in found))
    return tuple(found)


def calibration_views(detections: Sequence[Detection]) -> tuple[list[Array], list[Array], list[str]]:
    """The usable detections as calibrate()'s inputs: object points (M_i, 3), image points (M_i, 2), names."""
    used = [d for d in detections if d.usable]
    return [d.object_points for d in used], [d.image_points for d in used], [d.name for d in used]
