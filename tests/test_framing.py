"""The 3-D view's framing (app.framing), the robot's drawn extent (app.robot) and the View panel's layers.

Each cell the workbench opens must show its robot at a sensible size: the PUMA and SCARA simulated cells,
a 240-row cell, a model.json robot and the real UR10 import (skipped when the shared data is absent);
an outlier pose or a camera far away must not shrink the robot to a dot.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from app import framing
from app.analysis import scene_poses
from app.robot import drawn_points, link_poses, robot_drawing
from app.scene import LAYERS, node_layers
from app.steps import STEPS, step_number
from app.wizard.view import STEP_LAYERS
from calib import se3
from calib.cell import Cell, load_cell
from calib.sim import noise_preset, simulate, write_simulated_cell
from tests.test_viewer_browser import write_model_cell
from tests.workbench import REPO, free_port

SHARED = Path(__file__).resolve().parents[2] / "shared" / "datasets"
UR10 = SHARED / "ur10-figaroh"


def _project(view: framing.View, points: np.ndarray, aspect: float) -> np.ndarray:
    """(N, 2) points in normalised image coordinates (-1..1 edge to edge), by a look-at camera built here."""
    forward = (view.look_at - view.position) / np.linalg.norm(view.look_at - view.position)
    right = np.cross(forward, view.up)
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    rel = points - view.position
    depth = rel @ forward
    assert (depth > 0).all(), "a framed point is behind the camera"
    t = math.tan(view.fov_rad / 2)
    return np.stack([(rel @ right) / depth / (t * aspect), (rel @ up) / depth / t], axis=1)


@pytest.fixture(scope="module")
def cells(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Cell]:
    out = tmp_path_factory.mktemp("cells")
    found = {"puma": load_cell(REPO / "datasets" / "puma560-sim"), "scara": load_cell(REPO / "datasets" / "scara-sim"),
             "model": load_cell(write_model_cell(out / "model"))}
    sim = simulate("puma560", n_calibration=200, n_verification=40, n_candidates=0, noise=noise_preset("II"),
                   rng=np.random.default_rng(3), camera="fixed", seed=3)
    found["puma240"] = write_simulated_cell(sim, out / "puma240")
    if (UR10 / "calibration.csv").is_file():
        from calib.importers import import_figaroh

        found["ur10"] = import_figaroh(UR10 / "calibration.csv", UR10 / "urdf" / "ur10_robot.urdf",
                                       base_link="base_link", tool_link="wrist_3_link", out_dir=out / "ur10", rng=0)
    return found


def _robot_and_poses(cell: Cell) -> tuple[np.ndarray, np.ndarray]:
    """The robot's drawn extent over the measured configurations and the pose positions, world frame."""
    drawing = robot_drawing(cell)
    sp = scene_poses(cell, None)
    T = sp.T_world_model @ se3.inverse(drawing.T_root_model)
    robot = drawn_points(drawing, cell.joint_names, cell.q[cell.measured]) @ T[:3, :3].T + T[:3, 3]
    return robot, np.vstack([sp.T_pred[:, :3, 3], sp.T_meas[sp.measured, :3, 3]])


# ---------------------------------------------------------------------------------------------------------
# The robot's drawn extent.


@pytest.mark.parametrize("name", ["puma", "scara", "model", "ur10"])
def test_link_poses_agree_with_yourdfpy(cells: dict[str, Cell], name: str) -> None:
    if name not in cells:
        pytest.skip(f"{UR10} is absent")
    cell = cells[name]
    drawing = robot_drawing(cell)
    urdf = drawing.urdf
    qs = np.random.default_rng(7).uniform(-2.0, 2.0, (4, len(cell.joint_names)))
    poses = link_poses(urdf, {n: qs[:, k] for k, n in enumerate(cell.joint_names)})
    assert set(poses) == set(urdf.link_map)
    for i, q in enumerate(qs):
        values = dict(zip(cell.joint_names, q, strict=True))
        urdf.update_cfg(np.array([values.get(n, 0.0) for n in urdf.actuated_joint_names]))
        for link, Ts in poses.items():
            np.testing.assert_allclose(Ts[i], urdf.get_transform(frame_to=link, frame_from=urdf.base_link),
                                       atol=1e-12)


