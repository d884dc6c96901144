"""Book chapter 4 section IV: the camera-to-flange relationship from the camera's own measurements of joint
rotations (notes ch03-04 4.7).

- `circle_point_analysis`: rotate joint n alone; a point fixed in the world moves on a circle in the camera
  frame whose axis is joint n's. Extended CPA takes r points seen in k views each: concentric circles in
  parallel planes. The plane normal is the smallest eigenvector of the pooled scatter of the per-trajectory
  centred points (the notes' bias fix: one plane fitted through points at different axial positions is
  biased), the centre the least-squares solution of the consecutive-difference equations (4.4.13), which
  leave out each circle's radius.
- `axis_from_two_views`: the monocular method (section IV.B): the camera's pose of the board at Position One
  and Position Two (joint n turned by dq) gives the relative camera motion, a rotation about joint n's axis;
  its screw axis is that axis in the camera frame.
- `tool_frame_from_axes`: the tool frame from axes n and n-1 (section IV.A): z along axis n, y along the
  common normal z_{n-1} x z_n (normalised: the book omits it), origin at the common normal's foot on axis n.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.handeye._axxb import lstsq
from calib.handeye._data import HandEyeError

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class JointAxis:
    """A joint axis in the camera frame.

    Attributes:
        direction: (3,) unit direction (the joint's positive sense when the rotation sense was given).
        point: (3,) a point on the axis (for CPA: the centre of the first trajectory's circle), m.
        radii: (r,) circle radii, m (empty for the two-view method).
        plane_rms_m, circle_rms_m: the fit's residuals (0 for the two-view method).
    """

    direction: Array
    point: Array
    radii: Array
    plane_rms_m: float
    circle_rms_m: float

    def distance_to(self, p: npt.ArrayLike) -> float:
        """Distance (m) of the point p (3,) from the axis line."""
        d = np.asarray(p, dtype=np.float64) - self.point
        return float(np.linalg.norm(d - (d @ self.direction) * self.direction))


def _basis(n: Array) -> Array:
    """(3, 3) an orthonormal basis whose third column is n."""
    a = np.eye(3)[int(np.argmin(np.abs(n)))]
    x = np.cross(a, n)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(n, x), n], axis=1)


def circle_point_analysis(trajectories: list[npt.ArrayLike], dq_sign: float | None = None) -> JointAxis:
    """Joint n's axis in the camera frame from fixed points seen while joint n alone turns (extended CPA).

    Args:
        trajectories: r arrays (k_j, 3), each one world point's positions in the camera frame as the joint
            turns (k_j >= 3, in the order of the motion), m.
        dq_sign: the sign of the joint's motion between consecutive views (+1 or -1) to orient the axis along
            the joint's positive sense; None leaves the sign arbitrary.

    Raises:
        HandEyeError: fewer than 3 points on a trajectory, or trajectories that do not span a plane.
    """
    P = [np.asarray(t, dtype=np.float64) for t in trajectories]
    if not P or any(t.ndim != 2 or t.shape[1] != 3 or len(t) < 3 for t in P):
        raise HandEyeError("circle point analysis needs each point's trajectory as (k, 3) positions, k >= 3")
    centred = np.concatenate([t - t.mean(axis=0) for t in P])
    lam, vec = np.linalg.eigh(centred.T @ centred)
    if lam[1] < 1e-12 * max(lam[2], 1e-300):
        raise HandEyeError("the trajectories lie on a line, not on circles: turn the joint further")
    n = vec[:, 0]
    R = _basis(n)
    local = [t @ R for t in P]  # columns: in-plane x, y, and the axial coordinate
    rows, rhs = [], []
    for t in local:
        w = t[:, 0] ** 2 + t[:, 1] ** 2
        rows.append(2.0 * np.diff(t[:, :2], axis=0))
        rhs.append(np.diff(w))
    c = lstsq(np.concatenate(rows), np.concatenate(rhs))
    radii = np.array([np.sqrt(np.mean(np.sum((t[:, :2] - c) ** 2, axis=1))) for t in local])
    circle = np.concatenate([np.linalg.norm(t[:, :2] - c, axis=1) - r for t, r in zip(local, radii, strict=True)])
    plane = np.concatenate([t[:, 2] - t[:, 2].mean() for t in local])
    point = R @ np.array([c[0], c[1], local[0][:, 2].mean()])
    if dq_sign is not None:
        # The world point moves the opposite way in the camera frame: (p_{j+1} - p0) x (p_j - p0) . n has the
        # sign of dq for the joint's positive axis.
        t = P[0]
        s = np.sum(np.cross(t[1:] - point, t[:-1] - point) @ n)
        if np.sign(s) != np.sign(dq_sign):
            n = -n
    return JointAxis(n, point, radii, float(np.sqrt(np.mean(plane ** 2))), float(np.sqrt(np.mean(circle ** 2))))


def axis_from_two_views(T_camera1_board: npt.ArrayLike, T_camera2_board: npt.ArrayLike,
                        dq_rad: float | None = None) -> JointAxis:
    """Joint n's axis in the camera frame at Position One from the board's pose seen from Position One and from
    Position Two (joint n turned by dq_rad; its sign orients the axis; None leaves it arbitrary).

    Raises:
        HandEyeError: the views differ by too small a rotation to define an axis.
    """
    T1, T2 = np.asarray(T_camera1_board, dtype=np.float64), np.asarray(T_camera2_board, dtype=np.float64)
    T_c1_c2 = T1 @ se3.inverse(T2)
    v = se3.rotation_log(T_c1_c2[:3, :3])
    angle = float(np.linalg.norm(v))
    if angle < np.deg2rad(5.0):
        raise HandEyeError(f"the two views differ by {np.rad2deg(angle):.2f} deg only: turn joint n by tens of "
                           "degrees (the book uses 180) between them")
    n = v / angle
    if dq_rad is not None and np.sign(dq_rad) < 0:
        n = -n
    # Screw axis of T_c1_c2 = (R, t): points p with (I - R) p = t - (t.n) n, the minimum-norm one.
    R, t = T_c1_c2[:3, :3], T_c1_c2[:3, 3]
    p = lstsq(np.eye(3) - R, t - (t @ n) * n)
    return JointAxis(n, p, np.zeros(0), 0.0, 0.0)


def tool_frame_from_axes(axis_n: JointAxis, axis_n1: JointAxis) -> Array:
    """T_camera_tool (4, 4): z along axis n, y = z_{n-1} x z_n normalised, x = y x z, origin at the foot of the
    common normal on axis n (book section IV.A).

    Raises:
        HandEyeError: the two axes are (nearly) parallel.
    """
    z, zn1 = axis_n.direction, axis_n1.direction
    y = np.cross(zn1, z)
    if np.linalg.norm(y) < 1e-6:
        raise HandEyeError("joint axes n and n-1 are parallel: their common normal, the tool's y axis, is not "
                           "defined")
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    c = z @ zn1
    o = axis_n.point + ((axis_n.point - axis_n1.point) @ (z - c * zn1) / (c ** 2 - 1.0)) * z
    return se3.make_transform(np.stack([x, y, z], axis=1), o)
