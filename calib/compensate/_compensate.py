"""Accuracy compensation of target poses (book chapter 11): from an identified robot and desired tool
poses to the joint commands and the redefined Cartesian targets a nominal controller needs.

One call, :func:`compensate`, takes a :class:`CompensationSetup` (the calibrated robot, the controller's
nominal view of it, configurations to start from) and :class:`Targets`, and returns per-target rows:
the joints that put the calibrated robot on each target, the redefined target for a controller that
knows only its nominal model (DESIGN.md 4a), the predicted residual error and a status. A target that
fails (out of reach, beyond a joint limit, singular) is reported with its status; the others are still
compensated.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.compensate._redefine import RedefinitionForm, redefined_pose
from calib.compensate._solve import STATUSES, JointSolution, SolverOptions, solve_joints
from calib.errors import CalibrationError
from calib.models import KinematicModel, URDFModel, urdf_model_from_model

log = logging.getLogger(__name__)
Array = npt.NDArray[np.float64]
Method = Literal["redefine", "newton", "dls", "lqr"]
METHODS: tuple[str, ...] = ("dls", "lqr", "newton", "redefine")
#: The default: it reaches every target Newton-Raphson reaches, to the same round-off, and stays bounded
#: near singular configurations and inside the joint limits where Newton-Raphson does not.
DEFAULT_METHOD = "dls"
#: Start configurations tried per target when the targets carry no seed joints.
SEEDS_PER_TARGET = 8
#: Random configurations added to the cell's own rows as start candidates.
SEED_SAMPLES = 5000


def _with_base_tool(model: URDFModel, T_base: Array, T_tool: Array) -> URDFModel:
    p = np.array(model.nominal)
    p[:6] = model.block_values("base", T_base)
    p[-6:] = model.block_values("tool", T_tool)
    return model.with_nominal(p)  # type: ignore[return-value]


@dataclass(frozen=True, eq=False)
class Controller:
    """What a robot controller that knows only its nominal model is configured with.

    Attributes:
        model: the nominal robot from base_link to the flange (joint origins as the nominal URDF has them;
            BASE and TOOL the identity), a URDF joint-origin model.
        T_world_base: (4, 4) the base frame (base_link) in the world, as registered.
        T_flange_tool: (4, 4) the tool frame on the flange, as configured.
    """

    model: URDFModel
    T_world_base: Array
    T_flange_tool: Array

    def world_model(self) -> URDFModel:
        """The controller's robot in the world frame: T_world_base . FK_nominal(q) . T_flange_tool."""
        return _with_base_tool(self.model, self.T_world_base, self.T_flange_tool)

    def T_base_tool(self, qs: npt.ArrayLike) -> Array:  # noqa: N802 (frame-named transform)
        """(N, 4, 4) the tool pose the controller computes for joints qs, in its base frame."""
        return self.model.fk(None, qs) @ self.T_flange_tool


@dataclass(frozen=True, eq=False)
class CompensationSetup:
    """Everything compensation needs besides the targets.

    Attributes:
        identified: the calibrated robot: its FK at its nominal parameters is T_world_tool.
        controller: the nominal controller the redefined targets are for.
        uncompensated: the robot as known before calibration (nominal, BASE and TOOL registered), whose
            inverse kinematics gives the uncompensated commands, or None.
        configurations: (M, n) configurations to start the inverse kinematics from (the cell's rows).
        covariance: (t, t) covariance of the identified parameters, or None.
        covariance_model: the model and (n_params,) parameters the covariance belongs to, and the (t,)
            indices of its parameters: the predicted error adds the pose uncertainty they give.
        repeatability_m: the robot's position repeatability, the floor of any compensation (0: unknown).
    """

    identified: KinematicModel
    controller: Controller
    uncompensated: KinematicModel | None = None
    configurations: Array = dataclasses.field(default_factory=lambda: np.zeros((0, 0)))
    covariance: Array | None = None
    covariance_model: tuple[KinematicModel, Array, npt.NDArray[np.intp]] | None = None
    repeatability_m: float = 0.0

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.identified.joint_names


