"""What the poses can determine, checked before solving (book Theorems 8.3.1, 8.3.2, 8.4.1, 8.4.2, 10.3.1-10.3.3
with the notes' corrections), and poses given in the wrong direction.

Refused, with the reason and what to do: fewer than 3 poses; rotations between poses all too small; rotation
axes all (nearly) parallel (the SCARA case: the rotation of X about the common axis and its translation along
it cannot be found, nor Y's translation along it; the notes' correction of Theorem 10.3.3, E15); motions near
180 degrees (the axis's sign is ambiguous, Theorem 8.3.1's remark) when no others remain, or among only three
poses (elsewhere they are left out of the motion-based rotation equations, with a warning); robot and camera
turning by different
angles between two poses (Lemma 8.3.2: the rows do not pair). Camera translations all zero or parallel make
the position-only method unusable (Theorem 8.4.2); it alone is refused then.

Direction: a rotation angle cannot tell an inverted pose (R_i^T R_j and R_j R_i^T are similar), so the
linear solution is tried with one list inverted; when that fits far better than the data as given, the poses
are refused with the fix (check_directions).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.handeye._axxb import MIN_AXIS_ANGLE_RAD as MIN_ROTATION_RAD
from calib.handeye._axxb import NEAR_PI_RAD
from calib.handeye._axxb import informative as informative_motions
from calib.handeye._axyb import book_linear_axyb, pose_residuals
from calib.handeye._data import HandEyeData, HandEyeError, ab_from_setup, check_setup
from calib.handeye._motions import relative_motions

Array = npt.NDArray[np.float64]

MIN_POSES = 3
#: Below this largest rotation the answer is poorly determined: said, not refused.
SMALL_ROTATION_RAD = np.deg2rad(10.0)
#: Rotation axes spread over less than this (deg) are one axis.
MIN_AXIS_SPREAD_RAD = np.deg2rad(2.0)
SMALL_AXIS_SPREAD_RAD = np.deg2rad(10.0)
#: Robot and camera turning by angles this far apart between two poses do not belong together (a small tag
#: far away already reaches 1.6 deg in the ViSP eye-to-hand set; a wrong pairing gives tens of degrees).
MAX_ANGLE_MISMATCH_RAD = np.deg2rad(5.0)
#: Camera translations shorter than this (m) are zero.
MIN_TRANSLATION_M = 1e-6
#: Another direction convention fits if its rotation residual is below this fraction of the given one's, and
#: the given one's exceeds DIRECTION_MIN_RAD (the noise of any real camera is far below).
DIRECTION_RATIO = 0.2
DIRECTION_MIN_RAD = np.deg2rad(0.5)


class DegenerateMotionError(HandEyeError):
    """The poses do not determine the unknowns (or do not pair); the message says why and what to change."""


@dataclass(frozen=True)
class DegeneracyCheck:
    """The well-posedness of a set of hand/eye poses.

    Attributes:
        n_poses, n_motions: poses and pose pairs.
        max_rotation_rad: the largest rotation between two poses (the flange's).
        axis_spread_rad: how far the rotation axes of the motions spread (0 when all are parallel).
        max_angle_mismatch_rad: the largest |angle(A_ij) - angle(B_ij)| (0 for consistent data).
        reasons: why the poses are refused (empty when they are not).
        warnings: what is weak but usable.
        position_only_reason: why the position-only method is refused, or None.
        camera_translation_scale, camera_translation_scale_std: how many times larger the camera's translations
            are than the robot's motions make them (1 for a right target size; with_translation_scale fills it in
            after solving), or None.
    """

    n_poses: int
    n_motions: int
    max_rotation_rad: float
    axis_spread_rad: float
    max_angle_mismatch_rad: float
    reasons: tuple[str, ...]
    warnings: tuple[str, ...]
    position_only_reason: str | None
    camera_translation_scale: float | None = None
    camera_translation_scale_std: float | None = None

    @property
    def ok(self) -> bool:
        return not self.reasons

    def require(self) -> None:
        """Raise DegenerateMotionError with every reason, if any."""
        if self.reasons:
            raise DegenerateMotionError("; ".join(self.reasons))

    def summary(self) -> str:
        """The status in plain words."""
        if self.reasons:
            return "refused: " + "; ".join(self.reasons)
        head = (f"well posed: {self.n_poses} poses, rotations up to {np.rad2deg(self.max_rotation_rad):.1f} deg "
                f"about axes spread over {np.rad2deg(self.axis_spread_rad):.1f} deg")
        return head + ("; " + "; ".join(self.warnings) if self.warnings else "")

    def to_json(self) -> dict[str, Any]:
        return {"ok": self.ok, "status": self.summary(), "n_poses": self.n_poses, "n_motions": self.n_motions,
                "max_rotation_rad": self.max_rotation_rad, "axis_spread_rad": self.axis_spread_rad,
                "max_angle_mismatch_rad": self.max_angle_mismatch_rad, "reasons": list(self.reasons),
                "warnings": list(self.warnings), "position_only_reason": self.position_only_reason,
                "camera_translation_scale": self.camera_translation_scale,
                "camera_translation_scale_std": self.camera_translation_scale_std}


def _spread(axes: Array) -> tuple[float, Array]:
    """(spread angle, dominant axis) of unit axes (M, 3): 2 atan sqrt(l2/l1) of sum k k^T, which is the angle
    between two equally weighted axes; signs do not matter."""
    lam, vec = np.linalg.eigh(axes.T @ axes)
    return float(2.0 * np.arctan(np.sqrt(max(lam[1], 0.0) / lam[2]))), vec[:, 2]


def check_poses(data: HandEyeData, setup: str) -> DegeneracyCheck:
    """Check what the poses can determine (module docstring); never raises for degeneracy (see .require())."""
    x_name, y_name = check_setup(setup)
    n = data.n
    if n < MIN_POSES:
        return DegeneracyCheck(n, n * (n - 1) // 2, 0.0, 0.0, 0.0,
                               (f"too few poses: {n} given; at least {MIN_POSES} are needed (book Theorem 10.3.1), "
                                "and 8 or more with rotations about different axes give a usable answer",), (), None)
    A, B = ab_from_setup(data, setup)
    m = relative_motions(A, B)
    ids = data.ids
    reasons: list[str] = []
    warnings: list[str] = []
    max_rot = float(m.angle_a.max())
    mismatch = np.abs(m.angle_a - m.angle_b)
    bad = np.flatnonzero(mismatch > MAX_ANGLE_MISMATCH_RAD)
    if len(bad):
        k = bad[np.argmax(mismatch[bad])]
        i, j = m.pairs[k]
        reasons.append(f"{len(bad)} of {len(m.pairs)} pose pairs do not pair: between poses {ids[i]!r} and "
                       f"{ids[j]!r} the flange turned {np.rad2deg(m.angle_a[k]):.2f} deg but the camera saw "
                       f"{np.rad2deg(m.angle_b[k]):.2f} deg (book Lemma 8.3.2: they must be equal); check that each "
                       "id's flange and camera poses were taken at the same station")
    near_pi = np.flatnonzero(np.pi - m.angle_a < NEAR_PI_RAD)
    if len(near_pi):
        i, j = m.pairs[near_pi[0]]
        message = (f"poses {ids[i]!r} and {ids[j]!r} differ by a rotation of {np.rad2deg(m.angle_a[near_pi[0]]):.1f} "
                   f"deg: within {np.rad2deg(NEAR_PI_RAD):.0f} deg of 180 deg the rotation axis's sign is ambiguous "
                   "(book Theorem 8.3.1)")
        if len(near_pi) == len(m.pairs) or (n == MIN_POSES and len(near_pi)):
            reasons.append(message + "; leave one of them out")
        else:  # the pair methods leave these motions out; the absolute-pose methods are not affected
            warnings.append(f"{message}; {len(near_pi)} such pose pair(s) are left out of the motion-based "
                            "methods' rotation equations (OpenCV's cannot leave them out)")
    informative = informative_motions(m)
    spread = 0.0
    if informative.sum() < 2:
        reasons.append(f"rotation angles too small: the flange turns at most {np.rad2deg(max_rot):.2f} deg between "
                       f"two poses, and {informative.sum()} pose pair(s) turn by {np.rad2deg(MIN_ROTATION_RAD):.0f} "
                       f"deg or more (two, about different axes, are needed to find the rotation of {x_name}; "
                       "10-60 deg give a usable answer); turn the flange between poses about different axes")
    else:
        spread, axis = _spread(m.axis_a[informative])
        if spread < MIN_AXIS_SPREAD_RAD:
            k_base = A[m.pairs[np.flatnonzero(informative)[0], 0], :3, :3] @ axis
            reasons.append(
                f"rotation axes (nearly) parallel: every rotation between poses is about one flange axis "
                f"({_vec(axis)}, spread {np.rad2deg(spread):.2f} deg), as on a SCARA; the rotation of {x_name} about "
                f"that axis and its translation along it cannot be found, nor the translation of {y_name} along "
                f"the base axis {_vec(k_base)}; rotate the flange also about a second axis, or fix those parts by "
                "measuring them")
        elif spread < SMALL_AXIS_SPREAD_RAD:
            warnings.append(f"rotation axes spread over only {np.rad2deg(spread):.1f} deg: the rotation about "
                            f"flange axis {_vec(axis)} is weakly determined")
    if informative.sum() >= 2 and max_rot < SMALL_ROTATION_RAD:
        warnings.append(f"the largest rotation between poses is {np.rad2deg(max_rot):.1f} deg: the answer is "
                        "poorly determined; rotations of 30 deg and more help")
    if n < 8:
        warnings.append(f"{n} poses: 8 or more make the answer markedly better (book ch. 8, remark 6)")
    pB = m.B[:, :3, 3]
    lengths = np.linalg.norm(pB, axis=1)
    position_only = None
    long = lengths > MIN_TRANSLATION_M
    if not long.any():
        position_only = "the camera does not translate between poses (Theorem 8.4.2)"
    elif _spread(pB[long] / lengths[long, None])[0] < MIN_AXIS_SPREAD_RAD:
        position_only = "the camera translates along one line only (Theorem 8.4.2: parallel p_B)"
    return DegeneracyCheck(n, len(m.pairs), max_rot, spread, float(mismatch.max()), tuple(reasons),
                           tuple(warnings), position_only)


#: A camera translation scale further than this from 1 (and beyond 5 std) means a wrong target size.
SCALE_TOLERANCE = 0.01


def with_translation_scale(check: DegeneracyCheck, A: Array, B: Array, R_X: Array, R_Y: Array) -> DegeneracyCheck:
    """`check` with the scale of the camera's translations, from the s of R_A p_X + p_A = s R_Y p_B + p_Y given
    the rotations (linear in [p_X; p_Y; s]; the scale is 1/s). A board square or marker size given wrong to the pose
    estimation scales every camera translation; the rotations do not see it. Warns when s is off 1."""
    n = len(A)
    M = np.concatenate([A[:, :3, :3], np.broadcast_to(-np.eye(3), (n, 3, 3)),
                        -(B[:, :3, 3] @ R_Y.T)[:, :, None]], axis=2).reshape(-1, 7)
    rhs = -A[:, :3, 3].reshape(-1)
    sol, *_ = np.linalg.lstsq(M, rhs, rcond=None)
    dof = max(3 * n - 7, 1)
    sigma2 = float(np.sum((M @ sol - rhs) ** 2) / dof)
    # s corrects the camera's translations; they are 1/s times what the robot's motions make them.
    scale = float(1.0 / sol[6])
    std = float(np.sqrt(sigma2 * np.linalg.pinv(M.T @ M)[6, 6]) * scale ** 2)
    warnings = check.warnings
    if abs(scale - 1.0) > max(SCALE_TOLERANCE, 5.0 * std):
        warnings = (*warnings, f"the camera's translations are {scale:.4f} +- {std:.4f} times what the robot's "
                               "motions make them: check the target size (board square or marker size) the camera "
                               "poses were computed with")
    return replace(check, warnings=warnings, camera_translation_scale=scale, camera_translation_scale_std=std)


def _vec(v: Array) -> str:
    return "(" + ", ".join(f"{x:.3f}" for x in v) + ")"


def check_directions(data: HandEyeData, setup: str) -> None:
    """Refuse poses given inverted (T_target_camera for T_camera_target, or T_flange_base for T_base_flange),
    when the linear solution fits far better with one list inverted (module docstring). Call on poses that
    passed check_poses.

    A_i X = Y B_i^-1 is A_i^-1 Y = X B_i: inverting the camera poses fits exactly as well as inverting the
    flange poses, with X and Y swapped (and inverting both fits as well as neither). The motions cannot tell
    which list is inverted; the hand-side unknown (camera or target on the flange) that lies nearer the flange
    names the likelier one.

    Raises:
        DegenerateMotionError: naming the inverted poses and the fix.
    """
    def fit(d: HandEyeData) -> tuple[float, Array]:
        A, B = ab_from_setup(d, setup)
        try:
            X, Y = book_linear_axyb(A, B)
        except np.linalg.LinAlgError:
            return np.inf, np.eye(4)
        return float(np.sqrt(np.mean(np.sum(pose_residuals(A, B, X, Y)[:, 3:] ** 2, axis=1)))), X

    given, _ = fit(data)
    if given < DIRECTION_MIN_RAD:
        return
    x_name = check_setup(setup)[0]
    camera_inverted, X_c = fit(HandEyeData(data.ids, data.Ts_base_flange, se3.inverse(data.Ts_camera_target)))
    _, X_f = fit(HandEyeData(data.ids, se3.inverse(data.Ts_base_flange), data.Ts_camera_target))
    if camera_inverted >= DIRECTION_RATIO * given:
        return
    other = "eye-to-hand" if setup == "eye-in-hand" else "eye-in-hand"
    camera = (f"the camera poses (T_target_camera given where T_camera_target belongs, as solvePnP's rvec, tvec "
              f"give it; or the setup is {other}): invert the cam_ poses or change the setup")
    flange = ("the flange poses (T_flange_base given where T_base_flange, the flange's pose in the robot base, "
              "belongs): invert the flange poses")
    d_c, d_f = float(np.linalg.norm(X_c[:3, 3])), float(np.linalg.norm(X_f[:3, 3]))
    first, second = (camera, flange) if d_c <= d_f else (flange, camera)
    raise DegenerateMotionError(
        f"the poses fit only with one list inverted (rotations {np.rad2deg(camera_inverted):.3f} deg RMS that way, "
        f"{np.rad2deg(given):.2f} deg as given); likelier: {first} ({x_name} then {min(d_c, d_f) * 1e3:.0f} mm "
        f"from the flange, against {max(d_c, d_f) * 1e3:.0f} mm); otherwise {second}")
