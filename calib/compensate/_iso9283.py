"""ISO 9283 pose and distance characteristics from repeated measurements, the standard's test cube, and
repeated visits simulated on a digital twin (joint noise and backlash).

For each test pose j, commanded at (x_c, y_c, z_c) with orientation angles (a_c, b_c, c_c) (rotations
about x, y, z: a Z-Y-X roll-pitch-yaw, R = Rz(c) Ry(b) Rx(a)) and reached n times at (x_i, y_i, z_i),
(a_i, b_i, c_i):

    pose accuracy      AP_p = |(x̄, ȳ, z̄) - (x_c, y_c, z_c)|,  AP_x = x̄ - x_c, ...;  AP_a = ā - a_c, ...
    pose repeatability RP_l = l̄ + 3 S_l,  l_i = |(x_i, y_i, z_i) - (x̄, ȳ, z̄)|,  S_l = sqrt(sum (l_i - l̄)^2 / (n - 1))
                       RP_a = 3 S_a,  S_a = sqrt(sum (a_i - ā)^2 / (n - 1)), the same for b and c
    distance accuracy  AD_p = D̄ - D_c between two poses, D_i the measured distance of cycle i, D_c the
                       commanded one; distance repeatability RD_p = 3 S_D

(the standard's +-3 S is reported as the positive 3 S). Orientation angles are taken relative to the
commanded orientation (the angles of R_c^T R_i), so that no angle wraps for a pose near +-180 deg.
"""

from __future__ import annotations

import csv
import io
import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.cell._format import from_si, to_si
from calib.errors import CalibrationError, CellError
from calib.io import check_comma_separated, field_count_message, parse_number, write_text_atomic

Array = npt.NDArray[np.float64]
#: The standard's cycle count for pose accuracy and repeatability.
ISO_CYCLES = 30


def _std(v: Array, axis: int = -1) -> Array:
    n = v.shape[axis]
    return np.sqrt(np.sum((v - v.mean(axis=axis, keepdims=True)) ** 2, axis=axis) / (n - 1))


@dataclass(frozen=True, eq=False)
class IsoPoseResult:
    """ISO 9283 characteristics of one test pose (SI: m and rad).

    Attributes:
        pose: the pose id.
        n: cycles.
        AP_p, AP_xyz: position accuracy and its components (3,), m.
        AP_abc: (3,) orientation accuracy about x, y, z, rad (NaN for position-only data).
        RP_l: position repeatability, m.
        RP_abc: (3,) orientation repeatability about x, y, z, rad (NaN for position-only data).
    """

    pose: str
    n: int
    AP_p: float  # noqa: N815 (the standard's symbols)
    AP_xyz: Array  # noqa: N815
    AP_abc: Array  # noqa: N815
    RP_l: float  # noqa: N815
    RP_abc: Array  # noqa: N815

    def as_dict(self) -> dict[str, Any]:
        return {"pose": self.pose, "n": self.n, "AP_p_m": self.AP_p,
                **{f"AP_{k}_m": float(v) for k, v in zip("xyz", self.AP_xyz, strict=True)},
                **{f"AP_{k}_rad": _none(v) for k, v in zip("abc", self.AP_abc, strict=True)},
                "RP_l_m": self.RP_l, **{f"RP_{k}_rad": _none(v) for k, v in zip("abc", self.RP_abc, strict=True)}}


def _none(v: float) -> float | None:
    return None if not np.isfinite(v) else float(v)


def pose_characteristics(pose: str, T_commanded: npt.ArrayLike, Ts_reached: npt.ArrayLike, *,
                         position_only: bool = False) -> IsoPoseResult:
    """AP and RP of one pose from its commanded pose (4, 4) and the n >= 2 reached poses (n, 4, 4).

    Raises:
        CalibrationError: fewer than 2 cycles.
    """
    Tc = np.asarray(T_commanded, dtype=np.float64)
    T = np.asarray(Ts_reached, dtype=np.float64)
    n = T.shape[0]
    if n < 2:
        raise CalibrationError(f"pose {pose}: ISO 9283 needs at least 2 cycles per pose (the standard uses "
                               f"{ISO_CYCLES}), got {n}")
    p = T[:, :3, 3]
    bar = p.mean(axis=0)
    ap = bar - Tc[:3, 3]
    l = np.linalg.norm(p - bar, axis=1)
    rp = float(l.mean() + 3 * _std(l))
    if position_only:
        nan = np.full(3, np.nan)
        return IsoPoseResult(pose, n, float(np.linalg.norm(ap)), ap, nan, rp, nan)
    abc = se3.rpy_from_matrix(np.swapaxes(Tc[:3, :3], 0, 1) @ T[:, :3, :3])  # (n, 3): a, b, c about x, y, z
    return IsoPoseResult(pose, n, float(np.linalg.norm(ap)), ap, abc.mean(axis=0), rp, 3 * _std(abc, axis=0))