@dataclass(frozen=True, eq=False)
class Targets:
    """Desired tool poses in the world frame.

    Attributes:
        ids: (N,) target ids.
        Ts_world_tool: (N, 4, 4) desired poses (the orientation is ignored where position_only).
        position_only: (N,) True for a position-only target.
        seeds: (N, n) start joints (a taught configuration, the nominal solution), or None: start from
            the nearest of the setup's configurations.
    """

    ids: tuple[str, ...]
    Ts_world_tool: Array
    position_only: npt.NDArray[np.bool_]
    seeds: Array | None = None

    def __len__(self) -> int:
        return len(self.ids)


@dataclass(frozen=True, eq=False)
class Compensation:
    """Compensated targets (DESIGN.md 4a).

    Attributes:
        method: the method used.
        ids: (N,) target ids.
        q: (N, n) joint commands that put the calibrated robot on each target, rad or m.
        Ts_base_tool: (N, 4, 4) the redefined targets for the nominal controller, in its base frame: its
            nominal FK at q times its T_flange_tool.
        residual: (N, 6) the calibrated model's remaining pose error at q, [d; delta] in the world frame.
        predicted_error_m: (N,) expected position error of the robot at q: the residual and the
            identified parameters' uncertainty, root-sum-square, m.
        predicted_error_rad: (N,) the same for the orientation, rad (the residual only for position-only).
        status: (N,) "ok", "unreachable", "joint-limit" or "singular".
        iterations: (N,) solver iterations (outer redefinition steps for "redefine").
        T_flange_tool: (4, 4) the tool the controller is configured with.
        position_only: (N,) as in the targets.
    """

    method: str
    ids: tuple[str, ...]
    q: Array
    Ts_base_tool: Array
    residual: Array
    predicted_error_m: Array
    predicted_error_rad: Array
    status: npt.NDArray[np.str_]
    iterations: npt.NDArray[np.int_]
    T_flange_tool: Array
    position_only: npt.NDArray[np.bool_]

    def __len__(self) -> int:
        return len(self.ids)

    def summary(self) -> dict[str, Any]:
        """Counts per status and the predicted errors of the reached targets (max and RMS), SI."""
        ok = self.status == "ok"
        out: dict[str, Any] = {"n": len(self), "method": self.method,
                               "status": {s: int(np.sum(self.status == s)) for s in STATUSES}}
        for key, values in (("predicted_error_m", self.predicted_error_m),
                            ("predicted_error_rad", self.predicted_error_rad[ok & ~self.position_only])):
            v = values[ok] if key == "predicted_error_m" else values
            out[key] = {"max": float(v.max()) if v.size else None,
                        "rms": float(np.sqrt(np.mean(v**2))) if v.size else None}
        return out

    def rows(self, joint_names: tuple[str, ...]) -> list[dict[str, Any]]:
        """One dict per target with DESIGN.md 4a's output columns (SI), for the CLI and the workbench."""
        quats = se3.quat_from_matrix(self.Ts_base_tool)
        out = []
        for i, rid in enumerate(self.ids):
            row: dict[str, Any] = {"id": rid}
            row.update({name: float(v) for name, v in zip(joint_names, self.q[i], strict=True)})
            row.update(dict(zip(("cx", "cy", "cz"), (float(v) for v in self.Ts_base_tool[i, :3, 3]), strict=True)))
            row.update(dict(zip(("cqw", "cqx", "cqy", "cqz"), (float(v) for v in quats[i]), strict=True)))
            row["predicted_error_m"] = float(self.predicted_error_m[i])
            row["predicted_error_rad"] = float(self.predicted_error_rad[i])
            row["status"] = str(self.status[i])
            out.append(row)
        return out


