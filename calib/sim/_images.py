"""Simulated image cells (DESIGN.md 4a): the digital twin's camera and board, each row rendered as an image.

Two mounts, with the frames DESIGN.md 4a fixes:

- "hand": a camera rides on the flange (`HAND_CAMERA_MOUNT`, beside the tool and looking along it) and a
  board is fixed in the workspace where the camera sees it. The world frame is the board's and the measured
  frame the camera's: a row's pose is T_board_camera.
- "fixed": a stationary camera (placed as `fixed_camera_placement` places the pose cells' camera) watches a
  board on the flange (`FIXED_BOARD_MOUNT`, centred on the flange axis, its printed face outwards). The world
  frame is the camera's and the measured frame the board's: a row's pose is T_camera_board.

Measured rows are random configurations in which the whole board is in the image with a margin, not more
oblique than `MAX_OBLIQUITY_DEG` and at a distance where a square spans at least `MIN_SQUARE_PX` pixels
(calib.select._visibility, the planning's own checks); candidates are random configurations. Each measured
row is rendered by calib.camera.render with mild blur and noise (`RenderOptions`) and written as a PNG; the
poses themselves carry no noise (the images do), so truth.json's noise is zero and its twin gives the exact
poses in the mount's frames.

A stereo rig (`stereo=True`, `robocal simulate --measure images --stereo`) adds a second camera (`second_camera`,
`stereo_rig`: beside the first and turned to converge on the working distance) whose image of every measured
row is written beside the first (the `image2` column); both cameras see the whole board in every measured row.
The mount's camera (world or measured frame) is the first.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.camera import Board, Camera, CameraFile, camera_json, render, write_board
from calib.camera._measure import IMAGE2_COLUMN
from calib.errors import CalibrationError
from calib.models import KinematicModel, random_configurations
from calib.models.robots import robot
from calib.select._visibility import (
    FixedCamera,
    HandCamera,
    PinholeCamera,
    ViewLimits,
    fixed_camera_visibility,
    hand_camera_visibility,
    visibility,
)
from calib.sim._noise import NoiseModel
from calib.sim._simulate import (
    SimulatedCell,
    _surveyed,
    fixed_camera_placement,
    simulated_cell_files,
    true_robot,
)

if TYPE_CHECKING:
    from calib.cell import Cell

Array = npt.NDArray[np.float64]
Mount = Literal["hand", "fixed"]
MOUNTS: tuple[str, ...] = ("hand", "fixed")

#: The boards: an A4 chessboard for the hand camera, a larger plate on the flange for the distant fixed camera.
HAND_BOARD = Board("chessboard", cols=9, rows=6, square=0.025)
FIXED_BOARD = Board("chessboard", cols=9, rows=6, square=0.04)
#: The hand camera in the flange (tool) frame as designed: 50 mm beside the tool axis, 30 mm forward, looking
#: along the tool and turned 5 degrees towards its axis. The true mount is a few mm and mrad off this.
HAND_CAMERA_MOUNT = se3.translation([0.05, 0.0, 0.03]) @ se3.rot_y(np.radians(-5.0))
#: The board on the flange, before centring: its printed face outwards (board z, into the board, along -z of
#: the flange), 20 mm in front of the flange.
FIXED_BOARD_OFFSET_M = 0.02
#: Camera fields of view (horizontal, vertical), degrees.
HAND_FOV_DEG = (60.0, 45.0)
FIXED_FOV_DEG = (60.0, 45.0)
#: The fixed camera is as near as this fraction of the tool positions needs (closer than a pose cell's camera,
#: so that the board's squares are large enough in the image).
FIXED_IN_VIEW = 0.6
#: The view limits of a measured row (squares smaller than MIN_SQUARE_PX, foreshortened when oblique, are
#: located with a bias the corner noise does not show).
MAX_OBLIQUITY_DEG = 50.0
MIN_SQUARE_PX = 15.0
HAND_DISTANCE_M = (0.2, 0.7)
MARGIN_FRACTION = 0.03
#: How far the true mount is from its design (uniform half-widths).
MOUNT_ERROR_M = 0.002
MOUNT_ERROR_RAD = 0.01
#: A stereo rig's baseline, m, by mount: a compact pair on the flange, a wider one on a stand.
STEREO_BASELINE_M = {"hand": 0.08, "fixed": 0.25}
#: Lens distortion of the simulated cameras (OpenCV k1, k2, p1, p2, k3): a mild barrel.
DISTORTION = (-0.12, 0.09, 4e-4, -3e-4, 0.0)


@dataclass(frozen=True)
class RenderOptions:
    """How the images are rendered (calib.camera.render): defaults give a mildly blurred, slightly noisy view.

    Attributes:
        image_size_px: (width, height).
        blur_px: standard deviation of the Gaussian defocus blur, px.
        noise_std: standard deviation of the additive image noise, grey levels (of 255).
        supersample: subsamples per pixel side (anti-aliasing).
    """

    image_size_px: tuple[int, int] = (1280, 1024)
    blur_px: float = 1.0
    noise_std: float = 6.0
    supersample: int = 3

    def __post_init__(self) -> None:
        w, h = self.image_size_px
        if not (160 <= w <= 8000 and 120 <= h <= 8000):
            raise CalibrationError(f"simulated images must be 160 x 120 to 8000 x 8000 px, got {w} x {h}")
        if self.blur_px < 0 or self.noise_std < 0 or self.supersample < 1:
            raise CalibrationError("the image blur and noise must be non-negative and the supersampling at least 1")


@dataclass(frozen=True, eq=False)
class SimulatedImageCell:
    """A simulated image cell before it is rendered and written.

    Attributes:
        sim: the cell at pose level: the truth (T_world_cell: the model's frame 0 in the world, board or
            camera; T_tool_marker: the camera or the board in the flange frame) and the exact measured poses.
        mount: "hand" or "fixed".
        board: the board.
        camera: the true camera.
        stated_camera: the camera camera.json states (the true one, or a slightly wrong one).
        options: the rendering options.
        render_seed: the seed of the image noise (the images are reproducible).
        camera2, stated_camera2: a stereo rig's second camera, true and as camera.json states it (None for one
            camera).
        T_camera_camera2: (4, 4) the second camera's pose in the first camera's frame, or None.
    """

    sim: SimulatedCell
    mount: Mount
    board: Board
    camera: Camera
    stated_camera: Camera
    options: RenderOptions
    render_seed: int
    camera2: Camera | None = None
    stated_camera2: Camera | None = None
    T_camera_camera2: Array | None = None

    def T_camera_board(self, row: int) -> Array:
        """(4, 4) the board's true pose in the camera of measured row `row`."""
        T = self.sim.Ts_world_measured[row]
        return se3.inverse(T) if self.mount == "hand" else T

    def T_camera2_board(self, row: int) -> Array:
        """(4, 4) the board's true pose in the second camera of measured row `row` (a stereo rig)."""
        assert self.T_camera_camera2 is not None
        return se3.inverse(self.T_camera_camera2) @ self.T_camera_board(row)


