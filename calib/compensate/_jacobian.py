"""The manipulator Jacobian of a kinematic model (book section 11.IV.B, eqs. 11.4.10-11.4.13).

Column i maps joint i's velocity to the tool frame's twist in the world frame, translation first
(`[d; delta]`, the order of `se3.pose_error`):

    revolute i:   J_i = [e_i x (p_tool - o_i); e_i]        prismatic i:   J_i = [e_i; 0]

with e_i the joint's axis and o_i a point on it, both in the world frame: the axis of motion M_i
expressed in the frame before it (`KinematicModel.motion_axes`), carried to the world by that frame's
pose (`KinematicModel.link_frames`). The book writes e as the z axis of frame i-1 (D-H); the motion
axes generalise it to every convention (URDF axes, flipped senses). The book's y is a tool-frame error
(eq. 11.3.1) while this J is a world-frame one (notes ch. 11, "Frame consistency"): the solvers pair it
with the world-frame error of `se3.pose_error`.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from calib.models import KinematicModel

Array = npt.NDArray[np.float64]


def manipulator_jacobian(model: KinematicModel, params: npt.ArrayLike | None,
                         qs: npt.ArrayLike) -> tuple[Array, Array]:
    """The world-frame manipulator Jacobian and the tool poses.

    Args:
        model: the kinematic model.
        params: (n_params,) its parameters (None: the model's nominal ones).
        qs: (*batch, n_joints) joint readings, rad or m.

    Returns:
        J: (*batch, 6, n_joints): rows 0-2 the tool position's derivative (m per rad or m per m), rows 3-5
            the tool rotation's (rad per joint unit), both in the world frame.
        T_world_tool: (*batch, 4, 4) the tool poses at qs.
    """
    frames = model.link_frames(params, qs)  # (*batch, n + 1, 4, 4); joint i moves in frame i - 1
    before = frames[..., :-1, :, :]
    axes = np.einsum("...kij,kj->...ki", before[..., :3, :3], model.motion_axes())
    T = frames[..., -1, :, :]
    arm = T[..., None, :3, 3] - before[..., :3, 3]
    revolute = np.array([j.kind == "revolute" for j in model.joints])
    J = np.zeros((*axes.shape[:-2], 6, model.n_joints))
    J[..., :3, :] = np.swapaxes(np.where(revolute[:, None], np.cross(axes, arm), axes), -1, -2)
    J[..., 3:, :] = np.swapaxes(np.where(revolute[:, None], axes, 0.0), -1, -2)
    return J, np.array(T)