@dataclass(frozen=True)
class IsoDistanceResult:
    """Distance accuracy and repeatability between two poses (m)."""

    poses: tuple[str, str]
    AD_p: float  # noqa: N815
    AD_xyz: Array  # noqa: N815
    RD_p: float  # noqa: N815

    def as_dict(self) -> dict[str, Any]:
        return {"poses": list(self.poses), "AD_p_m": self.AD_p,
                **{f"AD_{k}_m": float(v) for k, v in zip("xyz", self.AD_xyz, strict=True)}, "RD_p_m": self.RD_p}


def distance_characteristics(poses: tuple[str, str], Tc: npt.ArrayLike, Ts: npt.ArrayLike) -> IsoDistanceResult:
    """AD and RD between two poses: commanded (2, 4, 4), reached (2, n, 4, 4), cycle i of one with cycle i of
    the other."""
    Tc = np.asarray(Tc, dtype=np.float64)
    Ts = np.asarray(Ts, dtype=np.float64)
    dc = Tc[0, :3, 3] - Tc[1, :3, 3]
    di = Ts[0, :, :3, 3] - Ts[1, :, :3, 3]
    D = np.linalg.norm(di, axis=1)
    return IsoDistanceResult(poses, float(D.mean() - np.linalg.norm(dc)), np.abs(di.mean(axis=0)) - np.abs(dc),
                             float(3 * _std(D)))


def iso9283(ids: tuple[str, ...], Ts_commanded: npt.ArrayLike, Ts_reached: list[Array], *,
            position_only: bool = False, distance_pairs: list[tuple[str, str]] | None = None) -> dict[str, Any]:
    """The ISO 9283 report of a test: every pose's AP and RP, distance AD and RD, and the worst of each.

    Args:
        ids: (P,) pose ids, as in the plan.
        Ts_commanded: (P, 4, 4) commanded poses (world frame).
        Ts_reached: P arrays (n_j, 4, 4) of the reached (measured) poses of each pose.
        position_only: the measurements are positions only.
        distance_pairs: pose pairs for AD/RD; default the standard's P2-P4 when those poses exist (the cube's
            diagonal), else consecutive poses.

    Returns:
        {"poses": [...], "distances": [...], "summary": {AP_p_max_m, RP_l_max_m, AP_abc_max_rad, RP_abc_max_rad,
        AD_p_max_m, RD_p_max_m}} (SI).
    """
    Tc = np.asarray(Ts_commanded, dtype=np.float64)
    poses = [pose_characteristics(i, Tc[k], Ts_reached[k], position_only=position_only) for k, i in enumerate(ids)]
    index = {i: k for k, i in enumerate(ids)}
    if distance_pairs is None:
        distance_pairs = [("P2", "P4")] if {"P2", "P4"} <= set(ids) else list(itertools.pairwise(ids))
    distances = []
    for a, b in distance_pairs:
        ka, kb = index[a], index[b]
        n = min(len(Ts_reached[ka]), len(Ts_reached[kb]))
        distances.append(distance_characteristics((a, b), Tc[[ka, kb]],
                                                  np.stack([Ts_reached[ka][:n], Ts_reached[kb][:n]])))
    abc_ap = np.array([np.abs(p.AP_abc) for p in poses])
    abc_rp = np.array([p.RP_abc for p in poses])
    summary = {"AP_p_max_m": max(p.AP_p for p in poses), "RP_l_max_m": max(p.RP_l for p in poses),
               "AP_abc_max_rad": None if position_only else abc_ap.max(axis=0).tolist(),
               "RP_abc_max_rad": None if position_only else abc_rp.max(axis=0).tolist(),
               "AD_p_max_m": max((abs(d.AD_p) for d in distances), default=None),
               "RD_p_max_m": max((d.RD_p for d in distances), default=None)}
    return {"format": "robocal-iso9283/1", "standard": "ISO 9283:1998 pose and distance characteristics",
            "poses": [p.as_dict() for p in poses], "distances": [d.as_dict() for d in distances],
            "summary": summary}


