"""Simulated cells: a digital twin with known kinematic errors, base, tool and measurement noise.

The true cell is

    T_world_measured(q) = T_world_cell . T_model(p_true, q) . T_tool_marker

where T_model is a library robot's model (its own convention) at perturbed parameters, T_world_cell the
unknown placement of the measurement frame and T_tool_marker the unknown measured frame on the flange.
The cell's robot.urdf holds the nominal robot with its base_link at the model's frame 0, so a cell
carries no hint of the truth; truth.json records it, in the URDF structure the cell loads and in the
robot's own convention.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.errors import CalibrationError
from calib.models import KinematicModel, URDFModel, random_configurations, urdf_model_from_model
from calib.models._urdf import pose_vector
from calib.models.robots import robot
from calib.select._visibility import FixedCamera, PinholeCamera, ViewLimits, fixed_camera_visibility
from calib.sim._noise import NoiseModel

if TYPE_CHECKING:
    from calib.cell import Cell

Array = npt.NDArray[np.float64]


def perturb_parameters(model: KinematicModel, rng: np.random.Generator, *, length_m: float = 0.002,
                       angle_rad: float = 0.005) -> Array:
    """Nominal parameters plus U[-size, size] on each independent parameter (book line 6389).

    Lengths get `length_m`, angles and CPC direction components `angle_rad`; redundant parameters keep
    their nominal values, so the truth stays in the model's canonical form.
    """
    if length_m < 0 or angle_rad < 0:
        raise CalibrationError("perturbation sizes must be non-negative")
    p = np.array(model.nominal)
    for k, (unit, keep) in enumerate(zip(model.param_units, model.independent_mask(), strict=True)):
        if keep:
            p[k] += rng.uniform(-1.0, 1.0) * (length_m if unit == "m" else angle_rad)
    return model.normalized(p)


def random_placement(rng: np.random.Generator, *, translation_m: tuple[float, float, float] = (0.5, 0.5, 0.2),
                     tilt_rad: float = 0.05) -> Array:
    """A random world-to-cell placement: any heading, a small tilt, a translation within +-translation_m."""
    T = se3.rot_z(rng.uniform(-np.pi, np.pi)) @ se3.rot_x(rng.uniform(-tilt_rad, tilt_rad)) \
        @ se3.rot_y(rng.uniform(-tilt_rad, tilt_rad))
    T[:3, 3] = rng.uniform(-1.0, 1.0, 3) * np.asarray(translation_m)
    return T


def random_tool(rng: np.random.Generator, *, offset_m: float = 0.1, angle_rad: float = 0.5) -> Array:
    """A random measured frame on the flange: offset within +-offset_m per axis, rotation within angle_rad."""
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.uniform(-angle_rad, angle_rad, 3)).as_matrix()
    T[:3, 3] = rng.uniform(-offset_m, offset_m, 3)
    return T


#: The simulated stationary camera: field of view (horizontal, vertical), image size and image margin.
FIXED_CAMERA_FOV_DEG = (60.0, 45.0)
FIXED_CAMERA_IMAGE_PX = (1280, 1024)
FIXED_CAMERA_MARGIN_PX = 20.0


def fixed_camera_placement(model: KinematicModel, T_world_cell: Array, rng: np.random.Generator, *,
                           fov_deg: tuple[float, float] = FIXED_CAMERA_FOV_DEG, samples: int = 500,
                           in_view: float = 0.9) -> Array:
    """T_world_camera of a stationary camera that sees the robot's workspace: on the far side of the
    cell from the workbench's default viewpoint (world direction (-1, 0.8, 0.6), above the robot), so
    that the default view shows the robot in front of the camera, looking at the middle of the reachable
    tool positions from about as far as the fraction `in_view` of them (nine in ten by default) need to fall
    inside the narrower half-angle."""
    q = random_configurations(model, samples, rng)
    P = (T_world_cell @ model.fk(None, q))[:, :3, 3]  # model.fk includes the model's own BASE
    centre = P.mean(axis=0)
    radius = float(np.quantile(np.linalg.norm(P - centre, axis=1), in_view))
    up = T_world_cell[:3, 2]  # the floor's normal (a model's frame 0 may point down, as the SCARA's)
    away = np.array([-1.0, 0.8, 0.6]) / np.linalg.norm([-1.0, 0.8, 0.6])
    distance = radius / np.tan(np.radians(min(fov_deg)) / 2)
    z = -away  # the optical axis, from the camera to the workspace
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])  # x right, y down, z forward (OpenCV)
    T[:3, 3] = centre + distance * away
    return T


def _surveyed(T: Array, rng: np.random.Generator, *, position_m: float = 0.005, angle_rad: float = 0.005) -> Array:
    """T as a floor survey gives it: a few mm and mrad off (the planning's base placement)."""
    E = se3.rot_z(rng.uniform(-angle_rad, angle_rad)) @ se3.rot_y(rng.uniform(-angle_rad, angle_rad)) \
        @ se3.rot_x(rng.uniform(-angle_rad, angle_rad))
    E[:3, 3] = rng.uniform(-position_m, position_m, 3)
    return T @ E


def grid_configurations(model: KinematicModel, steps: int | npt.ArrayLike) -> Array:
    """All combinations of `steps` evenly spaced readings per joint within the limits: (steps^n, n)."""
    counts = np.broadcast_to(np.asarray(steps, dtype=int), (model.n_joints,))
    if np.any(counts < 1):
        raise CalibrationError("a grid needs at least one value per joint")
    axes = [np.linspace(lo, hi, c) if c > 1 else np.array([(lo + hi) / 2])
            for (lo, hi), c in zip(model.joint_limits, counts, strict=True)]
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.reshape(-1) for m in mesh], axis=-1)


