"""Joint commands that put a model's tool on target poses: the gradient methods of book section 11.IV
iterated to convergence, for many targets at once.

The book takes one step from the nominal joints with the nominal Jacobian (eq. 11.4.25); iterating the
same step at the corrected joints (notes ch. 11, "Large parameter errors"; Modern practice in 4.3)
removes the linearisation residual, so every method here converges to the exact inverse kinematics of
the model it is given. What differs is how each behaves where that is hard:

- "newton": dq = -J^+ y (eq. 11.4.14, the pseudo-inverse for redundant arms); it refuses at a singular
  configuration and knows nothing of joint limits (a solution beyond them is reported).
- "dls": damped least squares (eq. 11.4.16) with gamma_k of eq. 11.4.27, its penalty delta_k growing near
  a joint limit, steps clipped to the limits, and Levenberg-Marquardt damping added only when a step
  fails to reduce the weighted error (so near a singular configuration the steps stay bounded).
- "lqr": the same minimiser through the book's Riccati recursion (eqs. 11.4.17-11.4.24).

Each target ends with a status: "ok", "unreachable" (the error stays larger than a calibration can
correct), "joint-limit" (the solution needs a joint beyond its travel) or "singular" (the solution is
at a singular configuration, or Newton-Raphson met one).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.compensate._gradient import (
    dls_step,
    joint_damping,
    lqr_step,
    newton_step,
    pose_weights,
    smallest_singular_value,
)
from calib.compensate._jacobian import manipulator_jacobian
from calib.errors import CalibrationError
from calib.models import KinematicModel

Array = npt.NDArray[np.float64]
GradientMethod = Literal["newton", "dls", "lqr"]
Status = Literal["ok", "unreachable", "joint-limit", "singular"]
STATUSES: tuple[Status, ...] = ("ok", "unreachable", "joint-limit", "singular")
#: What each status means and what to do, for the CLI and the workbench.
STATUS_TEXT: dict[str, str] = {
    "ok": "reached",
    "unreachable": "out of reach: the pose error stays larger than a calibration corrects; move the target into "
                   "the workspace or check its frame and units",
    "joint-limit": "the corrected joints would leave their travel; move the target away from the limit or use "
                   "another arm configuration (other seed joints)",
    "singular": "at a singular configuration, where small errors need large joint moves; move the target away "
                "from the singularity (for example an outstretched arm or aligned wrist axes)",
}


@dataclass(frozen=True)
class SolverOptions:
    """How the gradient methods weigh, damp and stop.

    Attributes:
        k_p: position priority of eq. 11.4.26 (the weight is k_p / reach^2).
        k_o: orientation priority of eq. 11.4.26 (0 for a position-only task).
        gamma: overall joint damping of eq. 11.4.27 (dls, lqr).
        limit_margin: the fraction of a joint's travel from a limit inside which its penalty delta_k grows
            as (margin / distance)^2.
        singular_sigma: the smallest weighted singular value (a fraction of the reach per rad) below which a
            configuration counts as singular.
        max_iterations: iterations per target.
        tol_m, tol_rad: the iteration stops below these errors.
        accept_m, accept_rad: a target is reached below these errors (a tenth of a micrometre, a tenth of a
            microradian: far below any robot's accuracy).
        unreachable_m, unreachable_rad: an unreached target whose error stays above these is out of reach
            (more than a calibration corrects); below, the configuration decides between singular and
            unreachable.
    """

    k_p: float = 1.0
    k_o: float = 1.0
    gamma: float = 1e-4
    limit_margin: float = 0.02
    singular_sigma: float = 1e-3
    max_iterations: int = 200
    tol_m: float = 1e-12
    tol_rad: float = 1e-12
    accept_m: float = 1e-7
    accept_rad: float = 1e-7
    unreachable_m: float = 1e-3
    unreachable_rad: float = 1e-2

    def __post_init__(self) -> None:
        if self.k_p < 0 or self.k_o < 0 or self.k_p + self.k_o == 0:
            raise CalibrationError(f"weights k_p = {self.k_p} and k_o = {self.k_o} must be non-negative and not both 0")
        if self.gamma < 0 or self.max_iterations < 1:
            raise CalibrationError("gamma must be non-negative and max_iterations at least 1")


@dataclass(frozen=True, eq=False)
class JointSolution:
    """Joint commands for N targets.

    Attributes:
        q: (N, n) joint readings, rad or m.
        error: (N, 6) remaining pose error [d; delta] of the model at q against the target, world frame
            (orientation zero for position-only targets).
        sigma_min: (N,) the smallest weighted singular value of the Jacobian at q.
        iterations: (N,) iterations used.
        status: (N,) one of STATUSES.
    """

    q: Array
    error: Array
    sigma_min: Array
    iterations: npt.NDArray[np.int_]
    status: npt.NDArray[np.str_]

    @property
    def position_error_m(self) -> Array:
        return np.linalg.norm(self.error[:, :3], axis=1)

    @property
    def orientation_error_rad(self) -> Array:
        return np.linalg.norm(self.error[:, 3:], axis=1)


def _errors(model: KinematicModel, params: Array, q: Array, targets: Array,
            position_only: npt.NDArray[np.bool_]) -> Array:
    y = se3.pose_error(model.fk(params, q), targets)  # predicted minus desired, as y of eq. 11.4.1
    y[position_only, 3:] = 0.0
    return y


def _penalty(q: Array, limits: Array, margin: float) -> Array:
    """delta_k: 1 away from the limits, (margin / distance)^2 within `margin` of the travel from one."""
    travel = limits[:, 1] - limits[:, 0]
    distance = np.minimum(q - limits[:, 0], limits[:, 1] - q) / travel
    return np.where(distance >= margin, 1.0, (margin / np.maximum(distance, 1e-6)) ** 2)


def solve_joints(model: KinematicModel, params: npt.ArrayLike | None, Ts_target: npt.ArrayLike,
                 seeds: npt.ArrayLike, *, method: GradientMethod = "dls", position_only: npt.ArrayLike | None = None,
                 options: SolverOptions | None = None, reach_origin: npt.ArrayLike | None = None,
                 limits: bool = True) -> JointSolution:
    """Iterate a gradient method from `seeds` until the model's tool is on each target.

    Args:
        model: the kinematic model whose FK is to meet the targets (world to tool).
        params: (n_params,) its parameters, None for nominal.
        Ts_target: (N, 4, 4) T_world_tool targets.
        seeds: (N, n) start joints (the nominal solution, a taught configuration).
        method: "newton", "dls" or "lqr".
        position_only: (N,) True where only the position is prescribed.
        options: weights, damping and tolerances.
        reach_origin: (3,) the point the reach |p| of eq. 11.4.26 is measured from (default: the model's
            frame 0, its base).
        limits: keep dls and lqr inside the joint limits. A target they leave unreached with a joint at a
            limit is solved again without the limits: "joint-limit" if that reaches it, its status if not.

    Returns:
        The joints, their remaining errors and a status per target.
    """
    opt = options or SolverOptions()
    p = model.nominal if params is None else np.asarray(params, dtype=np.float64)
    targets = np.asarray(Ts_target, dtype=np.float64).reshape(-1, 4, 4)
    n_t = targets.shape[0]
    q = np.array(seeds, dtype=np.float64).reshape(n_t, model.n_joints)
    pos_only = np.zeros(n_t, bool) if position_only is None else np.asarray(position_only, bool).reshape(n_t)
    bounds = model.joint_limits
    limits_ = bounds if limits else np.array([[-np.inf, np.inf]] * model.n_joints)
    travel = bounds[:, 1] - bounds[:, 0]
    origin = model.shapes(p)[0][:3, 3] if reach_origin is None else np.asarray(reach_origin, dtype=np.float64)
    reach = np.maximum(np.linalg.norm(targets[:, :3, 3] - origin, axis=1), 0.05)
    Q = pose_weights(reach, k_p=opt.k_p, k_o=opt.k_o)
    Q[pos_only, 3:] = 0.0
    if method != "newton":
        q = np.clip(q, limits_[:, 0], limits_[:, 1])
    y = _errors(model, p, q, targets, pos_only)
    cost = np.einsum("ni,ni->n", y * Q, y)
    mu = np.zeros(n_t)
    iterations = np.zeros(n_t, dtype=int)
    refused = np.zeros(n_t, bool)  # Newton-Raphson met a singular configuration
    active = np.ones(n_t, bool)
    for _ in range(opt.max_iterations):
        done = (np.linalg.norm(y[:, :3], axis=1) < opt.tol_m) & (np.linalg.norm(y[:, 3:], axis=1) < opt.tol_rad)
        active &= ~done
        if not active.any():
            break
        k = np.flatnonzero(active)
        iterations[k] += 1
        J, _ = manipulator_jacobian(model, p, q[k])
        if method == "newton":
            sigma = smallest_singular_value(J, Q[k])
            bad = sigma < opt.singular_sigma
            refused[k[bad]] = True
            active[k[bad]] = False
            k, J = k[~bad], J[~bad]
            if not k.size:
                continue
            W = np.sqrt(Q[k])  # zero rows drop the orientation of position-only targets
            q[k] += newton_step(W[:, :, None] * J, W * y[k])
            y[k] = _errors(model, p, q[k], targets[k], pos_only[k])
            continue
        penalty = _penalty(q[k], bounds, opt.limit_margin) if limits else None
        G = joint_damping(opt.gamma, travel, penalty) + mu[k, None]
        step = dls_step(J, y[k], Q[k], G) if method == "dls" else lqr_step(J, y[k], Q[k], G)[0]
        q_new = np.clip(q[k] + step, limits_[:, 0], limits_[:, 1])
        y_new = _errors(model, p, q_new, targets[k], pos_only[k])
        cost_new = np.einsum("ni,ni->n", y_new * Q[k], y_new)
        better = cost_new < cost[k]
        acc = k[better]
        q[acc], y[acc], cost[acc] = q_new[better], y_new[better], cost_new[better]
        mu[acc] = np.where(mu[acc] > 1e-12, mu[acc] / 10.0, 0.0)
        rej = k[~better]
        mu[rej] = np.maximum(mu[rej] * 10.0, 1e-9)
        moved = np.abs(step).max(axis=1)
        # Stalled: no step reduces the error (a local minimum, a limit) or the steps have vanished.
        active[rej[mu[rej] > 1e6]] = False
        active[acc[moved[better] < 1e-15]] = False
    J, _ = manipulator_jacobian(model, p, q)
    sigma = smallest_singular_value(J, Q)
    status, retry = _status(q, y, sigma, refused, pos_only, bounds, opt)
    if limits and method != "newton" and retry.any():
        free = solve_joints(model, p, targets[retry], q[retry], method=method, position_only=pos_only[retry],
                            options=opt, reach_origin=origin, limits=False)
        status[retry] = np.where(free.status == "ok", "joint-limit", free.status)
    return JointSolution(q, y, sigma, iterations, status)


def _status(q: Array, y: Array, sigma: Array, refused: npt.NDArray[np.bool_], pos_only: npt.NDArray[np.bool_],
            limits: Array, opt: SolverOptions) -> tuple[npt.NDArray[np.str_], npt.NDArray[np.bool_]]:
    """Each target's status, and which unreached ones have a joint at a limit (to be solved without)."""
    d = np.linalg.norm(y[:, :3], axis=1)
    r = np.linalg.norm(y[:, 3:], axis=1)
    reached = (d < opt.accept_m) & (pos_only | (r < opt.accept_rad))
    eps = 1e-9 * (limits[:, 1] - limits[:, 0])
    outside = np.any((q < limits[:, 0] - eps) | (q > limits[:, 1] + eps), axis=1)
    at_limit = np.any((q <= limits[:, 0] + eps) | (q >= limits[:, 1] - eps), axis=1)
    far = (d > opt.unreachable_m) | (r > opt.unreachable_rad)
    singular = refused | (sigma < opt.singular_sigma)
    status = np.full(q.shape[0], "unreachable", dtype=object)
    status[~reached & ~far & singular] = "singular"
    status[reached] = np.where(singular[reached], "singular", "ok")
    status[outside] = "joint-limit"  # Newton-Raphson, which ignores the limits
    status[refused & ~outside] = "singular"
    return status.astype(str), ~reached & at_limit & ~outside