def nearest_seeds(model: KinematicModel, configurations: Array, Ts_target: Array, k: int) -> Array:
    """(N, k, n) the k configurations whose tool pose (model at its nominal) is nearest each target.

    The distance is the position difference plus 0.3 m per radian of orientation difference, so that a
    seed on the right arm branch (elbow, wrist) wins over one merely close in position.
    """
    T = model.fk(None, configurations)
    p, R = T[:, :3, 3], T[:, :3, :3]
    k = min(k, len(configurations))
    out = np.empty((len(Ts_target), k, model.n_joints))
    for start in range(0, len(Ts_target), 500):  # bounded memory for many targets
        Tt = Ts_target[start:start + 500]
        dp = np.linalg.norm(Tt[:, None, :3, 3] - p[None], axis=-1)
        cos = (np.einsum("nij,mij->nm", Tt[:, :3, :3], R) - 1.0) / 2.0
        dr = np.arccos(np.clip(cos, -1.0, 1.0))
        order = np.argsort(dp + 0.3 * dr, axis=1)[:, :k]
        out[start:start + 500] = configurations[order]
    return out


def seed_configurations(model: KinematicModel, configurations: Array, *, samples: int = SEED_SAMPLES) -> Array:
    """The setup's configurations plus `samples` random ones (a fixed generator, so that the same targets
    give the same commands).

    A revolute joint with more than a turn of travel is sampled within one turn about its mid-travel:
    every pose it reaches has a reading there, and a start a turn away would only lead the solver into a
    limit (a wrist near alignment trades joints 4 and 6 and runs one into its stop).
    """
    lim = np.array(model.joint_limits)
    mid = lim.mean(axis=1)
    wide = np.array([j.kind == "revolute" for j in model.joints]) & (lim[:, 1] - lim[:, 0] > 2 * np.pi)
    lim[wide] = np.column_stack([mid[wide] - np.pi, mid[wide] + np.pi])
    extra = np.random.default_rng(9283).uniform(lim[:, 0], lim[:, 1], (samples, model.n_joints))
    cfg = np.asarray(configurations, dtype=np.float64).reshape(-1, model.n_joints) if configurations.size else \
        np.zeros((0, model.n_joints))
    cfg = np.where(wide, cfg - 2 * np.pi * np.round((cfg - mid) / (2 * np.pi)), cfg)  # the same poses, one turn
    return np.vstack([cfg, extra])


_RANK = {"ok": 0, "singular": 1, "joint-limit": 2, "unreachable": 3}


def _better(new: JointSolution, old: JointSolution) -> npt.NDArray[np.bool_]:
    rn = np.array([_RANK[s] for s in new.status])
    ro = np.array([_RANK[s] for s in old.status])
    en = new.position_error_m + new.orientation_error_rad
    eo = old.position_error_m + old.orientation_error_rad
    return (rn < ro) | ((rn == ro) & (en < eo))


def _merge(a: JointSolution, b: JointSolution, take: npt.NDArray[np.bool_]) -> JointSolution:
    def pick(x: Any, y: Any) -> Any:
        return np.where(take.reshape(-1, *([1] * (np.ndim(x) - 1))), y, x)

    return JointSolution(pick(a.q, b.q), pick(a.error, b.error), pick(a.sigma_min, b.sigma_min),
                         pick(a.iterations, b.iterations), pick(a.status, b.status))


def _subset(s: JointSolution, idx: npt.NDArray[np.intp]) -> JointSolution:
    return JointSolution(s.q[idx], s.error[idx], s.sigma_min[idx], s.iterations[idx], s.status[idx])


def _assign(s: JointSolution, idx: npt.NDArray[np.intp], part: JointSolution) -> JointSolution:
    q, e, sg, it, st = (np.array(s.q), np.array(s.error), np.array(s.sigma_min), np.array(s.iterations),
                        np.array(s.status, dtype=object))
    q[idx], e[idx], sg[idx], it[idx], st[idx] = part.q, part.error, part.sigma_min, part.iterations, part.status
    return JointSolution(q, e, sg, it, st.astype(str))


