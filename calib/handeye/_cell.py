"""Hand/eye data from a cell (DESIGN.md 4 and 4a): the flange poses from the robot model at each row's joints,
the camera poses from the cell's measurements.

Camera poses T_camera_target, by the cell's measurement:

- an image cell: PnP of each row's image with the cell's camera.json and board.json
  (calib.camera.measure_image_cell), each pose with its 6x6 covariance from the corner noise. Rows whose board
  is not found, or whose points fix no pose, are left out and reported.
- a pose cell: its measured poses T_world_measured. With the camera on the hand (the world is the target's
  frame, the measured frame the camera's) a pose is T_target_camera and is inverted; with the camera fixed
  (the world is the camera's frame, the measured frame the target's) it is T_camera_target as it stands. The
  rows' covariances (cov_ columns, as a measured image cell writes them) are carried along.

The mount (measurement.mount of an image cell, measurement.measured_from.mount of a measured one) fixes the
setup: hand -> eye-in-hand, fixed -> eye-to-hand. A pose cell that does not say needs the setup given.

Flange poses T_base_flange: the nominal robot's forward kinematics (base link to tool link), or the robot an
identification result describes, seen in the nominal robot's base and flange frames (`flange_poses`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.errors import CalibrationError
from calib.handeye._axyb import book_linear_axyb
from calib.handeye._data import HandEyeData, HandEyeError, check_setup, inverse_perturbation_jacobian

if TYPE_CHECKING:
    from calib.cell import Cell

Array = npt.NDArray[np.float64]

#: The setup each mount implies.
SETUP_OF_MOUNT = {"hand": "eye-in-hand", "fixed": "eye-to-hand"}
#: Two descriptions of one robot must agree to this (m, rad) once registered (frames_between): it is exact
#: arithmetic on the same kinematics, so anything larger means another robot.
REGISTRATION_TOL = 1e-7


@dataclass(frozen=True)
class LeftOutRow:
    """A cell row that gave no hand/eye pose pair, and why."""

    id: str
    reason: str


@dataclass(frozen=True, eq=False)
class CellHandEye:
    """The hand/eye data of a cell.

    Attributes:
        data: the pose pairs (ids are the cell's row ids), with the camera covariances where the cell has them.
        setup: eye-in-hand or eye-to-hand.
        mount: the cell's mount ("hand" or "fixed"), or None when the cell does not say.
        left_out: measured rows that gave no pair (board not found, excluded by weight 0), with the reason.
        camera_source, flange_source: where the camera and flange poses came from, in words.
    """

    data: HandEyeData
    setup: str
    mount: str | None
    left_out: tuple[LeftOutRow, ...]
    camera_source: str
    flange_source: str

    def to_json(self) -> dict[str, Any]:
        """The "source" block of handeye.json."""
        return {"mount": self.mount, "camera_poses": self.camera_source, "flange_poses": self.flange_source,
                "n_pairs": self.data.n, "left_out": [{"id": r.id, "reason": r.reason} for r in self.left_out]}


def cell_mount(cell: Cell) -> str | None:
    """"hand" or "fixed" from cell.json (measurement.mount, or measurement.measured_from.mount), or None."""
    spec = cell.config.get("measurement") or {}
    mount = spec.get("mount") if cell.kind == "image" else (spec.get("measured_from") or {}).get("mount")
    return mount if mount in SETUP_OF_MOUNT else None


def setup_for_cell(cell: Cell, setup: str | None) -> str:
    """The cell's setup: from its mount, or `setup` where the cell does not say.

    Raises:
        HandEyeError: `setup` contradicts the mount; neither gives one; an unknown setup.
    """
    mount = cell_mount(cell)
    if setup is not None:
        check_setup(setup)
    if mount is None:
        if setup is None:
            raise HandEyeError("the cell does not say where the camera is (no measurement.mount); give the setup: "
                               "eye-in-hand (camera on the flange) or eye-to-hand (camera fixed)")
        return setup
    implied = SETUP_OF_MOUNT[mount]
    if setup is not None and setup != implied:
        where = "on the flange, watching a fixed target" if mount == "hand" else \
            "fixed, watching a target on the flange"
        raise HandEyeError(f"the cell's camera is {where} (measurement.mount {mount!r}), which is {implied}, not "
                           f"{setup}; omit the setup or correct measurement.mount in cell.json")
    return implied


def flange_poses(cell: Cell, result: dict[str, Any] | None = None) -> tuple[Array, str]:
    """(N, 4, 4) T_base_flange at every row's joints, and where it came from in words.

    Without `result`, the nominal robot's forward kinematics (the cell's base link to its tool link). With an
    identification result of this (pose) cell (the dict `robocal identify --out` writes), the identified robot
    in the nominal robot's base and flange frames: T_base_flange(q) = B^-1 T_world_measured(q) T^-1, where B
    (T_world_base) and T (T_flange_measured) register the nominal robot in the result's "before" fit
    (nominal_world_parameters: B F(q) T for the nominal F, solved exactly from the rows as A X = Y B).

    Raises:
        CalibrationError: the result is not an identification of this cell's robot.
    """
    F = cell.robot_model().fk(None, cell.q)
    if result is None:
        return F, "nominal robot model"
    from calib.identify import nominal_model

    convention = str(result.get("model", "auto"))
    used = (result.get("data") or {}).get("calibration_ids")
    basis = cell
    if isinstance(used, list) and set(map(str, used)) <= set(cell.ids):
        # the nominal TOOL placement follows the calibration rows the result was identified from
        basis = cell.with_rows(np.sort(np.concatenate([cell.rows_of([str(i) for i in used]),
                                                       cell.indices("verification")])))
    model, _ = nominal_model(basis, convention)
    entries = result.get("parameters") or []
    try:
        names = [p["name"] for p in entries]
        identified = np.array([float(p["identified_world"]) for p in entries])
        before = np.array(result["nominal_world_parameters"], dtype=np.float64)
    except (KeyError, TypeError, ValueError):
        raise CalibrationError("the identification result lacks the world-frame parameters (identified_world, "
                               "nominal_world_parameters); identify the cell again with this version") from None
    if names != list(model.param_names) or before.shape != identified.shape:
        raise CalibrationError(f"the identification result is not of this cell's robot in the {convention} model; "
                               "give the result of identifying this cell")
    frames = frames_between(model.fk(before, cell.q), F)
    if frames is None:
        raise CalibrationError("the identification result's nominal robot is not this cell's robot (its 'before' "
                               "poses are no rigid registration of the cell's nominal kinematics); give the result "
                               "of identifying this cell")
    B, T = frames
    return se3.inverse(B) @ model.fk(identified, cell.q) @ se3.inverse(T), "identified robot model (from the result)"


def frames_between(G: Array, F: Array) -> tuple[Array, Array] | None:
    """(P, Q) (4, 4) each with G_i = P F_i Q for every i, to REGISTRATION_TOL: one robot described in two pairs
    of base and tool frames (G, F: (N, 4, 4) at the same joints), or None when no such pair fits.

    G_i = P F_i Q is A_i X = Y B_i with A_i = G_i, X = Q^-1, Y = P, B_i = F_i: noise-free, so the book's closed
    form is exact (given motions about non-parallel axes, as every calibration has).
    """
    Q_inv, P = book_linear_axyb(G, F)
    if not np.all(np.abs(se3.pose_error(G @ Q_inv, P @ F)) < REGISTRATION_TOL):
        return None
    return P, se3.inverse(Q_inv)


def hand_eye_data_from_cell(cell: Cell, *, setup: str | None = None, result: dict[str, Any] | None = None,
                            Ts_base_flange: Array | None = None) -> CellHandEye:
    """The hand/eye pose pairs of a cell's measured rows (calibration and verification rows, weight > 0).

    Args:
        cell: an image cell (mount hand or fixed) or a pose cell.
        setup: eye-in-hand or eye-to-hand; None takes it from the mount (module docstring).
        result: an identification result of the cell (of its measured pose cell, for an image cell): the flange
            poses are then the identified robot's (`flange_poses`); None: the nominal robot's.
        Ts_base_flange: (N, 4, 4) T_base_flange per cell row from a robot known otherwise (a simulation's
            truth), instead of either.

    Raises:
        HandEyeError: not an image or pose cell; the setup contradicts the mount or is missing.
        MeasurementError: the image cell cannot be measured (calib.camera.measure_image_cell).
        CalibrationError: `result` is not an identification of this cell (`flange_poses`).
    """
    setup = setup_for_cell(cell, setup)
    left_out: list[LeftOutRow] = []
    if cell.kind == "image":
        from calib.camera import measure_image_cell

        measured = measure_image_cell(cell)
        left_out += [LeftOutRow(r.id, f"{r.status}: {r.message}") for r in measured.failed]
        poses = measured.cell
        camera_source = ("PnP of each image with camera.json and board.json, covariance from the corner noise")
    elif cell.kind == "pose":
        poses = cell
        camera_source = "the cell's measured poses"
    else:
        raise HandEyeError(f"a {cell.kind} cell has no camera poses; hand/eye needs an image cell or a pose cell")
    keep = poses.measured & (poses.splits_array != "candidate")
    excluded = keep & (poses.weights == 0)
    left_out += [LeftOutRow(poses.ids[i], "excluded (weight 0)") for i in np.flatnonzero(excluded)]
    rows = np.flatnonzero(keep & ~excluded)
    if not len(rows):
        raise HandEyeError("the cell has no measured calibration or verification rows to pair; measure some first")
    if Ts_base_flange is None:
        Ts_base_flange, flange_source = flange_poses(poses, result)
    else:
        assert Ts_base_flange.shape == (len(cell), 4, 4)
        Ts_base_flange, flange_source = Ts_base_flange[cell.rows_of(poses.ids)], "given flange poses"
    T_world_measured = poses.Ts_world_measured()[rows]
    cov = None if poses.covariances is None else np.array(poses.covariances[rows])
    if setup == "eye-in-hand":
        # world = target, measured = camera: the pose is T_target_camera; its covariance is in the target frame.
        Ts_camera_target = se3.inverse(T_world_measured)
        if cov is not None:
            for k, T in enumerate(T_world_measured):
                J = inverse_perturbation_jacobian(T)
                cov[k] = J @ cov[k] @ J.T
        camera_source += " (T_target_camera, inverted to T_camera_target)"
    else:
        Ts_camera_target = T_world_measured
        camera_source += " (T_camera_target as measured)"
    data = HandEyeData(tuple(poses.ids[i] for i in rows), np.array(Ts_base_flange[rows]), Ts_camera_target, cov)
    return CellHandEye(data, setup, cell_mount(cell), tuple(left_out), camera_source, flange_source)