def test_drawn_extent_is_the_robot_not_its_fixtures(cells: dict[str, Cell]) -> None:
    """The UR10's URDF stands the arm on a 1.0 x 1.2 x 0.88 m support box (a visual) beside a 3 x 3 m wall
    (collision only): neither is the robot, so neither is framed nor sets the size frames are drawn at."""
    if "ur10" not in cells:
        pytest.skip(f"{UR10} is absent")
    drawing = robot_drawing(cells["ur10"])
    assert {"support_link", "wall_link", "world"}.isdisjoint(drawing.link_corners)
    assert {"base_link", "shoulder_link", "wrist_3_link"} <= set(drawing.link_corners)
    at_zero = drawn_points(drawing, cells["ur10"].joint_names, np.zeros((1, 6)))
    assert at_zero[:, 2].min() > 0.8  # the arm stands at z = 0.9 m on the support, which reaches the floor
    # The support (and its mounting plate) is drawn apart, fainter; the wall is collision geometry: not drawn.
    assert drawing.fixtures is not None
    np.testing.assert_allclose(drawing.fixtures.bounds, [[-0.9, -0.6, 0.0], [0.1, 0.6, 0.9]], atol=1e-9)
    assert np.asarray(drawing.urdf.scene.bounds)[0, 2] > 0.8  # the support left the robot's own scene
    assert robot_drawing(cells["puma"]).fixtures is None
    # The UR10e stretched out: a2 + a3 = 1.18 m from the shoulder, plus the wrist and the link radii.
    assert 1.2 < np.ptp(at_zero, axis=0).max() < 1.6


# ---------------------------------------------------------------------------------------------------------
# The framing maths.


def test_every_framed_point_is_in_view_and_the_fit_is_tight() -> None:
    rng = np.random.default_rng(1)
    for aspect in (0.8, 1.15, 1.8):
        points = rng.normal(size=(200, 3)) * [0.4, 1.0, 0.2] + [3.0, -1.0, 0.5]
        view = framing.frame_points(points, aspect=aspect, margin=0.15)
        xy = np.abs(_project(view, points, aspect))
        assert xy.max() <= 0.85 + 1e-9
        assert xy.max() > 0.85 - 1e-9  # just far enough: one point touches the margin
        np.testing.assert_allclose(view.look_at, 0.5 * (points.min(axis=0) + points.max(axis=0)))


def test_widening_shows_far_points_within_its_limit() -> None:
    subject = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    alone = framing.frame_points(subject)
    near = framing.frame_points(subject, widen=[[0.5, 0.5, 1.3]])
    assert alone.distance_m < near.distance_m < 2 * alone.distance_m
    assert np.abs(_project(near, np.array([[0.5, 0.5, 1.3]]), 1.15)).max() == pytest.approx(0.85)
    far = framing.frame_points(subject, widen=[[40.0, -30.0, 9.0]])
    assert far.distance_m == pytest.approx(2 * alone.distance_m)
    np.testing.assert_allclose(far.look_at, alone.look_at)  # the subject stays in the middle


def test_zoom_steps_dolly_along_the_line_of_sight() -> None:
    p, c = np.array([3.0, -2.0, 2.0]), np.array([1.0, 0.0, 0.5])
    closer = framing.zoomed(p, c, 1 / framing.ZOOM_STEP)
    assert np.linalg.norm(closer - c) == pytest.approx(np.linalg.norm(p - c) / framing.ZOOM_STEP)
    np.testing.assert_allclose(np.cross(closer - c, p - c), 0.0, atol=1e-12)
    np.testing.assert_allclose(framing.zoomed(closer, c, framing.ZOOM_STEP), p)


@pytest.mark.parametrize("name", ["puma", "scara", "model", "puma240", "ur10"])
def test_each_cell_frames_its_robot_at_a_sensible_size(cells: dict[str, Cell], name: str) -> None:
    """The robot (its links over the measured configurations) spans 40 to 85 % of the canvas in its larger
    direction, centred, and every pose in its reach is in view."""
    if name not in cells:
        pytest.skip(f"{UR10} is absent")
    robot, poses = _robot_and_poses(cells[name])
    view = framing.frame_cell(robot, poses)
    w, h = framing.projected_fraction(view, robot)
    assert 0.4 <= max(w, h) <= 0.85, (w, h)
    xy = _project(view, robot, 1.15)
    assert np.abs(0.5 * (xy.min(axis=0) + xy.max(axis=0))).max() < 0.25  # the robot is in the middle
    inside = framing.in_reach(poses, robot)
    assert inside.mean() > 0.95
    assert np.abs(_project(view, poses[inside], 1.15)).max() <= 0.85 + 1e-9