def inverse_kinematics(model: KinematicModel, Ts_target: Array, seeds: Array, *, method: str = "dls",
                       position_only: npt.ArrayLike | None = None, options: SolverOptions | None = None,
                       reach_origin: Array | None = None) -> JointSolution:
    """`solve_joints` from each target's seeds in turn, (N, k, n): the next seed only where the previous
    ones failed, and the best outcome kept (ok, then singular, joint-limit, unreachable; then the error)."""
    n_t = len(Ts_target)
    pos_only = np.zeros(n_t, bool) if position_only is None else np.asarray(position_only, bool)
    seeds = np.asarray(seeds, dtype=np.float64)
    if seeds.ndim == 2:
        seeds = seeds[:, None, :]
    best = solve_joints(model, None, Ts_target, seeds[:, 0], method=method,  # type: ignore[arg-type]
                        position_only=pos_only, options=options, reach_origin=reach_origin)
    for j in range(1, seeds.shape[1]):
        idx = np.flatnonzero(best.status != "ok")
        if not idx.size:
            break
        trial = solve_joints(model, None, Ts_target[idx], seeds[idx, j], method=method,  # type: ignore[arg-type]
                             position_only=pos_only[idx], options=options, reach_origin=reach_origin)
        current = _subset(best, idx)
        best = _assign(best, idx, _merge(current, trial, _better(trial, current)))
    return best


def _redefine(setup: CompensationSetup, targets: Targets, seeds: Array, options: SolverOptions | None,
              form: RedefinitionForm, iterations: int) -> tuple[JointSolution, npt.NDArray[np.int_]]:
    """Iterated pose redefinition: the nominal controller's inverse kinematics of T'_{k+1} = T'_k E_k^-1."""
    C = setup.controller.world_model()
    A = setup.identified
    T0 = targets.Ts_world_tool
    origin = C.shapes(C.nominal)[0][:3, 3]
    sol = inverse_kinematics(C, T0, seeds, position_only=targets.position_only, options=options, reach_origin=origin)
    T_cmd = np.array(T0)
    steps = np.zeros(len(targets), dtype=int)
    opt = options or SolverOptions()
    for _ in range(iterations):
        reached = _model_error(A, sol.q, T0, targets.position_only)
        # Also where the nominal robot cannot reach T0 itself: the redefined T' is what it must reach.
        open_ = (np.linalg.norm(reached[:, :3], axis=1) > opt.tol_m) | \
            (np.linalg.norm(reached[:, 3:], axis=1) > opt.tol_rad)
        idx = np.flatnonzero(open_)
        if not idx.size:
            break
        steps[idx] += 1
        E = se3.inverse(T0[idx]) @ A.fk(None, sol.q[idx])
        if targets.position_only.any():  # a position-only target: correct the position, keep the orientation free
            po = targets.position_only[idx]
            E[po, :3, :3] = np.eye(3)
        T_cmd[idx] = redefined_pose(T_cmd[idx], E, form=form)
        part = solve_joints(C, None, T_cmd[idx], sol.q[idx], position_only=targets.position_only[idx], options=options,
                            reach_origin=origin)
        sol = _assign(sol, idx, part)
    error = _model_error(A, sol.q, T0, targets.position_only)
    # The status is the calibrated robot's: on target (ok), or the controller's inverse kinematics failure.
    status = np.array(sol.status, dtype=object)
    missed = (np.linalg.norm(error[:, :3], axis=1) > opt.accept_m) | \
        (np.linalg.norm(error[:, 3:], axis=1) > opt.accept_rad)
    status[missed & (status == "ok")] = "unreachable"
    sol = JointSolution(sol.q, error, sol.sigma_min, sol.iterations, status.astype(str))
    # Where the nominal inverse kinematics fails (near the workspace boundary, notes ch. 11 pitfalls), fall back
    # to damped least squares on the calibrated robot, from the redefinition's joints and then the seeds.
    idx = np.flatnonzero(sol.status != "ok")
    if idx.size:
        log.info("pose redefinition: %d target(s) fall back to damped least squares", idx.size)
        fallback = inverse_kinematics(A, T0[idx], np.concatenate([sol.q[idx, None], seeds[idx]], axis=1),
                                      position_only=targets.position_only[idx], options=options)
        sol = _assign(sol, idx, fallback)
    return sol, steps