def simulated_camera(options: RenderOptions, fov_deg: tuple[float, float]) -> Camera:
    """The simulated camera: square pixels for the horizontal field of view, the principal point a few pixels
    off the image centre, `DISTORTION`."""
    w, h = options.image_size_px
    f = w / 2 / np.tan(np.radians(fov_deg[0]) / 2)
    K = np.array([[f, 0.0, (w - 1) / 2 + 0.004 * w], [0.0, 1.0005 * f, (h - 1) / 2 - 0.003 * h], [0.0, 0.0, 1.0]])
    return Camera(K, np.array(DISTORTION), (w, h))


def second_camera(camera: Camera) -> Camera:
    """A stereo rig's second camera: the same lens and sensor type as `camera`, its own focal lengths, principal
    point and distortion a little different (as two units of one model are)."""
    w, h = camera.image_size_px
    K = np.array(camera.K)
    K[:2, :2] *= 1.004
    K[0, 2] -= 0.007 * w
    K[1, 2] += 0.005 * h
    dist = np.array(camera.dist) * [0.9, 0.8, -1.0, 1.0, 1.0]
    return Camera(K, dist, camera.image_size_px, camera.model)


def stereo_rig(baseline_m: float, convergence_m: float) -> Array:
    """T_camera_camera2 of a stereo pair: the second camera `baseline_m` to the right (camera x) of the first,
    turned about its y axis so that the two optical axes meet `convergence_m` in front of the first."""
    return se3.translation([baseline_m, 0.0, 0.0]) @ se3.rot_y(-np.arctan2(baseline_m, convergence_m))


