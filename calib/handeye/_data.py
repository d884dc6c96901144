"""Hand/eye data: paired flange and camera poses, the two setups, and the pose-list CSV (DESIGN.md 4a).

Both setups reduce to the book's chapter 10 form A_i X = Y B_i with A_i = T_base_flange_i (the robot):

- eye-in-hand (camera on the flange, target fixed): T_base_flange_i T_flange_camera = T_base_target T_target_camera_i,
  so X = T_flange_camera, Y = T_base_target, B_i = T_target_camera_i (the inverse of the camera's view);
- eye-to-hand (camera fixed, target on the flange): T_base_flange_i T_flange_target = T_base_camera T_camera_target_i,
  so X = T_flange_target, Y = T_base_camera, B_i = T_camera_target_i.

Both sides of each equation are T_base_camera or T_base_target, so the inner frame names cancel (STYLE.md 6.1).
Relative motions between poses i and j give chapter 8's A X = X B: A = T_flange_i_flange_j = A_i^-1 A_j and
B = B_i^-1 B_j (eye-in-hand: T_camera_i_camera_j).
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.errors import CalibrationError, CellError
from calib.io import check_comma_separated, field_count_message, parse_number, write_text_atomic

Array = npt.NDArray[np.float64]

#: The setups and the frame names of their unknowns (X, the hand side; Y, the base side).
SETUPS: dict[str, tuple[str, str]] = {
    "eye-in-hand": ("T_flange_camera", "T_base_target"),
    "eye-to-hand": ("T_flange_target", "T_base_camera"),
}
POSE_COLUMNS = ("x", "y", "z", "qw", "qx", "qy", "qz")
CAMERA_COLUMNS = tuple(f"cam_{c}" for c in POSE_COLUMNS)
#: A pose-list coordinate beyond this (m) belongs to no robot cell: a unit mix-up.
MAX_COORDINATE_M = 1000.0


class HandEyeError(CalibrationError, ValueError):
    """Hand/eye input that cannot be solved: bad files, unknown setups or methods, degenerate motions."""


@dataclass(frozen=True)
class HandEyeData:
    """Paired robot and camera poses, matched by id.

    Attributes:
        ids: (N,) the pose ids.
        Ts_base_flange: (N, 4, 4) T_base_flange_i, the robot's flange poses.
        Ts_camera_target: (N, 4, 4) T_camera_target_i, the camera's view of the target (as solvePnP gives it).
        camera_covariances: (N, 6, 6) or None: covariance of each T_camera_target_i as a perturbation
            [dp; dtheta] in the camera frame (calib.camera.PoseEstimate's convention), m and rad.
    """

    ids: tuple[str, ...]
    Ts_base_flange: Array
    Ts_camera_target: Array
    camera_covariances: Array | None = None

    def __post_init__(self) -> None:
        n = len(self.ids)
        assert self.Ts_base_flange.shape == (n, 4, 4) and self.Ts_camera_target.shape == (n, 4, 4)
        assert self.camera_covariances is None or self.camera_covariances.shape == (n, 6, 6)

    @property
    def n(self) -> int:
        return len(self.ids)

    def subset(self, index: npt.ArrayLike) -> HandEyeData:
        """The poses at `index` (an integer array), in that order."""
        k = np.asarray(index, dtype=int)
        cov = None if self.camera_covariances is None else self.camera_covariances[k]
        return HandEyeData(tuple(self.ids[i] for i in k), self.Ts_base_flange[k], self.Ts_camera_target[k], cov)


def check_setup(setup: str) -> tuple[str, str]:
    """The (X, Y) frame names of `setup`; raises HandEyeError naming the choices."""
    if setup not in SETUPS:
        raise HandEyeError(f"unknown setup {setup!r}; use eye-in-hand (camera on the flange) or eye-to-hand "
                           "(camera fixed, target on the flange)")
    return SETUPS[setup]


def ab_from_setup(data: HandEyeData, setup: str) -> tuple[Array, Array]:
    """(A, B): (N, 4, 4) each, so that A_i X = Y B_i with X, Y the setup's unknowns (module docstring)."""
    check_setup(setup)
    B = se3.inverse(data.Ts_camera_target) if setup == "eye-in-hand" else data.Ts_camera_target
    return data.Ts_base_flange, B


def covariances_of_b(data: HandEyeData, setup: str) -> Array | None:
    """(N, 6, 6) covariance of B_i in the frame of its left index (base side of Y), or None."""
    if data.camera_covariances is None:
        return None
    if setup == "eye-to-hand":
        return data.camera_covariances
    out = np.empty_like(data.camera_covariances)
    for i, (T, C) in enumerate(zip(data.Ts_camera_target, data.camera_covariances, strict=True)):
        J = inverse_perturbation_jacobian(T)
        out[i] = J @ C @ J.T
    return out


def inverse_perturbation_jacobian(T_a_b: Array) -> Array:
    """(6, 6) d xi(T_b_a) / d xi(T_a_b) for the perturbation [dp; dtheta] (p' = p + dp, R' = exp(dtheta) R)."""
    R, p = T_a_b[:3, :3], T_a_b[:3, 3]
    J = np.zeros((6, 6))
    J[:3, :3] = -R.T
    J[:3, 3:] = -R.T @ se3.skew(p)
    J[3:, 3:] = -R.T
    return J


def read_pose_csv(path: str | Path) -> HandEyeData:
    """Read a hand/eye pose list: `id`, x,y,z,qw,qx,qy,qz (T_base_flange) and cam_x..cam_qz (T_camera_target).

    Metres; quaternions (w, x, y, z), normalised when off 1 by less than 1e-3.

    Raises:
        CellError: naming the file, row and column of what is wrong.
    """
    path = Path(path)
    label = path.name
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise CellError("no such file; give the pose list CSV (id, x..qz, cam_x..cam_qz)", file=str(path)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CellError(f"cannot read the file ({exc})", file=label) from None
    rows = list(csv.reader(io.StringIO(text)))
    if not rows:
        raise CellError("the file is empty; expected a header id,x,y,z,qw,qx,qy,qz,cam_x,...,cam_qz", file=label)
    header = [h.strip() for h in rows[0]]
    check_comma_separated(header, label)
    missing = [c for c in ("id", *POSE_COLUMNS, *CAMERA_COLUMNS) if c not in header]
    if missing:
        raise CellError(f"missing column(s) {', '.join(missing)}; a hand/eye pose list has id, x,y,z,qw,qx,qy,qz "
                        "(T_base_flange) and cam_x,...,cam_qz (T_camera_target)", file=label, row=0)
    col = {name: header.index(name) for name in header}
    ids: list[str] = []
    flange: list[Array] = []
    camera: list[Array] = []
    for r, record in enumerate(rows[1:], start=1):
        if not any(f.strip() for f in record):
            continue
        if len(record) != len(header):
            raise CellError(field_count_message(record, len(header)), file=label, row=r)
        pid = record[col["id"]].strip()
        if not pid:
            raise CellError("empty id; every row needs the id that pairs its flange and camera poses",
                            file=label, row=r, column="id")
        if pid in ids:
            raise CellError(f"id {pid!r} appears twice (rows pair by id); give each pose its own id",
                            file=label, row=r, column="id")
        ids.append(pid)
        flange.append(_pose(record, col, POSE_COLUMNS, label, r))
        camera.append(_pose(record, col, CAMERA_COLUMNS, label, r))
    if not ids:
        raise CellError("no pose rows under the header", file=label)
    return HandEyeData(tuple(ids), np.array(flange), np.array(camera))


def _pose(record: list[str], col: dict[str, int], names: tuple[str, ...], label: str, row: int) -> Array:
    v = [parse_number(record[col[n]].strip(), label, row, n, nan_hint="give the measured pose") for n in names]
    for n, x in zip(names[:3], v[:3], strict=True):
        if abs(x) > MAX_COORDINATE_M:
            raise CellError(f"{x} m is beyond any robot cell; the pose list is in metres (was it written in mm?)",
                            file=label, row=row, column=n)
    q = np.array(v[3:])
    norm = float(np.linalg.norm(q))
    if not math.isfinite(norm) or abs(norm - 1.0) > 1e-3:
        raise CellError(f"quaternion norm {norm:.6g} is not 1; give a unit quaternion (w, x, y, z)",
                        file=label, row=row, column=names[3])
    return se3.transform_from_pq(v[:3], q / norm)


def write_pose_csv(path: str | Path, data: HandEyeData) -> None:
    """Write `data` as a pose list (the format read_pose_csv reads), full float64 precision, atomically."""
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["id", *POSE_COLUMNS, *CAMERA_COLUMNS])
    for pid, F, C in zip(data.ids, data.Ts_base_flange, data.Ts_camera_target, strict=True):
        row = [*F[:3, 3], *se3.quat_from_matrix(F), *C[:3, 3], *se3.quat_from_matrix(C)]
        w.writerow([pid, *(repr(float(x)) for x in row)])
    write_text_atomic(path, out.getvalue())


def pair_by_id(flange: dict[str, Array], camera: dict[str, Array]) -> HandEyeData:
    """Pair T_base_flange and T_camera_target poses given by id (never by order); ids in only one are refused."""
    only_f = sorted(set(flange) - set(camera))
    only_c = sorted(set(camera) - set(flange))
    if only_f or only_c:
        raise HandEyeError(f"poses do not pair by id: flange only {only_f}, camera only {only_c}; give both poses "
                           "of every id")
    ids = tuple(sorted(flange))
    return HandEyeData(ids, np.array([flange[i] for i in ids]), np.array([camera[i] for i in ids]))