@dataclass(frozen=True, eq=False)
class SimulatedCell:
    """A simulated cell before it is written to disk.

    Attributes:
        name: the cell's display name.
        robot_key: the robot library key.
        model: the robot's nominal model, in its own convention.
        true_params: (n_params,) the true parameters of `model`.
        T_world_cell: (4, 4) placement of the model's world frame in the measurement frame.
        T_tool_marker: (4, 4) the measured frame in the model's tool frame.
        kind: "pose", "position" or "points".
        ids: row ids.
        splits: "calibration", "verification" or "candidate" per row.
        q: (N, n) joint readings, SI.
        Ts_world_measured: (N, 4, 4) noisy measured poses (NaN for candidate rows).
        noise: the noise model applied.
        seed: the seed the cell was made with, for the manifest.
    """

    name: str
    robot_key: str
    model: KinematicModel
    true_params: Array
    T_world_cell: Array
    T_tool_marker: Array
    kind: Literal["pose", "position", "points"]
    ids: tuple[str, ...]
    splits: tuple[str, ...]
    q: Array
    Ts_world_measured: Array
    noise: NoiseModel
    seed: int | None
    perturbation: dict[str, float | str] = field(default_factory=dict)
    tool_points: Array | None = None
    points_measured: Array | None = None
    planning: dict[str, Any] | None = None

    def true_cell_model(self, cell_structure: URDFModel) -> Array:
        """The true parameters in the URDF structure that the cell's robot.urdf loads as.

        The cell's base_link sits at the model's frame 0, so its BASE is T_world_cell S_0(p_true); the
        joints follow the true shapes and the TOOL absorbs the marker.
        """
        true_urdf = urdf_model_from_model(self.model, self.true_params)
        S = self.model.shapes(self.true_params)
        p = np.array(true_urdf.nominal)
        p[0:6] = pose_vector(self.T_world_cell @ S[0])
        p[-6:] = pose_vector(S[-1] @ self.T_tool_marker)
        if p.shape != cell_structure.nominal.shape:
            raise AssertionError("cell URDF structure does not match the simulated model")
        return p


def true_robot(robot_key: str, errors: Literal["random", "book"], rng: np.random.Generator, *, length_m: float,
               angle_rad: float) -> tuple[KinematicModel, Array, dict[str, float | str]]:
    """A library robot's nominal model, its true parameters (`perturb_parameters`, or the book's "actual"
    table) and the perturbation as truth.json records it."""
    entry = robot(robot_key)
    model = entry.nominal()
    if errors == "book":
        if entry.actual is None:
            raise CalibrationError(f"robot {robot_key!r} has no 'actual' table in the book; use errors='random'")
        return model, entry.actual().nominal, {"source": entry.source}
    return model, perturb_parameters(model, rng, length_m=length_m, angle_rad=angle_rad), \
        {"length_m": length_m, "angle_rad": angle_rad}


#: The known points of a simulated "points" measurement: a marker plate of three non-collinear dots, m.
DEFAULT_TOOL_POINTS = np.array([[0.0, 0.0, 0.0], [0.06, 0.0, 0.0], [0.0, 0.04, 0.02]])