def perturbed_camera(camera: Camera, error: float) -> Camera:
    """`camera` slightly wrong, as a camera calibration might leave it: focal lengths scaled by 1 + error, the
    principal point moved by error times half the image size, k1 scaled by 1 + 10 error."""
    K = np.array(camera.K)
    K[0, 0] *= 1 + error
    K[1, 1] *= 1 + error
    K[0, 2] += error * camera.image_size_px[0] / 2
    K[1, 2] += error * camera.image_size_px[1] / 2
    dist = np.array(camera.dist)
    dist[0] *= 1 + 10 * error
    return Camera(K, dist, camera.image_size_px, camera.model)


def _board_rectangle(board: Board) -> tuple[Array, tuple[float, float]]:
    """The printed board's rectangle for the visibility checks: its corner frame in the board frame, its size."""
    lo, hi = board.extent()
    return se3.translation([lo[0], lo[1], 0.0]), (float(hi[0] - lo[0]), float(hi[1] - lo[1]))


def _limits(camera: Camera, board: Board, near_far_m: tuple[float, float]) -> ViewLimits:
    far = min(near_far_m[1], float(camera.K[0, 0]) * board.square / MIN_SQUARE_PX)
    return ViewLimits(margin_px=MARGIN_FRACTION * camera.image_size_px[0],
                      max_obliquity_rad=float(np.radians(MAX_OBLIQUITY_DEG)), distance_m=(near_far_m[0], far))


def _pinhole(camera: Camera) -> PinholeCamera:
    return PinholeCamera(np.array(camera.K), *camera.image_size_px)


def _hand_board_placement(Ts_model_camera: Array, board: Board, camera: PinholeCamera, limits: ViewLimits,
                          rng: np.random.Generator, *, tries: int = 150) -> Array:
    """T_model_board of the fixed board that the most of the cameras Ts_model_camera (N, 4, 4) see: of boards
    facing one of them squarely in the middle of the distance range, the best."""
    rect, size = _board_rectangle(board)
    assert limits.distance_m is not None
    depth = float(np.mean(limits.distance_m))
    centre = board.object_points().mean(axis=0)
    best, best_count = np.eye(4), -1
    for k in rng.choice(len(Ts_model_camera), size=min(tries, len(Ts_model_camera)), replace=False):
        T_board = np.array(Ts_model_camera[k])  # the board's axes along the camera's: z away from it, into the board
        T_board[:3, 3] += depth * T_board[:3, 2] - T_board[:3, :3] @ centre
        count = int(visibility(Ts_model_camera, np.broadcast_to(T_board @ rect, Ts_model_camera.shape), size, camera,
                               limits)["visible"].sum())
        if count > best_count:
            best, best_count = T_board, count
    if best_count < 3:
        raise CalibrationError("the hand camera finds no place for the board that it sees from several "
                               "configurations of this robot; simulate a fixed camera instead")
    return best


