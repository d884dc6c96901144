"""Model-based pose redefinition (book section 11.III, eqs. 11.3.1-11.3.5; Veitschegger & Wu 1988).

A controller that knows only its nominal model C reaches C(q) = T' for a commanded pose T'; the
calibrated robot then lands at A(q) = T' E with E = C(q)^-1 A(q), the error in the tool frame (eq.
11.3.1, T = T0 (I + dT)). Commanding the redefined pose T' = T0 E^-1 instead puts the robot on the desired
T0 to first order. Iterated, each step corrects the command by the error that remains, E_k = T0^-1 A(q_k)
(the first step, from T' = T0, is the book's): T'_{k+1} = T'_k E_k^-1, whose fixed point A(q) = T0 is
exact for either form below, and which converges quickly (notes, [verified]: 4.44 mm -> 0.080 / 0.0007 /
0.0000 mm).

The redefinition is multiplicative, so T' is always a rigid transform: `form="exact"` uses E^-1 itself,
`form="first-order"` the book's reversed small-angle product Trans(-d) Rot(x,-dx) Rot(y,-dy) Rot(z,-dz)
(eq. 11.3.5), with d and (dx, dy, dz) read off E = I + dT to first order.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import numpy.typing as npt

from calib import se3

Array = npt.NDArray[np.float64]
RedefinitionForm = Literal["exact", "first-order"]


def redefined_pose(T_command: npt.ArrayLike, E: npt.ArrayLike, *, form: RedefinitionForm = "exact") -> Array:
    """T' = T_command E^-1 (eq. 11.3.5 in its exact multiplicative form, or the book's first-order product).

    Args:
        T_command: (*batch, 4, 4) the pose commanded so far (the desired T0 at the first step).
        E: (*batch, 4, 4) the tool-frame error T0^-1 A(q) of the pose the robot reaches from it.
        form: "exact" or "first-order".

    Returns:
        (*batch, 4, 4) the redefined pose, a rigid transform.
    """
    T0 = np.asarray(T_command, dtype=np.float64)
    E = np.asarray(E, dtype=np.float64)
    if form == "exact":
        return T0 @ se3.inverse(E)
    d = E[..., :3, 3]
    R = E[..., :3, :3]
    delta = 0.5 * np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]],
                           axis=-1)
    correction = se3.translation(-d) @ se3.rot_x(-delta[..., 0]) @ se3.rot_y(-delta[..., 1]) @ se3.rot_z(-delta[..., 2])
    return T0 @ correction