def simulate(robot_key: str, *, n_calibration: int, n_verification: int, n_candidates: int,
             noise: NoiseModel, rng: np.random.Generator, kind: Literal["pose", "position", "points"] = "pose",
             errors: Literal["random", "book"] = "random", length_m: float = 0.002, angle_rad: float = 0.005,
             camera: Literal["none", "fixed"] = "none", seed: int | None = None) -> SimulatedCell:
    """Simulate a cell for a library robot.

    Args:
        robot_key: a key of `calib.models.robots.ROBOTS`.
        n_calibration, n_verification, n_candidates: rows of each split; candidates carry no measurement.
        noise: measurement noise.
        rng: the random generator (configurations, errors, placement, noise).
        kind: "pose" (full 6-D pose), "position" (the measured point only) or "points" (the three known
            points of DEFAULT_TOOL_POINTS on the measured frame, each measured with position noise).
        errors: "random" perturbs the nominal by U[+-length_m] and U[+-angle_rad]; "book" uses the book's
            "actual" table where the robot has one (PUMA 560: Table 6.6.2).
        camera: "fixed" measures with a stationary camera (`fixed_camera_placement`) that must see the
            measured frame's origin, `FIXED_CAMERA_MARGIN_PX` inside the image: measured rows are drawn
            among such configurations, candidates are not (the planning's fixed-camera filter sorts
            them), and the cell gets a cell.json "planning" block with the camera and a surveyed base.
    """
    for label, count in (("calibration", n_calibration), ("verification", n_verification),
                         ("candidate", n_candidates)):
        if count < 0:
            raise CalibrationError(f"the number of {label} rows must be non-negative, got {count}")
    if n_calibration + n_verification + n_candidates == 0:
        raise CalibrationError("a cell needs at least one row")
    if kind not in ("pose", "position", "points"):
        raise CalibrationError(f"simulated measurements are 'pose', 'position' or 'points', got {kind!r}")
    if camera not in ("none", "fixed"):
        raise CalibrationError(f"the simulated camera is 'none' or 'fixed', got {camera!r}")
    model, true_params, perturbation = true_robot(robot_key, errors, rng, length_m=length_m, angle_rad=angle_rad)
    entry = robot(robot_key)
    T_world_cell = random_placement(rng)
    T_tool_marker = random_tool(rng)

    n_total = n_calibration + n_verification + n_candidates
    n_measured = n_calibration + n_verification
    planning = None
    if camera == "fixed":
        T_world_camera = fixed_camera_placement(model, T_world_cell, rng)
        view = FixedCamera(T_world_camera, PinholeCamera.from_fov(FIXED_CAMERA_FOV_DEG, *FIXED_CAMERA_IMAGE_PX),
                           np.eye(4), (0.0, 0.0), ViewLimits(margin_px=FIXED_CAMERA_MARGIN_PX, max_obliquity_rad=None))
        q_measured = _visible_configurations(model, true_params, T_world_cell, T_tool_marker, view, n_measured, rng)
        q = np.vstack([q_measured, random_configurations(model, n_candidates, rng)])
        planning = {
            # The cell URDF's base_link is the model's frame 0 (`true_cell_model`).
            "T_world_base": _surveyed(T_world_cell @ model.shapes(model.nominal)[0], rng).tolist(),
            "fixed_camera": {"T_world_camera": T_world_camera.tolist(), "fov_deg": list(FIXED_CAMERA_FOV_DEG),
                             "image_size_px": list(FIXED_CAMERA_IMAGE_PX), "margin_px": FIXED_CAMERA_MARGIN_PX},
        }
    else:
        q = random_configurations(model, n_total, rng)
    splits = ("calibration",) * n_calibration + ("verification",) * n_verification + ("candidate",) * n_candidates
    ids = tuple(f"{s[:3]}{i:04d}" for i, s in enumerate(splits))
    Ts = T_world_cell @ model.fk(true_params, q) @ T_tool_marker
    measured = np.array(Ts)
    rows = np.array([s != "candidate" for s in splits])
    if rows.any() and kind == "pose":
        measured[rows] = noise.apply_to_poses(Ts[rows], rng)
    elif rows.any() and kind == "position":
        measured[rows, :3, 3] = noise.apply_to_points(Ts[rows, :3, 3], rng)
    measured[~rows] = np.nan
    tool_points = points = None
    if kind == "points":
        tool_points = DEFAULT_TOOL_POINTS
        points = np.full((n_total, len(tool_points), 3), np.nan)
        exact = np.einsum("nij,kj->nki", Ts[rows, :3, :3], tool_points) + Ts[rows, None, :3, 3]
        points[rows] = noise.apply_to_points(exact.reshape(-1, 3), rng).reshape(exact.shape)
        measured[rows, :3, 3] = points[rows, 0]
    name = f"{entry.title}, simulated ({kind}, noise {noise.name})"
    return SimulatedCell(name=name, robot_key=robot_key, model=model, true_params=true_params,
                         T_world_cell=T_world_cell, T_tool_marker=T_tool_marker, kind=kind, ids=ids,
                         splits=splits, q=q, Ts_world_measured=measured, noise=noise, seed=seed,
                         perturbation=perturbation, tool_points=tool_points, points_measured=points,
                         planning=planning)