def cube_poses(centre: npt.ArrayLike, side_m: float, R: npt.ArrayLike) -> tuple[tuple[str, ...], Array]:
    """The standard's five test poses in a cube of side `side_m` centred at `centre` (world axes): P1 the
    centre, P2-P5 on the diagonal plane through the edges C1-C2 and C7-C8, each at a tenth of that plane's
    diagonal from its corner; every pose with orientation R (3, 3). Returns the ids and (5, 4, 4)."""
    c = np.asarray(centre, dtype=np.float64)
    h = side_m / 2
    corners = c + h * np.array([[-1, -1, -1], [1, -1, -1], [1, 1, 1], [-1, 1, 1]], dtype=np.float64)
    # The plane's diagonal is side * sqrt(3); its corners are half of it from the centre, so a tenth of it
    # from a corner is a fifth of the way to the centre.
    p = np.vstack([c, corners + 0.2 * (c - corners)])
    return ("P1", "P2", "P3", "P4", "P5"), se3.make_transform(np.broadcast_to(np.asarray(R), (5, 3, 3)), p)


def grid_poses(centre: npt.ArrayLike, side_m: float, R: npt.ArrayLike, n: int) -> tuple[tuple[str, ...], Array]:
    """An extended test: k^3 >= n poses on a regular grid filling the cube's inner 80 %, orientation R."""
    k = max(2, int(np.ceil(n ** (1 / 3) - 1e-9)))
    axis = np.linspace(-0.4, 0.4, k) * side_m
    pts = np.asarray(centre, dtype=np.float64) + np.array(list(itertools.product(axis, axis, axis)))
    ids = tuple(f"G{i + 1:04d}" for i in range(len(pts)))
    return ids, se3.make_transform(np.broadcast_to(np.asarray(R), (len(pts), 3, 3)), pts)


def simulate_repeats(fk: Any, qs: npt.ArrayLike, cycles: int, rng: np.random.Generator, *,
                     joint_noise_rad: float = 0.0, backlash_rad: float = 0.0) -> Array:
    """Repeated visits of a robot to joint targets, as an ISO 9283 test makes them: (P, cycles, 4, 4).

    Each cycle visits the poses in order (the last one's joints start the next cycle); every joint lands
    with Gaussian noise of `joint_noise_rad` (the repeatability) and lags by half its backlash behind the
    direction it approached from (lost motion: a systematic offset per approach, which the pose accuracy
    shows).

    Args:
        fk: the true robot, a callable (N, n) joints -> (N, 4, 4) poses.
        qs: (P, n) commanded joints.
    """
    q = np.asarray(qs, dtype=np.float64)
    P = len(q)
    out = np.empty((P, cycles, 4, 4))
    previous = q[-1]
    for c in range(cycles):
        direction = np.sign(q - np.vstack([previous, q[:-1]]))
        reached = q - 0.5 * backlash_rad * direction + rng.normal(0.0, joint_noise_rad, q.shape)
        out[:, c] = fk(reached)
        previous = q[-1]
    return out


@dataclass(frozen=True, eq=False)
class IsoPlan:
    """ISO 9283 test poses for a robot.

    Attributes:
        ids: (P,) pose ids (P1..P5, or G0001.. for an extended test).
        Ts_world_tool: (P, 4, 4) the commanded poses, world frame.
        q: (P, n) the joints that reach them (the robot's inverse kinematics).
        centre: (3,) the cube's centre, m; side_m its side.
    """

    ids: tuple[str, ...]
    Ts_world_tool: Array
    q: Array
    centre: Array
    side_m: float


