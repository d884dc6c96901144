"""One entry point for every hand/eye method, the default (weighted A X = Y B refinement from the consensus of
the closed forms), the answer's uncertainty, per-pose residuals, the methods side by side, and handeye.json."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from calib import se3
from calib.handeye._axxb import book_linear, book_nonlinear, y_from_x
from calib.handeye._axyb import RefinedSolution, book_linear_axyb, refine_axyb, residual_jacobian, unit_covariances
from calib.handeye._data import HandEyeData, HandEyeError, ab_from_setup, check_setup, covariances_of_b
from calib.handeye._degeneracy import (
    DegeneracyCheck,
    DegenerateMotionError,
    check_directions,
    check_poses,
    with_translation_scale,
)
from calib.handeye._motions import relative_motions
from calib.handeye._opencv import (
    HAND_EYE_METHODS,
    ROBOT_WORLD_METHODS,
    OpenCVFailure,
    opencv_hand_eye,
    opencv_robot_world,
)

Array = npt.NDArray[np.float64]
log = logging.getLogger(__name__)

DEFAULT_METHOD = "refined"
BOOK_METHODS = ("book-linear", "book-nonlinear", "book-position", "book-axyb")
METHODS = (DEFAULT_METHOD, *BOOK_METHODS, *HAND_EYE_METHODS, *ROBOT_WORLD_METHODS)
#: The closed forms whose consensus starts the refinement.
CLOSED_FORMS = ("book-linear", "book-axyb", "tsai", "park", "horaud", "andreff", "daniilidis", "shah", "li")
#: A method further than this many predicted standard deviations from the chosen answer disagrees beyond
#: the noise.
DISAGREE_SIGMA = 5.0
FORMAT = "robocal-handeye/1"


@dataclass(frozen=True)
class Noise:
    """Per-axis standard deviations of the poses (m, rad), or None for unknown (estimated from the residuals).

    Attributes:
        robot_position_m, robot_orientation_rad: of T_base_flange, in the base frame.
        camera_position_m, camera_orientation_rad: of T_camera_target, in the camera frame (when the data
            carry no per-pose covariances).
        known: the values are the true noise (the result's covariance is then not rescaled by the residuals).
    """

    robot_position_m: float = 0.0
    robot_orientation_rad: float = 0.0
    camera_position_m: float = 0.0
    camera_orientation_rad: float = 0.0
    known: bool = False


@dataclass(frozen=True)
class MethodAnswer:
    """One method's (X, Y), or why it gave none."""

    method: str
    X: Array | None
    Y: Array | None
    error: str | None = None


@dataclass(frozen=True)
class HandEyeResult:
    """A solved hand/eye problem.

    Attributes:
        setup: eye-in-hand or eye-to-hand; names: the frame names of (X, Y) (calib.handeye.SETUPS).
        method: the method of X, Y.
        X, Y: (4, 4) the chosen answer.
        ids: the pose ids; residuals: (N, 6) e_i = pose_error(A_i X, Y B_i) in the base frame (m, rad).
        refined: the weighted refinement (its covariance is the answer's uncertainty).
        degeneracy: the check made before solving.
        methods: every method's answer when all were asked for (else empty).
    """

    setup: str
    names: tuple[str, str]
    method: str
    X: Array
    Y: Array
    ids: tuple[str, ...]
    residuals: Array
    refined: RefinedSolution
    degeneracy: DegeneracyCheck
    methods: tuple[MethodAnswer, ...] = ()

    @property
    def std(self) -> Array:
        """(12,) standard deviations of [dp_X, dtheta_X, dp_Y, dtheta_Y] (m, rad)."""
        return np.sqrt(np.clip(np.diag(self.refined.covariance), 0.0, None))


def _covariances(data: HandEyeData, setup: str, noise: Noise) -> tuple[Array | None, Array | None]:
    n = data.n
    cov_A = None
    if noise.robot_position_m or noise.robot_orientation_rad:
        cov_A = np.tile(np.diag([noise.robot_position_m ** 2] * 3 + [noise.robot_orientation_rad ** 2] * 3), (n, 1, 1))
    cov_B = covariances_of_b(data, setup)
    if cov_B is None and (noise.camera_position_m or noise.camera_orientation_rad):
        C = np.diag([noise.camera_position_m ** 2] * 3 + [noise.camera_orientation_rad ** 2] * 3)
        cov_B = covariances_of_b(HandEyeData(data.ids, data.Ts_base_flange, data.Ts_camera_target,
                                             np.tile(C, (n, 1, 1))), setup)
    return cov_A, cov_B


def solve_method(data: HandEyeData, setup: str, method: str) -> tuple[Array, Array]:
    """(X, Y) of a closed form or book method (not the default refinement; see calibrate_hand_eye)."""
    A, B = ab_from_setup(data, setup)
    if method in HAND_EYE_METHODS:
        return opencv_hand_eye(data, setup, method)
    if method in ROBOT_WORLD_METHODS:
        return opencv_robot_world(data, setup, method)
    if method == "book-axyb":
        return book_linear_axyb(A, B)
    m = relative_motions(A, B)
    X = book_linear(m)
    if method == "book-nonlinear":
        X = book_nonlinear(m, X)
    elif method == "book-position":
        X = book_nonlinear(m, X, position_only=True)
    elif method != "book-linear":
        raise HandEyeError(f"unknown method {method!r}; use one of {', '.join(METHODS)} or all")
    return X, y_from_x(A, B, X)


def transform_distance(T: Array, T_ref: Array) -> tuple[float, float]:
    """(position distance m, rotation angle rad) of T from T_ref."""
    return (float(np.linalg.norm(T[:3, 3] - T_ref[:3, 3])),
            float(np.linalg.norm(se3.rotation_log(T[:3, :3] @ T_ref[:3, :3].T))))


def _consensus(answers: list[MethodAnswer], length_m: float) -> MethodAnswer:
    """The answer with the smallest summed distance to the others (a medoid: one broken method cannot move it)."""
    def d(a: MethodAnswer, b: MethodAnswer) -> float:
        assert a.X is not None and a.Y is not None and b.X is not None and b.Y is not None
        (px, rx), (py, ry) = transform_distance(a.X, b.X), transform_distance(a.Y, b.Y)
        return rx + ry + (px + py) / length_m

    return min(answers, key=lambda a: sum(d(a, b) for b in answers))


def _answers(data: HandEyeData, setup: str, methods: tuple[str, ...]) -> list[MethodAnswer]:
    out = []
    for method in methods:
        try:
            X, Y = solve_method(data, setup, method)
            out.append(MethodAnswer(method, X, Y))
        except (OpenCVFailure, np.linalg.LinAlgError) as exc:
            log.info("%s: %s", method, exc)
            out.append(MethodAnswer(method, None, None, str(exc)))
    return out


def calibrate_hand_eye(data: HandEyeData, setup: str, method: str | None = None, *, noise: Noise | None = None,
                       compare_all: bool = False) -> HandEyeResult:
    """Solve the hand/eye problem of `setup` by `method` (default: the weighted refinement).

    The poses are checked first (calib.handeye.check_poses, check_directions): degenerate or inverted poses are
    refused, never solved. The weighted refinement always runs, since its covariance is the uncertainty
    reported with any method's answer.

    Args:
        data: the paired poses.
        setup: eye-in-hand or eye-to-hand.
        method: one of METHODS; None for the default.
        noise: the poses' noise; None estimates it from the residuals (the data's camera covariances, when
            present, are used and scaled by the residuals).
        compare_all: also solve by every other method (MethodAnswer per method in .methods).

    Raises:
        DegenerateMotionError: degenerate, unpaired or inverted poses, with the reason.
        HandEyeError: an unknown setup or method; the chosen OpenCV method failing.
    """
    names = check_setup(setup)
    method = method or DEFAULT_METHOD
    if method not in METHODS:
        raise HandEyeError(f"unknown method {method!r}; use one of {', '.join(METHODS)} or all")
    check = check_poses(data, setup)
    check.require()
    if method == "book-position" and check.position_only_reason:
        raise DegenerateMotionError(f"the position-only method cannot solve these poses: "
                                    f"{check.position_only_reason}; use another method")
    check_directions(data, setup)
    A, B = ab_from_setup(data, setup)
    closed = _answers(data, setup, CLOSED_FORMS)
    usable = [a for a in closed if a.X is not None]
    length = float(np.sqrt(np.mean(np.sum((A[:, :3, 3] - A[:, :3, 3].mean(axis=0)) ** 2, axis=1)))) or 1.0
    start = _consensus(usable, length)
    assert start.X is not None and start.Y is not None
    noise = noise or Noise()
    cov_A, cov_B = _covariances(data, setup, noise)
    refined = refine_axyb(A, B, start.X, start.Y, cov_A=cov_A, cov_B=cov_B, known=noise.known,
                          b_inverts_camera=setup == "eye-in-hand")
    answers = {a.method: a for a in closed}
    answers[DEFAULT_METHOD] = MethodAnswer(DEFAULT_METHOD, refined.X, refined.Y)
    wanted = METHODS if compare_all else (method,)
    for extra in wanted:
        if extra not in answers:
            answers.update({a.method: a for a in _answers(data, setup, (extra,))})
    chosen = answers[method]
    if chosen.X is None or chosen.Y is None:
        raise HandEyeError(f"{chosen.error}; the default method (omit --method) solves these poses")
    check = with_translation_scale(check, A, B, refined.X[:3, :3], refined.Y[:3, :3])
    residuals = se3.pose_error(A @ chosen.X, chosen.Y @ B)
    methods = tuple(answers[m] for m in METHODS) if compare_all else ()
    return HandEyeResult(setup, names, method, chosen.X, chosen.Y, data.ids, residuals, refined, check, methods)


def _std_block(std: Array) -> dict[str, list[float]]:
    return {"position_std_m": std[:3].tolist(), "orientation_std_rad": std[3:].tolist()}


def method_distance(result: HandEyeResult, answer: MethodAnswer) -> dict[str, Any]:
    """The distance of `answer` from the chosen one, per unknown, and in predicted standard deviations."""
    assert answer.X is not None and answer.Y is not None
    x_name, y_name = result.names
    delta = np.concatenate([se3.pose_error(answer.X, result.X), se3.pose_error(answer.Y, result.Y)])
    sigma = float(np.max(np.abs(delta) / np.maximum(result.std, 1e-300)))
    (px, rx), (py, ry) = transform_distance(answer.X, result.X), transform_distance(answer.Y, result.Y)
    return {x_name: {"position_m": px, "orientation_rad": rx}, y_name: {"position_m": py, "orientation_rad": ry},
            "max_sigma": sigma, "disagrees": sigma > DISAGREE_SIGMA}


def predicted_std(A: Array, B: Array, X: Array, Y: Array, refined: RefinedSolution, setup: str,
                  mean_cov_B: Array | None = None) -> Array:
    """(12,) std of [dp_X, dtheta_X, dp_Y, dtheta_Y] the refinement would have for poses A, B at (X, Y), with
    the noise estimated for the actual data (mean_cov_B (6, 6): the camera covariance a new pose would have,
    when the data carry them; with fixed covariances their mean residual covariance stands for a new pose's)."""
    if refined.noise_components:
        theta = np.array([s for _, s in refined.noise_components]) ** 2
        cov_B = None if mean_cov_B is None else np.tile(mean_cov_B, (len(A), 1, 1))
        U = unit_covariances(A, B, X, Y, setup == "eye-in-hand", cov_B)
        C = np.einsum("k,knij->nij", theta, U) + 1e-12 * np.max(theta * np.abs(U).max(axis=(1, 2, 3))) * np.eye(6)
    else:
        C = np.tile(refined.mean_residual_covariance, (len(A), 1, 1))
    W_half = np.linalg.inv(np.linalg.cholesky(C))
    _, J = residual_jacobian(A, B, X, Y)
    Jw = (W_half @ J).reshape(-1, 12)
    return np.sqrt(np.diag(np.linalg.pinv(Jw.T @ Jw)))


def more_poses(data: HandEyeData, result: HandEyeResult, rng: int = 0) -> dict[str, Any]:
    """How much better more poses would make the answer: the predicted std of the refinement (position norm m,
    rotation norm rad, for X and Y) now, with twice the poses of the same spread, and with as many (or twice as
    many) poses at the same positions turned about random axes from the mean flange orientation by a wider
    spread (1.5 times the present RMS angle, at least 30 deg), with the noise estimated from these data."""
    A, B = ab_from_setup(data, result.setup)
    X, Y = result.refined.X, result.refined.Y

    def summary(std: Array) -> dict[str, float]:
        x_name, y_name = result.names
        return {f"{x_name}.position_m": float(np.linalg.norm(std[:3])),
                f"{x_name}.orientation_rad": float(np.linalg.norm(std[3:6])),
                f"{y_name}.position_m": float(np.linalg.norm(std[6:9])),
                f"{y_name}.orientation_rad": float(np.linalg.norm(std[9:]))}

    gen = np.random.default_rng(rng)
    R_mean = Rotation.from_matrix(A[:, :3, :3]).mean()
    rms = float(np.sqrt(np.mean((Rotation.from_matrix(A[:, :3, :3]) * R_mean.inv()).magnitude() ** 2)))
    spread_rad = max(1.5 * rms, np.deg2rad(30.0))

    def spread(count: int) -> tuple[Array, Array]:
        v = gen.normal(size=(count, 3))
        v *= (gen.uniform(0.5, 1.0, count) * spread_rad / np.linalg.norm(v, axis=1))[:, None]
        Rs = (Rotation.from_rotvec(v) * R_mean).as_matrix()
        As = se3.make_transform(Rs, A[gen.integers(0, len(A), count), :3, 3])
        return As, se3.inverse(Y) @ As @ X

    now = result.std
    cov_B = covariances_of_b(data, result.setup)
    mean_cov_B = None if cov_B is None else cov_B.mean(axis=0)
    out: dict[str, Any] = {"n_poses": data.n, "wider_spread_rad": spread_rad, "now": summary(now),
                           "twice_the_poses_same_spread": summary(now / np.sqrt(2.0))}
    for label, count in (("same_count_wider_spread", data.n), ("twice_the_poses_wider_spread", 2 * data.n)):
        out[label] = summary(predicted_std(*spread(count), X, Y, result.refined, result.setup, mean_cov_B))
    return out


def result_to_json(result: HandEyeResult, data: HandEyeData | None = None) -> dict[str, Any]:
    """handeye.json (DESIGN.md 4a): setup, method, the unknowns as 4x4 lists named by frame, residuals,
    uncertainty, the degeneracy check, and with all methods each one's answer and distance from the chosen."""
    x_name, y_name = result.names
    ref = result.refined
    res = result.residuals
    out: dict[str, Any] = {
        "format": FORMAT, "setup": result.setup, "method": result.method,
        x_name: result.X.tolist(), y_name: result.Y.tolist(),
        "n_poses": len(result.ids),
        "residuals": {
            "position_rms_m": float(np.sqrt(np.mean(np.sum(res[:, :3] ** 2, axis=1)))),
            "orientation_rms_rad": float(np.sqrt(np.mean(np.sum(res[:, 3:] ** 2, axis=1)))),
            "per_pose": [{"id": pid, "position_m": float(np.linalg.norm(r[:3])),
                          "orientation_rad": float(np.linalg.norm(r[3:]))} for pid, r in zip(result.ids, res,
                                                                                             strict=True)],
        },
        "uncertainty": {
            "of": f"the weighted refinement ({DEFAULT_METHOD}); each unknown perturbed as p' = p + dp, "
                  "R' = exp(dtheta) R, in its left frame",
            x_name: _std_block(result.std[:6]), y_name: _std_block(result.std[6:]),
            "covariance": ref.covariance.tolist(),
            "covariance_order": [f"{n}.{c}" for n in (x_name, y_name)
                                 for c in ("dx", "dy", "dz", "dthx", "dthy", "dthz")],
            "sigma0": ref.sigma0, "noise_source": ref.noise_source,
            "noise_components": dict(ref.noise_components),
        },
        "degeneracy": result.degeneracy.to_json(),
    }
    if result.methods:
        out["methods"] = {}
        for a in result.methods:
            if a.X is None or a.Y is None:
                out["methods"][a.method] = {"error": a.error}
            else:
                out["methods"][a.method] = {x_name: a.X.tolist(), y_name: a.Y.tolist(),
                                            "distance": method_distance(result, a)}
    if data is not None:
        out["more_poses"] = more_poses(data, result)
    return out