def test_an_outlier_pose_or_a_far_camera_does_not_shrink_the_robot(cells: dict[str, Cell]) -> None:
    """At most twice as far away (widen_limit): the robot keeps more than 40 % of its size on the canvas (a
    little under half, the perspective of its near side), centred as before."""
    robot, poses = _robot_and_poses(cells["puma"])
    plain = framing.frame_cell(robot, poses)
    size = max(framing.projected_fraction(plain, robot))
    outlier = np.vstack([poses, [[60.0, -40.0, 5.0]]])  # a row in the wrong units, say
    assert not framing.in_reach(outlier, robot)[-1]
    for view in (framing.frame_cell(robot, outlier), framing.frame_cell(robot, poses, extras=[[0.0, 25.0, 3.0]])):
        assert max(framing.projected_fraction(view, robot)) > 0.4 * size
        np.testing.assert_allclose(view.look_at, plain.look_at)
    # A camera just beyond the robot is shown: the view widens for it.
    camera = plain.look_at + [0.0, 0.0, 1.5]
    wide = framing.frame_cell(robot, poses, extras=[camera])
    assert wide.distance_m > plain.distance_m
    assert np.abs(_project(wide, camera[None], 1.15)).max() <= 0.85 + 1e-9


# ---------------------------------------------------------------------------------------------------------
# Layers.


def test_layer_defaults_follow_the_step() -> None:
    assert set(STEP_LAYERS) == set(STEPS)
    assert all(set(on) <= set(LAYERS) for on in STEP_LAYERS.values())
    assert "candidates" in STEP_LAYERS["Plan poses"] and "candidates" not in STEP_LAYERS["Verify"]
    assert {"residuals", "verification", "calibrated"} <= STEP_LAYERS["Verify"]
    assert "calibration" not in STEP_LAYERS["Verify"]
    assert "residuals" in STEP_LAYERS["Identify"] and "residuals" not in STEP_LAYERS["Plan poses"]
    assert "camera_views" in STEP_LAYERS["Camera"] and "camera_views" not in STEP_LAYERS["Identify"]
    assert node_layers("/world/camera_views") == ("camera_views",)
    assert node_layers("/world/poses/residuals_verification") == ("residuals", "verification")
    assert node_layers("/world/poses/measured_calibration") == ("calibration",)
    assert node_layers("/world/poses/selected") == node_layers("/world/poses/points_candidate") == ("candidates",)
    assert node_layers("/world/camera") == ("camera",)
    assert node_layers("/world/poses/current_measured") == ()  # the selected pose is always shown


def test_view_panel_layers_reset_on_a_step_change_only(tmp_path: Path) -> None:
    """The workbench (in process): a step sets its layers in the scene; the technician's switch sticks across a
    data refresh and is reset by the next step; hidden layers hide their scene nodes."""
    import shutil

    from app.server import start_workbench

    cell_dir = tmp_path / "puma"
    shutil.copytree(REPO / "datasets" / "puma560-sim", cell_dir)
    with start_workbench(cell_dir, port=free_port(), workspace=tmp_path / "ws") as wb:
        scene, session = wb.scene, wb.session
        assert {k for k, v in scene.layers.items() if v} == STEP_LAYERS["Cell"]
        session.set_step(step_number("Plan poses"))
        assert {k for k, v in scene.layers.items() if v} == STEP_LAYERS["Plan poses"]
        handles = scene._handles  # noqa: SLF001 (what the scene sent to viser)
        assert handles["/world/poses/points_candidate"].visible
        assert not handles["/world/poses/measured_calibration"].visible
        wb.wizard._view._boxes["calibration"].value = True  # noqa: SLF001 (the technician ticks the box)
        assert scene.layers["calibration"] and handles["/world/poses/measured_calibration"].visible
        assert not handles["/world/poses/residuals_calibration"].visible  # residuals stay off while planning
        wb.wizard.refresh(frozenset({"cell-data"}))
        assert scene.layers["calibration"]
        session.set_step(step_number("Verify"))
        assert {k for k, v in scene.layers.items() if v} == STEP_LAYERS["Verify"]
        assert handles["/world/poses/residuals_verification"].visible
        assert not handles["/world/poses/residuals_calibration"].visible