def _draw_visible(model: KinematicModel, n: int, rng: np.random.Generator,
                  visible: Callable[[Array], npt.NDArray[np.bool_]]) -> Array:
    """n random configurations for which `visible` (configurations (m, n_joints) -> mask (m,)) holds."""
    found: list[Array] = []
    count, drawn = 0, 0
    while count < n:
        q = random_configurations(model, max(4 * (n - count), 256), rng)
        drawn += len(q)
        ok = visible(q)
        found.append(q[ok])
        count += int(ok.sum())
        if drawn > 20000 * max(n, 1) and count < n:
            raise CalibrationError(f"only {count} of {drawn} random configurations show the whole board to the "
                                   f"camera; ask for fewer than {n} rows")
    return np.vstack(found)[:n] if found else np.zeros((0, model.n_joints))


def simulate_image_cell(robot_key: str, *, mount: Mount, n_calibration: int, n_verification: int,
                        n_candidates: int, rng: np.random.Generator, options: RenderOptions = RenderOptions(),
                        camera_error: float = 0.0, errors: Literal["random", "book"] = "random",
                        length_m: float = 0.002, angle_rad: float = 0.005, stereo: bool = False,
                        seed: int | None = None) -> SimulatedImageCell:
    """Simulate an image cell for a library robot (module docstring).

    Args:
        robot_key: a key of `calib.models.robots.ROBOTS`.
        mount: "hand" (camera on the flange, board fixed) or "fixed" (board on the flange, camera fixed).
        n_calibration, n_verification, n_candidates: rows of each split; candidates get no image.
        rng: the random generator (errors, placements, configurations, the image noise's seed).
        options: image size, blur and noise.
        camera_error: 0 states the true camera in camera.json; otherwise `perturbed_camera` by this much.
        errors, length_m, angle_rad: the kinematic errors, as for `calib.sim.simulate`.
        stereo: a stereo rig (`stereo_rig`, `STEREO_BASELINE_M`, its axes converging at the middle of the
            measured distances, the second camera `second_camera`) instead of one camera; every measured row
            shows the whole board to both cameras. The mount's camera is the first.
        seed: the seed the cell was made with, for the manifest.

    Raises:
        CalibrationError: bad counts or mount, or the camera cannot see the board from enough configurations.
    """
    if mount not in MOUNTS:
        raise CalibrationError(f"the camera of an image cell is 'hand' (on the flange) or 'fixed', got {mount!r}")
    if min(n_calibration, n_verification, n_candidates) < 0 or n_calibration + n_verification == 0:
        raise CalibrationError("an image cell needs at least one measured row and no negative counts")
    if not (0.0 <= camera_error < 0.2):
        raise CalibrationError(f"the camera error is a small fraction (0 to 0.2), got {camera_error}")
    model, true_params, perturbation = true_robot(robot_key, errors, rng, length_m=length_m, angle_rad=angle_rad)

    camera = simulated_camera(options, HAND_FOV_DEG if mount == "hand" else FIXED_FOV_DEG)
    camera2 = second_camera(camera) if stereo else None
    T_c_c2: Array | None = None
    n_measured = n_calibration + n_verification
    if mount == "hand":
        board = HAND_BOARD
        design = HAND_CAMERA_MOUNT
        T_tool_marker = design @ _surveyed(np.eye(4), rng, position_m=MOUNT_ERROR_M, angle_rad=MOUNT_ERROR_RAD)
        rect, size = _board_rectangle(board)
        limits = _limits(camera, board, HAND_DISTANCE_M)
        Ts_camera = model.fk(true_params, random_configurations(model, 3000, rng)) @ T_tool_marker
        T_model_board = _hand_board_placement(Ts_camera, board, _pinhole(camera), limits, rng)
        checks = [HandCamera(T_tool_marker, _pinhole(camera), T_model_board @ rect, size, limits)]
        if camera2 is not None:
            assert limits.distance_m is not None
            T_c_c2 = stereo_rig(STEREO_BASELINE_M[mount], float(np.mean(limits.distance_m)))
            checks.append(HandCamera(T_tool_marker @ T_c_c2, _pinhole(camera2), T_model_board @ rect, size, limits))
        q = _draw_visible(model, n_measured, rng, lambda q: np.logical_and.reduce(
            [hand_camera_visibility(check, model.fk(true_params, q))["visible"] for check in checks]))
        T_world_cell = se3.inverse(T_model_board)
        planning_view = {"hand_camera": {"T_tool_camera": np.eye(4).tolist(), **_planning_camera(camera, limits)},
                         "board": {"T_world_board": rect.tolist(), "size_m": list(size)}}
    else:
        board = FIXED_BOARD
        rect, size = _board_rectangle(board)
        centre = board.object_points().mean(axis=0)
        design = se3.translation([0.0, 0.0, FIXED_BOARD_OFFSET_M]) @ se3.rot_x(np.pi) @ se3.translation(-centre)
        T_tool_marker = design @ _surveyed(np.eye(4), rng, position_m=MOUNT_ERROR_M, angle_rad=MOUNT_ERROR_RAD)
        T_model_camera = fixed_camera_placement(model, np.eye(4), rng, fov_deg=FIXED_FOV_DEG, in_view=FIXED_IN_VIEW)
        limits = _limits(camera, board, (0.3, np.inf))
        checks = [FixedCamera(T_model_camera, _pinhole(camera), T_tool_marker @ rect, size, limits)]
        if camera2 is not None:
            # converging at the median depth of the flange over the workspace
            flange = se3.inverse(T_model_camera) @ model.fk(true_params, random_configurations(model, 500, rng))
            depth = flange[:, 2, 3]
            T_c_c2 = stereo_rig(STEREO_BASELINE_M[mount], float(np.median(depth[depth > 0])))
            checks.append(FixedCamera(T_model_camera @ T_c_c2, _pinhole(camera2), T_tool_marker @ rect, size, limits))
        q = _draw_visible(model, n_measured, rng, lambda q: np.logical_and.reduce(
            [fixed_camera_visibility(check, model.fk(true_params, q))["visible"] for check in checks]))
        T_world_cell = se3.inverse(T_model_camera)
        planning_view = {"fixed_camera": {"T_world_camera": np.eye(4).tolist(), "fov_deg": list(FIXED_FOV_DEG),
                                          **_planning_camera(camera, limits)},
                         "target": {"T_tool_target": rect.tolist(), "size_m": list(size)}}
    q = np.vstack([q, random_configurations(model, n_candidates, rng)])
    splits = ("calibration",) * n_calibration + ("verification",) * n_verification + ("candidate",) * n_candidates
    ids = tuple(f"{s[:3]}{i:04d}" for i, s in enumerate(splits))
    Ts = T_world_cell @ model.fk(true_params, q) @ T_tool_marker
    Ts[n_measured:] = np.nan
    planning = {
        # The cell URDF's base_link is the model's frame 0 (SimulatedCell.true_cell_model); the planner knows
        # the mount as designed, not as built.
        "T_world_base": _surveyed(T_world_cell @ model.shapes(model.nominal)[0], rng).tolist(),
        "T_tool_measured": design.tolist(), **planning_view}
    what = f"{mount} {'stereo pair' if stereo else 'camera'}"
    sim = SimulatedCell(name=f"{robot(robot_key).title}, simulated ({what} images)", robot_key=robot_key, model=model,
                        true_params=true_params, T_world_cell=T_world_cell, T_tool_marker=T_tool_marker, kind="pose",
                        ids=ids, splits=splits, q=q, Ts_world_measured=Ts,
                        noise=NoiseModel(0.0, 0.0, "gaussian", name="images"), seed=seed,
                        perturbation=perturbation, planning=planning)
    def stated(camera: Camera) -> Camera:
        return camera if camera_error == 0 else perturbed_camera(camera, camera_error)

    return SimulatedImageCell(sim, mount, board, camera, stated(camera), options, int(rng.integers(2**62)),
                              camera2, None if camera2 is None else stated(camera2), T_c_c2)