def _visible_configurations(model: KinematicModel, true_params: Array, T_world_cell: Array, T_tool_marker: Array,
                            view: FixedCamera, n: int, rng: np.random.Generator) -> Array:
    """n random configurations whose true measured frame the stationary camera sees."""
    found: list[Array] = []
    count, drawn = 0, 0
    while count < n:
        q = random_configurations(model, max(2 * (n - count), 16), rng)
        drawn += len(q)
        seen = fixed_camera_visibility(view, T_world_cell @ model.fk(true_params, q) @ T_tool_marker)["visible"]
        found.append(q[seen])
        count += int(seen.sum())
        if drawn > 1000 * max(n, 1) and count < n:
            raise CalibrationError("the simulated fixed camera sees almost none of the workspace; use camera='none'")
    return np.vstack(found)[:n] if found else np.zeros((0, model.n_joints))


def _stated_noise(sim: SimulatedCell) -> dict[str, float | str]:
    """The measurement noise as a sensor data sheet would state it: standard deviations per component."""
    return {"position_m": sim.noise.position_std_m or 1e-6, "orientation_rad": sim.noise.orientation_std_rad or 1e-6,
            "note": f"standard deviations of the simulated noise ({sim.noise.name}); a noise-free cell states 1e-6"}


def simulated_cell_files(sim: SimulatedCell) -> tuple[str, dict[str, Any]]:
    """The robot.urdf text (the nominal robot, primitive geometry) and the truth.json contents of `sim`.

    truth.json holds the true parameters in the URDF joint-origin structure the cell loads as
    (`model`), the robot's own convention (`robot_model`, with `nominal_robot_model` beside it), the
    placement and tool, the perturbation and the noise, so later tests can score any identification.
    """
    from calib.models import model_to_dict, urdf_from_model, urdf_model_from_urdf

    urdf_text = urdf_from_model(sim.model, name=sim.robot_key)
    structure = urdf_model_from_urdf(urdf_text, "base_link", "tool0")
    truth = {
        "format": "robocal-truth/1",
        "robot": sim.robot_key,
        "model": model_to_dict(structure, sim.true_cell_model(structure)),
        "robot_model": model_to_dict(sim.model, sim.true_params),
        "nominal_robot_model": model_to_dict(sim.model),
        "T_world_cell": sim.T_world_cell.tolist(),
        "T_tool_marker": sim.T_tool_marker.tolist(),
        "perturbation": sim.perturbation,
        "noise": {"preset": sim.noise.name, "position_m": sim.noise.position_m,
                  "orientation_rad": sim.noise.orientation_rad, "distribution": sim.noise.distribution,
                  "position_std_m": sim.noise.position_std_m, "orientation_std_rad": sim.noise.orientation_std_rad},
        "seed": sim.seed,
    }
    return urdf_text, truth


def write_simulated_cell(sim: SimulatedCell, out_dir: str | Path, *, length_unit: str = "m",
                         angle_unit: str = "rad") -> Cell:
    """Write `sim` as a robocal-cell/1 directory with robot.urdf and truth.json (`simulated_cell_files`)."""
    from calib.cell import new_cell, save_cell

    urdf_text, truth = simulated_cell_files(sim)
    Ts = sim.Ts_world_measured
    quats = np.full((len(sim.ids), 4), np.nan)
    measured = ~np.isnan(Ts[:, 0, 0])
    if sim.kind == "pose" and measured.any():
        quats[measured] = se3.quat_from_matrix(Ts[measured])
    cell = new_cell(name=sim.name, kind=sim.kind, q=sim.q, positions=Ts[:, :3, 3],
                    quaternions=quats if sim.kind == "pose" else None, ids=sim.ids, splits=sim.splits,
                    urdf=urdf_text, length_unit=length_unit, angle_unit=angle_unit,  # type: ignore[arg-type]
                    truth=truth, config={"measurement": {"noise": _stated_noise(sim)},
                                         **({"planning": sim.planning} if sim.planning else {})},
                    points=sim.points_measured, tool_points=sim.tool_points)
    return save_cell(cell, out_dir)
