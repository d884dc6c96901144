"""Where the 3-D view's camera goes: a view that frames the robot and its poses (pure numpy, no viser).

The robot is the subject. :func:`frame_cell` centres the view on the robot's drawn extent over the
measured configurations and the poses that lie in the robot's reach; poses far outside it (a wrong
row, a failed placement) and the cell's cameras and board only widen the view, and by at most
`widen_limit` times, so that an outlier or a camera across the room never shrinks the robot to a dot.

The camera looks from the front right, above (a fixed direction in the world frame, z up), with a
vertical field of view `fov_rad`; every framed point stays inside the view less a `margin` at each
edge, where viser shows its notices and the orientation gizmo. Units: metres, radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]

#: From the look-at point towards the camera, in the world frame: in front, to the right, above.
VIEW_DIRECTION = np.array([1.0, -0.8, 0.55]) / np.linalg.norm([1.0, -0.8, 0.55])
UP = np.array([0.0, 0.0, 1.0])
FOV_RAD = math.radians(50.0)
#: A pose farther than this many robot radii from the robot's centre is not in its reach (an outlier).
REACH_FACTOR = 1.5
#: How far the zoom buttons dolly: the distance to the look-at point is divided or multiplied by this.
ZOOM_STEP = 1.5


@dataclass(frozen=True)
class View:
    """A camera placement for viser.

    Attributes:
        position: (3,) camera position in the world frame, m.
        look_at: (3,) the point it looks at (and orbits about), m.
        up: (3,) the world's up direction.
        fov_rad: vertical field of view.
        near_m: near clipping distance.
        extent_m: the largest side of the framed subject's bounding box (a length scale for zoom limits).
    """

    position: Array
    look_at: Array
    up: Array
    fov_rad: float
    near_m: float
    extent_m: float

    @property
    def distance_m(self) -> float:
        return float(np.linalg.norm(self.position - self.look_at))


def frame_points(subject: npt.ArrayLike, *, widen: npt.ArrayLike | None = None, aspect: float = 1.15,
                 fov_rad: float = FOV_RAD, margin: float = 0.15, widen_limit: float = 2.0,
                 direction: npt.ArrayLike = VIEW_DIRECTION) -> View:
    """A view centred on `subject` that shows all of it, widened for `widen` by at most `widen_limit`.

    Args:
        subject: (N, 3) points that must be in view, world frame (non-finite rows are ignored).
        widen: (M, 3) points to show too when that costs at most `widen_limit` times the distance.
        aspect: canvas width / height.
        fov_rad: vertical field of view.
        margin: fraction of the half-width and half-height kept free at the edges.
        widen_limit: the most the distance may grow for `widen` (>= 1).
        direction: from the look-at point towards the camera.

    Raises:
        ValueError: `subject` has no finite point.
    """
    pts = _finite(subject)
    if not len(pts):
        raise ValueError("nothing to frame: the subject has no finite point")
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    center = 0.5 * (lo + hi)
    extent = max(float(np.max(hi - lo)), 1e-3)
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    distance = _fit_distance(pts - center, d, aspect=aspect, fov_rad=fov_rad, margin=margin)
    extra = _finite(widen) if widen is not None else np.zeros((0, 3))
    if len(extra):
        wide = _fit_distance(extra - center, d, aspect=aspect, fov_rad=fov_rad, margin=margin)
        distance = max(distance, min(wide, widen_limit * distance))
    distance = max(distance, 0.5 * extent, 0.05)
    return View(position=center + distance * d, look_at=center, up=UP.copy(), fov_rad=fov_rad,
                near_m=0.01 * min(extent, distance), extent_m=extent)


def frame_cell(robot: npt.ArrayLike, poses: npt.ArrayLike, *, extras: npt.ArrayLike | None = None,
               aspect: float = 1.15, fov_rad: float = FOV_RAD) -> View:
    """The default view of a cell: the robot and the poses in its reach; outliers and extras widen it.

    Args:
        robot: (N, 3) the robot's drawn extent (links over the measured configurations), world frame.
        poses: (M, 3) pose positions (measured and predicted), world frame.
        extras: (K, 3) cameras, board and the like, shown when the robot stays large enough.
        aspect: canvas width / height.
        fov_rad: vertical field of view.
    """
    robot_pts = _finite(robot)
    pose_pts = _finite(poses)
    inside = in_reach(pose_pts, robot_pts)
    widen = [pose_pts[~inside]]
    if extras is not None:
        widen.append(_finite(extras))
    return frame_points(np.vstack([robot_pts, pose_pts[inside]]), widen=np.vstack(widen), aspect=aspect,
                        fov_rad=fov_rad)


def in_reach(points: npt.ArrayLike, robot: npt.ArrayLike, *, factor: float = REACH_FACTOR) -> npt.NDArray[np.bool_]:
    """(M,) True for the points within `factor` robot radii (half its bounding-box diagonal) of its centre."""
    pts, rob = np.asarray(points, dtype=float).reshape(-1, 3), _finite(robot)
    lo, hi = rob.min(axis=0), rob.max(axis=0)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-3)
    return np.linalg.norm(pts - 0.5 * (lo + hi), axis=1) <= factor * radius


def zoomed(position: npt.ArrayLike, look_at: npt.ArrayLike, factor: float) -> Array:
    """The camera position `factor` times as far from `look_at` on the same line (factor < 1 zooms in)."""
    p, c = np.asarray(position, dtype=float), np.asarray(look_at, dtype=float)
    return c + factor * (p - c)


def projected_fraction(view: View, points: npt.ArrayLike, *, aspect: float = 1.15) -> tuple[float, float]:
    """How much of the canvas `points` span in `view`: (width fraction, height fraction) of their projected
    bounding box (1.0 = edge to edge), for points in front of the camera."""
    pts = _finite(points)
    back = view.look_at - view.position
    forward = back / np.linalg.norm(back)
    right = np.cross(forward, view.up)
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    rel = pts - view.position
    depth = rel @ forward
    front = depth > 1e-9
    tan_v = math.tan(view.fov_rad / 2)
    x = (rel[front] @ right) / depth[front] / (tan_v * aspect)
    y = (rel[front] @ up) / depth[front] / tan_v
    if not len(x):
        return 0.0, 0.0
    return float(x.max() - x.min()) / 2, float(y.max() - y.min()) / 2


def _fit_distance(rel: Array, d: Array, *, aspect: float, fov_rad: float, margin: float) -> float:
    """The least distance along `d` from which every point `rel` (relative to the look-at point) is in view.

    A point at depth `distance - rel.d` is in view when |rel.right| <= depth tan_h and |rel.up| <= depth tan_v.
    """
    right = np.cross(-d, UP)
    right /= np.linalg.norm(right)
    up = np.cross(right, -d)
    tan_v = (1 - margin) * math.tan(fov_rad / 2)
    tan_h = aspect * tan_v
    return float(np.max(rel @ d + np.maximum(np.abs(rel @ right) / tan_h, np.abs(rel @ up) / tan_v)))


def _finite(points: npt.ArrayLike | None) -> Array:
    if points is None:
        return np.zeros((0, 3))
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    return pts[np.all(np.isfinite(pts), axis=1)]