def _planning_camera(camera: Camera, limits: ViewLimits) -> dict[str, Any]:
    """The camera and view limits of a cell.json planning camera block (calib.select._pool)."""
    assert limits.max_obliquity_rad is not None and limits.distance_m is not None
    return {"K": np.array(camera.K).tolist(), "image_size_px": list(camera.image_size_px),
            "margin_px": limits.margin_px, "max_obliquity_deg": float(np.degrees(limits.max_obliquity_rad)),
            "distance_m": list(limits.distance_m)}


def write_image_cell(sim: SimulatedImageCell, out_dir: str | Path, *, length_unit: str = "m",
                     angle_unit: str = "rad", progress: Callable[[int, int], None] | None = None) -> Cell:
    """Render every measured row and write the image cell: images/<id>.png, measurements.csv with the `image`
    column (and for a stereo rig images/<id>_2.png and the `image2` column), camera.json (the stated camera or
    rig), board.json, robot.urdf, truth.json (the twin in the mount's frames,
    the true camera and the rendering under "images") and cell.json with the planning block.

    Args:
        sim: the simulated image cell.
        out_dir: the cell directory (created).
        length_unit, angle_unit: the units of measurements.csv.
        progress: called after each image with (done, total).
    """
    import cv2

    from calib.cell import new_cell, save_cell
    from calib.io import write_bytes_atomic

    out = Path(out_dir)
    (out / "images").mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(sim.render_seed)
    measured = [r for r, s in enumerate(sim.sim.splits) if s != "candidate"]
    images = [""] * len(sim.sim.ids)
    images2 = [""] * len(sim.sim.ids)
    o = sim.options

    def write(camera: Camera, T_camera_board: Array, name: str) -> str:
        image = render(sim.board, camera.K, camera.dist, T_camera_board, o.image_size_px, supersample=o.supersample,
                       blur_px=o.blur_px, noise_std=o.noise_std, rng=rng)
        ok, png = cv2.imencode(".png", image)
        if not ok:
            raise CalibrationError(f"OpenCV could not encode the image {name} as PNG")
        write_bytes_atomic(out / name, png.tobytes())
        return name

    for done, r in enumerate(measured, start=1):
        images[r] = write(sim.camera, sim.T_camera_board(r), f"images/{sim.sim.ids[r]}.png")
        if sim.camera2 is not None:
            images2[r] = write(sim.camera2, sim.T_camera2_board(r), f"images/{sim.sim.ids[r]}_2.png")
        if progress is not None:
            progress(done, len(measured))
    write_board(sim.board, out / "board.json")
    urdf_text, truth = simulated_cell_files(sim.sim)
    truth["images"] = {
        "mount": sim.mount, "world": "board" if sim.mount == "hand" else "camera",
        "measured_frame": "camera" if sim.mount == "hand" else "board",
        "camera": camera_json(CameraFile(sim.camera, method="simulated (true camera)", camera2=sim.camera2,
                                         T_camera_camera2=sim.T_camera_camera2)),
        "render": {"image_size_px": list(o.image_size_px), "blur_px": o.blur_px, "noise_std": o.noise_std,
                   "supersample": o.supersample, "seed": sim.render_seed}}
    stated_how = "simulated (true camera)" if sim.stated_camera is sim.camera else "simulated (slightly wrong camera)"
    cell = new_cell(name=sim.sim.name, kind="image", q=sim.sim.q, ids=sim.sim.ids, splits=sim.sim.splits,
                    urdf=urdf_text, length_unit=length_unit, angle_unit=angle_unit,  # type: ignore[arg-type]
                    truth=truth, images=images,
                    camera=camera_json(CameraFile(sim.stated_camera, method=stated_how, camera2=sim.stated_camera2,
                                                  T_camera_camera2=sim.T_camera_camera2)),
                    config={"measurement": {"camera": "camera.json", "board": "board.json", "mount": sim.mount},
                            "planning": sim.sim.planning})
    if sim.camera2 is not None:
        cell = cell.replace(extra_columns={IMAGE2_COLUMN: tuple(images2)})
    return save_cell(cell, out)