def plan_test(model: Any, configurations: Array, *, extended: int | None = None, max_side_m: float = 1.0) -> IsoPlan:
    """The standard's test cube in a robot's workspace and its five poses (or an extended grid of >= 100).

    The cube is centred on the median of the tool positions over the configurations (the region the robot
    works in), with the orientation of the configuration nearest that centre, and is the largest (to 1 %)
    whose eight corners and test poses the robot reaches in that orientation, within its joint limits.

    Args:
        model: the robot (a KinematicModel whose FK at its nominal parameters is T_world_tool).
        configurations: (M, n) configurations the robot works in (the cell's rows, or random ones).
        extended: the number of poses of an extended test (at least 100), or None for the standard's five.

    Raises:
        CalibrationError: no cube of at least 1 cm fits, or `extended` is below 100.
    """
    from calib.compensate._compensate import inverse_kinematics, nearest_seeds, seed_configurations
    from calib.compensate._solve import SolverOptions

    if extended is not None and extended < 100:
        raise CalibrationError(f"an extended ISO 9283 test has at least 100 poses, got {extended}")
    from calib.compensate._gradient import pose_weights, smallest_singular_value
    from calib.compensate._jacobian import manipulator_jacobian

    cfg = seed_configurations(model, configurations)
    # The centre: the best-conditioned of the configurations the robot works in (or of random ones), in the
    # middle of its workspace, far from the singular boundary and the base axis.
    work = np.asarray(configurations, dtype=np.float64).reshape(-1, model.n_joints)
    work = work if len(work) else cfg[:500]
    J, T = manipulator_jacobian(model, None, work)
    origin = model.shapes(model.nominal)[0][:3, 3]
    best = int(np.argmax(smallest_singular_value(J, pose_weights(np.linalg.norm(T[:, :3, 3] - origin, axis=1)))))
    centre, R = T[best, :3, 3], T[best, :3, :3]

    def poses(side: float) -> tuple[tuple[str, ...], Array]:
        return grid_poses(centre, side, R, extended) if extended else cube_poses(centre, side, R)

    def solve(Ts: Array, seeds: int = 8, iterations: int = 200) -> Any:
        return inverse_kinematics(model, Ts, nearest_seeds(model, cfg, Ts, seeds),
                                  options=SolverOptions(max_iterations=iterations))

    def fits(side: float) -> bool:
        corners = centre + side / 2 * np.array(list(itertools.product((-1, 1), repeat=3)), dtype=np.float64)
        Ts = np.concatenate([se3.make_transform(np.broadcast_to(R, (8, 3, 3)), corners),
                             cube_poses(centre, side, R)[1]])
        return bool(np.all(solve(Ts, 3, 100).status == "ok"))  # a quick test: the final poses get the full one

    lo, hi = 0.0, max_side_m
    if fits(hi):
        lo = hi
    for _ in range(7):
        if hi - lo <= 0.01 * hi:
            break
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if fits(mid) else (lo, mid)
    if lo < 0.01:
        raise CalibrationError("no ISO 9283 test cube of at least 1 cm fits the robot's workspace around the middle "
                               "of its configurations; check the cell's joint limits")
    ids, Ts = poses(lo)
    sol = solve(Ts)
    if not np.all(sol.status == "ok"):
        bad = [i for i, st in zip(ids, sol.status, strict=True) if st != "ok"]
        raise CalibrationError(f"ISO 9283 test poses {', '.join(bad[:5])} are not reachable in the cube of side "
                               f"{lo:.3f} m; use fewer extended poses")
    return IsoPlan(ids, Ts, sol.q, centre, lo)


def write_plan_csv(path: Any, plan: IsoPlan, joint_names: tuple[str, ...], joint_units: list[str],
                   length_unit: str) -> None:
    """The test poses as CSV: id, the joints (in `joint_units`, the cell's), x,y,z,qw,qx,qy,qz (world frame)."""

    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["id", *joint_names, "x", "y", "z", "qw", "qx", "qy", "qz"])
    quats = se3.quat_from_matrix(plan.Ts_world_tool)
    for i, pid in enumerate(plan.ids):
        joints = [float(from_si(np.array(v), u)) for v, u in zip(plan.q[i], joint_units, strict=True)]
        pos = from_si(plan.Ts_world_tool[i, :3, 3], length_unit)
        w.writerow([pid, *(repr(float(v)) for v in (*joints, *pos, *quats[i]))])
    write_text_atomic(path, out.getvalue())