def _model_error(model: KinematicModel, q: Array, T0: Array, position_only: npt.NDArray[np.bool_]) -> Array:
    y = se3.pose_error(model.fk(None, q), T0)
    y[position_only, 3:] = 0.0
    return y


def predicted_errors(setup: CompensationSetup, q: Array, residual: Array) -> tuple[Array, Array]:
    """Expected position (m) and orientation (rad) error of the robot commanded to q: the model's residual
    and the pose uncertainty the identified parameters' covariance gives, root-sum-square, with the
    repeatability as the floor of the position error."""
    var_p = np.zeros(len(q))
    var_o = np.zeros(len(q))
    if setup.covariance is not None and setup.covariance_model is not None:
        from calib.identify import pose_jacobian

        model, params, cols = setup.covariance_model
        C = setup.covariance
        for start in range(0, len(q), 2000):
            Jp = pose_jacobian(model, params, q[start:start + 2000])[:, :, cols]  # (N, 6, t)
            V = np.einsum("nit,ts,njs->nij", Jp, C, Jp)
            var_p[start:start + 2000] = np.trace(V[:, :3, :3], axis1=1, axis2=2)
            var_o[start:start + 2000] = np.trace(V[:, 3:, 3:], axis1=1, axis2=2)
    d2 = np.sum(residual[:, :3] ** 2, axis=1) + var_p + setup.repeatability_m**2
    r2 = np.sum(residual[:, 3:] ** 2, axis=1) + var_o
    return np.sqrt(d2), np.sqrt(r2)


def compensate(setup: CompensationSetup, targets: Targets, *, method: str = DEFAULT_METHOD,
               options: SolverOptions | None = None, form: RedefinitionForm = "exact",
               redefine_iterations: int = 20,
               progress: Callable[[int, int], None] | None = None, chunk: int = 500) -> Compensation:
    """Compensate target poses (book chapter 11).

    Args:
        setup: the calibrated robot and the controller (`setup_from_result` builds it for a cell).
        targets: desired tool poses in the world frame.
        method: "dls" (default), "lqr", "newton" or "redefine" (pose redefinition on the controller's nominal
            model, iterated).
        options: weights, damping and tolerances of the gradient methods.
        form: the pose redefinition's form ("exact" or "first-order").
        redefine_iterations: at most this many redefinition steps.
        progress: called with (targets done, total) after each chunk.
        chunk: targets per batch.

    Returns:
        Per-target joints, redefined targets, predicted errors and statuses.

    Raises:
        CalibrationError: an unknown method, or targets with another number of joints.
    """
    if method not in METHODS:
        raise CalibrationError(f"unknown compensation method {method!r}; choose one of {', '.join(METHODS)}")
    model = setup.identified
    n = model.n_joints
    if targets.seeds is not None and targets.seeds.shape[1] != n:
        raise CalibrationError(f"the targets' seed joints have {targets.seeds.shape[1]} columns but the robot has {n} "
                               "joints")
    cfg = None if targets.seeds is not None else seed_configurations(model, setup.configurations)
    N = len(targets)
    q = np.zeros((N, n))
    residual = np.zeros((N, 6))
    status = np.empty(N, dtype=object)
    iterations = np.zeros(N, dtype=int)
    for start in range(0, N, chunk):
        sl = slice(start, min(start + chunk, N))
        part = Targets(targets.ids[sl], targets.Ts_world_tool[sl], targets.position_only[sl],
                       None if targets.seeds is None else targets.seeds[sl])
        if part.seeds is not None:
            seeds = part.seeds[:, None, :]
        else:
            assert cfg is not None
            seeds = nearest_seeds(model if method != "redefine" else setup.controller.world_model(), cfg,
                                  part.Ts_world_tool, SEEDS_PER_TARGET)
        if method == "redefine":
            sol, steps = _redefine(setup, part, seeds, options, form, redefine_iterations)
            iterations[sl] = steps
        else:
            sol = inverse_kinematics(model, part.Ts_world_tool, seeds, method=method,
                                     position_only=part.position_only, options=options)
            iterations[sl] = sol.iterations
        q[sl], residual[sl], status[sl] = sol.q, sol.error, sol.status
        if progress is not None:
            progress(sl.stop, N)
    err_m, err_rad = predicted_errors(setup, q, residual)
    err_rad = np.where(targets.position_only, np.linalg.norm(residual[:, 3:], axis=1), err_rad)
    ctrl = setup.controller
    return Compensation(method, targets.ids, q, ctrl.T_base_tool(q), residual, err_m, err_rad,
                        status.astype(str), iterations, np.array(ctrl.T_flange_tool), targets.position_only)


