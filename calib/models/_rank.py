"""Numerical identifiability of a model's parameters: finite-difference pose Jacobians and rank tests.

The rule-based redundant sets of the conventions are checked against these (book line 6232: "always
check the numerical rank"), and models without a rule (the URDF joint-origin model, unusual chains)
take their independent set from `greedy_independent`.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.models._base import Array, KinematicModel


def random_configurations(model: KinematicModel, n: int, rng: np.random.Generator) -> Array:
    """(n, n_joints) joint readings uniform within the joint limits."""
    lim = model.joint_limits
    return rng.uniform(lim[:, 0], lim[:, 1], size=(n, model.n_joints))


def pose_jacobian_fd(model: KinematicModel, params: npt.ArrayLike, qs: npt.ArrayLike, *,
                     step: float = 1e-6, position_only: bool = False) -> Array:
    """Central-difference Jacobian of the world-frame pose error [d; delta] with respect to the parameters.

    Returns:
        (n_configs * 6, n_params) (or n_configs * 3 with `position_only`), rows grouped per configuration.
    """
    p0 = np.asarray(params, dtype=np.float64)
    qs = np.atleast_2d(np.asarray(qs, dtype=np.float64))
    T0 = model.fk(p0, qs)
    cols = []
    for k in range(p0.size):
        dp = np.zeros_like(p0)
        dp[k] = step
        e = (se3.pose_error(model.fk(p0 + dp, qs), T0) - se3.pose_error(model.fk(p0 - dp, qs), T0)) / (2 * step)
        cols.append((e[:, :3] if position_only else e).reshape(-1))
    return np.column_stack(cols)


def numerical_rank(J: npt.ArrayLike, *, rtol: float = 1e-8) -> int:
    """Rank of J after scaling its columns to unit norm, counting singular values above rtol * the largest."""
    J = np.asarray(J, dtype=np.float64)
    norms = np.linalg.norm(J, axis=0)
    live = norms > 1e-12 * max(float(norms.max(initial=0.0)), 1e-300)  # round-off columns are zero columns
    Js = J[:, live] / norms[live]
    if Js.size == 0:
        return 0
    s = np.linalg.svd(Js, compute_uv=False)
    return int(np.sum(s > rtol * s[0]))


def greedy_independent(J: npt.ArrayLike, order: npt.ArrayLike, *, rtol: float = 1e-8) -> npt.NDArray[np.bool_]:
    """Columns of J, taken in `order`, that each raise the rank: a maximal independent set.

    Args:
        J: (rows, n_params) Jacobian.
        order: the column indices by preference, most wanted first.
    Returns:
        (n_params,) boolean mask of the kept columns.
    """
    J = np.asarray(J, dtype=np.float64)
    norms = np.linalg.norm(J, axis=0)
    norms = np.where(norms > 1e-12 * max(float(norms.max(initial=0.0)), 1e-300), norms, 0.0)
    scale = np.where(norms > 0, norms, 1.0)
    Js = J / scale
    # The largest singular value from the small Gram matrix: an SVD of the tall J is far slower.
    smax = float(np.sqrt(max(np.linalg.eigvalsh(Js.T @ Js)[-1], 0.0))) if Js.size else 0.0
    keep = np.zeros(J.shape[1], dtype=bool)
    basis = np.empty((J.shape[0], J.shape[1]))
    n_basis = 0
    for k in np.asarray(order, dtype=int):
        if norms[k] == 0:
            continue
        v = Js[:, k]
        B = basis[:, :n_basis]
        # Residual of v after projecting out the kept columns (orthonormal basis, re-orthogonalised twice).
        r = v - B @ (B.T @ v)
        r = r - B @ (B.T @ r)
        if np.linalg.norm(r) > rtol * max(smax, 1.0) * 1e2:
            keep[k] = True
            basis[:, n_basis] = r / np.linalg.norm(r)
            n_basis += 1
    return keep