def write_repeats_csv(path: Any, ids: tuple[str, ...], reached: Array, length_unit: str) -> None:
    """Repeated measurements as CSV: pose, cycle (1-based), x,y,z,qw,qx,qy,qz of the reached pose."""

    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["pose", "cycle", "x", "y", "z", "qw", "qx", "qy", "qz"])
    for k, pid in enumerate(ids):
        quats = se3.quat_from_matrix(reached[k])
        for c in range(reached.shape[1]):
            pos = from_si(reached[k, c, :3, 3], length_unit)
            w.writerow([pid, c + 1, *(repr(float(v)) for v in (*pos, *quats[c]))])
    write_text_atomic(path, out.getvalue())


def read_poses_csv(path: Any, key: str, length_unit: str) -> tuple[list[str], list[int], Array, bool]:
    """Rows of a plan (key "id") or a repeat file (key "pose", with "cycle"): ids, cycles (0 for a plan),
    (N, 4, 4) poses in SI, and whether the file has positions only.

    Raises:
        CellError: a missing column or a bad number, naming the file, row and column.
    """

    label = Path(path).name
    try:
        rows = list(csv.reader(Path(path).read_text(encoding="utf-8-sig").splitlines()))
    except OSError as exc:
        raise CellError(f"cannot be read ({exc.strerror or exc}); check the path", file=str(path)) from exc
    header = [h.strip() for h in rows[0]] if rows else []
    check_comma_separated(header, label)
    need = [key, *(["cycle"] if key == "pose" else []), "x", "y", "z"]
    missing = [c for c in need if c not in header]
    if missing:
        raise CellError(f"has no column {', '.join(missing)}; expected {','.join(need)}[,qw,qx,qy,qz]", file=label,
                        row=0)
    position_only = not all(c in header for c in ("qw", "qx", "qy", "qz"))
    col = {h: i for i, h in enumerate(header)}
    ids, cycles, Ts = [], [], []
    for r, record in enumerate(rows[1:], start=1):
        if not any(f.strip() for f in record):
            continue
        if len(record) != len(header):
            raise CellError(field_count_message(record, len(header)), file=label, row=r)
        values = {c: parse_number(record[col[c]].strip(), label, r, c, nan_hint="enter the measured value")
                  for c in ("x", "y", "z", *(() if position_only else ("qw", "qx", "qy", "qz")))}
        T = np.eye(4)
        T[:3, 3] = to_si(np.array([values["x"], values["y"], values["z"]]), length_unit)
        if not position_only:
            qv = np.array([values[c] for c in ("qw", "qx", "qy", "qz")])
            if not 0.999 < np.linalg.norm(qv) < 1.001:
                raise CellError("quaternion (qw, qx, qy, qz) is not of norm 1; check the four values", file=label,
                                row=r, column="qw")
            T[:3, :3] = se3.matrix_from_quat(qv)
        ids.append(record[col[key]].strip())
        cycles.append(int(parse_number(record[col["cycle"]].strip(), label, r, "cycle")) if key == "pose" else 0)
        Ts.append(T)
    if not ids:
        raise CellError("has no rows", file=label)
    return ids, cycles, np.array(Ts), position_only


def iso9283_from_files(plan_ids: tuple[str, ...], Ts_commanded: Array, repeat_ids: list[str],
                       Ts_reached: Array, position_only: bool) -> dict[str, Any]:
    """`iso9283` of a repeat file's rows grouped by pose id, in the plan's order.

    Raises:
        CalibrationError: a measured pose id the plan does not have, or a plan pose with fewer than 2 cycles.
    """
    unknown = sorted(set(repeat_ids) - set(plan_ids))
    if unknown:
        raise CalibrationError(f"the measurements name poses {', '.join(unknown[:5])} that the plan does not have; "
                               "give the plan the robot ran (--commanded PLAN.csv)")
    ids = np.array(repeat_ids)
    measured = [(i, Ts_reached[ids == i]) for i in plan_ids if np.any(ids == i)]
    index = {i: k for k, i in enumerate(plan_ids)}
    return iso9283(tuple(i for i, _ in measured), Ts_commanded[[index[i] for i, _ in measured]],
                   [m for _, m in measured], position_only=position_only)
