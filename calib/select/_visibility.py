"""Camera visibility filters for candidate configurations (book sections 4.I and 13.II: the board must be
seen well for a pose to be measured).

Cameras follow OpenCV: +z forward, +x right, +y down in the image; pixels (u, v) with the origin at the
top-left corner. A target (calibration board, or a marker on the robot) is a rectangle in the x-y plane
of its own frame, from (0, 0) to (width, height) as OpenCV's board object points are, with +z pointing
away from a viewer that faces it (OpenCV's board convention): a board seen squarely has obliquity 0,
the angle between its +z axis and the line of sight from the camera to its centre. A target of size
(0, 0) is a point (a marker), checked for being in view only.

- Hand camera: the camera rides on the tool (T_tool_camera); a board is fixed in the world
  (T_world_board). A configuration is kept when the whole board is in the image, at least margin_px from
  its edges, in front of the camera, within the distance range and not more oblique than allowed.
- Fixed camera: the camera is fixed in the world (T_world_camera) and watches a target on the tool
  (T_tool_target); the same checks apply.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from calib.select._measures import SelectionError

Array = npt.NDArray[np.float64]


def check_transform(T: npt.ArrayLike, what: str) -> Array:
    """A 4x4 rigid transform, or a SelectionError naming `what` and the problem."""
    try:
        M = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError):
        raise SelectionError(f"{what}: expected a 4x4 matrix of numbers") from None
    if M.shape != (4, 4) or not np.all(np.isfinite(M)):
        raise SelectionError(f"{what}: expected a finite 4x4 matrix, got shape {M.shape}")
    R = M[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) <= 0 or np.abs(M[3] - [0, 0, 0, 1]).max() > 1e-9:
        raise SelectionError(f"{what}: not a rigid transform (its rotation must be orthonormal with determinant +1 "
                             "and its last row 0 0 0 1)")
    return M


@dataclass(frozen=True)
class PinholeCamera:
    """A distortion-free pinhole camera (enough to decide what is in view).

    Attributes:
        K: (3, 3) intrinsic matrix, pixels.
        width_px: image width.
        height_px: image height.
    """

    K: Array
    width_px: int
    height_px: int

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise SelectionError("camera K must be a 3x3 matrix with positive focal lengths fx = K[0][0], fy = K[1][1]")
        if self.width_px <= 0 or self.height_px <= 0:
            raise SelectionError(f"camera image size must be positive, got {self.width_px} x {self.height_px}")
        object.__setattr__(self, "K", K)

    @classmethod
    def from_fov(cls, fov_deg: tuple[float, float], width_px: int, height_px: int) -> PinholeCamera:
        """A camera with the given horizontal and vertical field of view (degrees), centred principal point."""
        h, v = (float(a) for a in fov_deg)
        if not (0 < h < 180 and 0 < v < 180):
            raise SelectionError(f"field of view must lie between 0 and 180 degrees, got {fov_deg}")
        fx = width_px / 2 / np.tan(np.radians(h) / 2)
        fy = height_px / 2 / np.tan(np.radians(v) / 2)
        return cls(np.array([[fx, 0, width_px / 2], [0, fy, height_px / 2], [0, 0, 1.0]]), width_px, height_px)


@dataclass(frozen=True)
class ViewLimits:
    """What counts as seeing a target well.

    Attributes:
        margin_px: the target's corners must stay this far inside the image.
        max_obliquity_rad: the largest angle between the target's +z and the line of sight (None: any).
        distance_m: (near, far) range of the target centre's depth in the camera (None: any in front).
    """

    margin_px: float = 0.0
    max_obliquity_rad: float | None = np.radians(60.0)
    distance_m: tuple[float, float] | None = None


@dataclass(frozen=True)
class HandCamera:
    """A camera on the robot's hand looking at a board fixed in the world.

    Attributes:
        T_tool_camera: (4, 4) the camera in the measured (tool) frame.
        camera: its intrinsics.
        T_world_board: (4, 4) the board in the world frame.
        board_size_m: (width, height) of the board's rectangle (its object points' extent).
        limits: margin, obliquity and distance limits.
    """

    T_tool_camera: Array
    camera: PinholeCamera
    T_world_board: Array
    board_size_m: tuple[float, float]
    limits: ViewLimits = ViewLimits()


@dataclass(frozen=True)
class FixedCamera:
    """A camera fixed in the world watching a target carried by the robot.

    Attributes:
        T_world_camera: (4, 4) the camera in the world frame.
        camera: its intrinsics.
        T_tool_target: (4, 4) the target in the measured (tool) frame.
        target_size_m: (width, height) of the target's rectangle; (0, 0) for a point marker.
        limits: margin, obliquity and distance limits (obliquity is not checked for a point).
    """

    T_world_camera: Array
    camera: PinholeCamera
    T_tool_target: Array
    target_size_m: tuple[float, float] = (0.0, 0.0)
    limits: ViewLimits = ViewLimits(max_obliquity_rad=None)


def target_corners(size_m: tuple[float, float]) -> Array:
    """(k, 3) the target's corners in its own frame (one point for a (0, 0) target)."""
    w, h = (float(v) for v in size_m)
    if w < 0 or h < 0:
        raise SelectionError(f"target size must be non-negative, got {size_m}")
    if w == 0 and h == 0:
        return np.zeros((1, 3))
    return np.array([[0, 0, 0], [w, 0, 0], [w, h, 0], [0, h, 0]], dtype=np.float64)