def uncompensated_joints(setup: CompensationSetup, targets: Targets,
                         options: SolverOptions | None = None) -> JointSolution:
    """The joints a controller without the calibration commands for the targets: the inverse kinematics
    of the robot as known before calibration (`setup.uncompensated`, else the nominal controller)."""
    model = setup.uncompensated or setup.controller.world_model()
    if targets.seeds is not None:
        seeds = targets.seeds[:, None, :]
    else:
        seeds = nearest_seeds(model, seed_configurations(model, setup.configurations), targets.Ts_world_tool,
                              SEEDS_PER_TARGET)
    return inverse_kinematics(model, targets.Ts_world_tool, seeds, position_only=targets.position_only,
                              options=options)


def _flange_model(model: URDFModel) -> URDFModel:
    return _with_base_tool(model, np.eye(4), np.eye(4))


def controller_for(nominal: KinematicModel, model_nominal: KinematicModel, identified_world: URDFModel) -> Controller:
    """The nominal controller for a calibrated robot: the nominal joint origins from base_link to the
    flange, and the base and the tool joint of the calibrated URDF export (DESIGN.md 4a).

    The calibrated URDF's base_link and flange are the frames of the identification's convention
    (`model_nominal`), rigidly attached to the robot's base and last link but possibly placed otherwise
    than the nominal URDF's (a conversion's frame placement). On the nominal robot the two are related
    by constant transforms, B = T_baselink_frame0 (the convention's BASE, since the cell's URDF starts at
    base_link) and F = T_flange_frameN = FK_flange(q)^-1 B FK_frameN(q); they carry the calibrated base and
    tool over to the nominal URDF's frames, and are the identity where the frames coincide (the library
    robots in CPC).

    Args:
        nominal: the cell's nominal robot (BASE the identity at base_link; TOOL the fixed joints from the
            flange to the tool link).
        model_nominal: the identification's model at its nominal parameters (same joints).
        identified_world: the calibrated robot in the world frame, URDF joint-origin form (as exported).
    """
    flange = _flange_model(urdf_model_from_model(nominal))
    frames = urdf_model_from_model(model_nominal)
    B = frames.block_transform(frames.nominal, "base")
    q0 = np.zeros(nominal.n_joints)
    F = se3.inverse(flange.fk(None, q0)) @ B @ _flange_model(frames).fk(None, q0)
    p = identified_world.nominal
    n = identified_world.n_joints
    tool_joint = identified_world._offset_motion(n - 1, float(p[6 + 7 * (n - 1) + 6])) \
        @ identified_world.block_transform(p, "tool")  # the export folds the last offset into the tool joint
    T_world_base = identified_world.block_transform(p, "base") @ se3.inverse(B)
    return Controller(flange, T_world_base, F @ tool_joint)