def visibility(Ts_world_camera: npt.ArrayLike, Ts_world_target: npt.ArrayLike, size_m: tuple[float, float],
               camera: PinholeCamera, limits: ViewLimits) -> dict[str, npt.NDArray[np.bool_]]:
    """Why each of N views fails: masks (N,) "behind the camera", "outside the image", "too oblique",
    "out of the distance range", and "visible" (none of them).

    Args:
        Ts_world_camera: (N, 4, 4) camera poses in the world.
        Ts_world_target: (N, 4, 4) target poses in the world.
        size_m: the target's (width, height).
        camera: the intrinsics.
        limits: the view limits.
    """
    Tc = np.asarray(Ts_world_camera, dtype=np.float64)
    Tt = np.asarray(Ts_world_target, dtype=np.float64)
    corners = target_corners(size_m)
    centre = corners.mean(axis=0)
    # Target points in the camera frame: R_c^T (R_t x + p_t - p_c).
    pts_w = np.einsum("nij,kj->nki", Tt[:, :3, :3], corners) + Tt[:, None, :3, 3]
    pts_c = np.einsum("nji,nkj->nki", Tc[:, :3, :3], pts_w - Tc[:, None, :3, 3])
    z = pts_c[..., 2]
    behind = np.any(z <= 1e-9, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        uvw = pts_c @ camera.K.T
        u = uvw[..., 0] / uvw[..., 2]
        v = uvw[..., 1] / uvw[..., 2]
    m = limits.margin_px
    inside = (u >= m) & (u <= camera.width_px - m) & (v >= m) & (v <= camera.height_px - m)
    outside = ~behind & ~np.all(inside, axis=1)
    centre_w = np.einsum("nij,j->ni", Tt[:, :3, :3], centre) + Tt[:, :3, 3]
    sight = centre_w - Tc[:, :3, 3]
    dist = np.linalg.norm(sight, axis=1)
    oblique = np.zeros(len(Tc), dtype=bool)
    if limits.max_obliquity_rad is not None and corners.shape[0] > 1:
        cos_angle = np.einsum("ni,ni->n", Tt[:, :3, 2], sight) / np.where(dist > 0, dist, 1.0)
        oblique = ~behind & (cos_angle < np.cos(limits.max_obliquity_rad))
    far = np.zeros(len(Tc), dtype=bool)
    if limits.distance_m is not None:
        near_m, far_m = limits.distance_m
        depth = np.einsum("ni,ni->n", Tc[:, :3, 2], sight)
        far = ~behind & ((depth < near_m) | (depth > far_m))
    return {"behind the camera": behind, "outside the image": outside, "too oblique": oblique,
            "out of the distance range": far, "visible": ~(behind | outside | oblique | far)}


def hand_camera_visibility(check: HandCamera, Ts_world_tool: npt.ArrayLike) -> dict[str, npt.NDArray[np.bool_]]:
    """`visibility` of the fixed board from the hand camera at tool poses (N, 4, 4)."""
    Tw = np.asarray(Ts_world_tool, dtype=np.float64)
    cams = Tw @ check.T_tool_camera
    boards = np.broadcast_to(check.T_world_board, cams.shape)
    return visibility(cams, boards, check.board_size_m, check.camera, check.limits)


def fixed_camera_visibility(check: FixedCamera, Ts_world_tool: npt.ArrayLike) -> dict[str, npt.NDArray[np.bool_]]:
    """`visibility` of the robot's target from the fixed camera at tool poses (N, 4, 4)."""
    Tw = np.asarray(Ts_world_tool, dtype=np.float64)
    targets = Tw @ check.T_tool_target
    cams = np.broadcast_to(check.T_world_camera, targets.shape)
    return visibility(cams, targets, check.target_size_m, check.camera, check.limits)
