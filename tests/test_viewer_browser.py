"""The workbench page (`robocal serve`): what it draws of a cell's robot, and the page in headless chromium.

(The first single-page viewer grew into the workbench: app.robot draws the robot, app.server serves it.)"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.analysis import scene_poses
from app.cli import DEFAULT_CELL, main
from app.robot import robot_drawing
from app.server import start_workbench
from calib.cell import Cell, load_cell
from calib.errors import CellError
from calib.models import model_to_dict, robots
from tests.workbench import ARTIFACTS, drawn, free_port, screenshot_when, serve, view_region

# Two revolute joints, orange cylinders: link1 stands 0.4 m tall, link2 reaches 0.3 m along x.
URDF = """<?xml version="1.0"?>
<robot name="two_link">
  <material name="orange"><color rgba="1.0 0.5 0.0 1.0"/></material>
  <link name="base_link">
    <visual><origin xyz="0 0 0.05"/><geometry><cylinder radius="0.08" length="0.1"/></geometry>
      <material name="orange"/></visual>
  </link>
  <link name="link1">
    <visual><origin xyz="0 0 0.2"/><geometry><cylinder radius="0.04" length="0.4"/></geometry>
      <material name="orange"/></visual>
  </link>
  <link name="link2">
    <visual><origin xyz="0.15 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.03" length="0.3"/></geometry>
      <material name="orange"/></visual>
  </link>
  <link name="tool0"/>
  <joint name="joint1" type="revolute"><parent link="base_link"/><child link="link1"/><origin xyz="0 0 0.1"/>
    <axis xyz="0 0 1"/><limit lower="-3.1" upper="3.1" effort="1" velocity="1"/></joint>
  <joint name="joint2" type="revolute"><parent link="link1"/><child link="link2"/><origin xyz="0 0 0.4"/>
    <axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="tool_joint" type="fixed"><parent link="link2"/><child link="tool0"/><origin xyz="0.3 0 0"/></joint>
</robot>
"""

# Unit quaternions; c3 is a candidate (no measurement yet), v2's empty split means calibration.
MEASUREMENTS = """id,split,joint1,joint2,x,y,z,qw,qx,qy,qz
c1,calibration,0.0,0.0,0.3,0.0,0.5,1,0,0,0
c2,calibration,1.2,0.6,0.13,0.20,0.33,0.5,0.5,0.5,0.5
v1,verification,-1.0,-0.5,0.14,-0.22,0.64,0.8,0,0.6,0
v2,,2.0,1.0,-0.07,0.15,0.25,1,0,0,0
c3,candidate,0.5,-1.0,,,,,,,
"""


def write_cell(cell: Path) -> Path:
    cell.mkdir(parents=True, exist_ok=True)
    (cell / "cell.json").write_text(json.dumps({
        "format": "robocal-cell/1", "name": "Two-link test cell",
        "robot": {"urdf": "robot.urdf", "base_link": "base_link", "tool_link": "tool0"},
        "measurement": {"kind": "pose"}, "units": {"length": "m", "angle": "rad"}}))
    (cell / "robot.urdf").write_text(URDF)
    (cell / "measurements.csv").write_text(MEASUREMENTS)
    return cell


def write_model_cell(cell: Path) -> Path:
    """A position cell whose robot is a model.json (the planar 2R arm, joints q1, q2)."""
    model = robots.planar_2r()
    cell.mkdir(parents=True, exist_ok=True)
    (cell / "cell.json").write_text(json.dumps({
        "format": "robocal-cell/1", "name": "Planar 2R model cell", "robot": {"model": "model.json"},
        "measurement": {"kind": "position"}, "units": {"length": "m", "angle": "rad"}}))
    (cell / "model.json").write_text(json.dumps(model_to_dict(model)))
    qs = [[1.0, 1.2], [1.5, 0.9], [2.0, 1.6]]
    splits = ("calibration", "calibration", "verification")
    positions = model.fk(None, np.array(qs))[:, :3, 3].tolist()
    lines = ["id,split,q1,q2,x,y,z"]
    lines += [",".join(map(str, [f"r{i}", split, *q, *p]))
              for i, (split, q, p) in enumerate(zip(splits, qs, positions, strict=True))]
    lines.append("r3,candidate,1.2,2.0,,,")
    (cell / "measurements.csv").write_text("\n".join(lines) + "\n")
    return cell


def _tool_in_urdf_root(cell: Cell, q: np.ndarray) -> np.ndarray:
    """T_root_tool of the drawn URDF at the chain's joint values `q` (other joints at 0)."""
    drawing = robot_drawing(cell)
    urdf = drawing.urdf
    chain = dict(zip(cell.joint_names, q, strict=True))
    urdf.update_cfg(np.array([chain.get(name, 0.0) for name in urdf.actuated_joint_names]))
    return urdf.get_transform(frame_to=drawing.tool_link, frame_from=urdf.base_link)


# ---------------------------------------------------------------------------------------------------------
# What is drawn (no server, no browser).


def test_viewer_has_no_cell_reader_of_its_own() -> None:
    import app.robot
    import app.scene

    for module in (app.robot, app.scene):
        for name in ("read_cell", "CellView", "MeasurementRow", "_read_cell_json", "_read_measurements", "_number"):
            assert not hasattr(module, name), f"{module.__name__}.{name} duplicates calib.cell"


def test_measured_rows_leave_candidates_out(tmp_path: Path) -> None:
    cell = load_cell(write_cell(tmp_path / "cell"))
    sp = scene_poses(cell, None)
    measured = [(rid, split) for rid, split, m in zip(sp.ids, sp.splits, sp.measured, strict=True) if m]
    assert measured == [("c1", "calibration"), ("c2", "calibration"), ("v1", "verification"),
                        ("v2", "calibration")]
    assert np.isnan(sp.T_meas[cell.ids.index("c3")]).all() and np.isfinite(sp.T_pred).all()


def test_drawn_urdf_agrees_with_the_cell_model(tmp_path: Path) -> None:
    """The grey candidate point (the nominal model's prediction) sits where the drawn ghost robot's tool is."""
    cell = load_cell(write_cell(tmp_path / "cell"))
    drawing = robot_drawing(cell)
    assert drawing.source == "robot.urdf"
    assert len(drawing.urdf.scene.geometry) == 3  # the three cylinders were loaded
    q = cell.q[cell.indices("candidate")[0]]
    expected = drawing.T_root_model @ cell.robot_model().fk(None, q)
    np.testing.assert_allclose(_tool_in_urdf_root(cell, q), expected, atol=1e-9)
    sp = scene_poses(cell, None)
    T_world_root = sp.T_world_model @ np.linalg.inv(drawing.T_root_model)  # where the scene puts the ghost
    drawn_tool = T_world_root @ _tool_in_urdf_root(cell, q) @ sp.T_tool_measured
    np.testing.assert_allclose(drawn_tool, sp.T_pred[cell.ids.index("c3")], atol=1e-9)


def test_model_json_robot_is_drawn(tmp_path: Path) -> None:
    cell = load_cell(write_model_cell(tmp_path / "cell"))
    drawing = robot_drawing(cell)
    assert drawing.source.startswith("model.json")
    assert (drawing.base_link, drawing.tool_link) == ("base_link", "tool0")
    assert tuple(drawing.urdf.actuated_joint_names) == ("q1", "q2")
    assert {"world", "base_link", "flange", "tool0"} <= set(drawing.urdf.link_map)
    assert len(drawing.urdf.scene.geometry) > 0
    for q in cell.q:
        np.testing.assert_allclose(_tool_in_urdf_root(cell, q), cell.robot_model().fk(None, q), atol=1e-9)
    with start_workbench(tmp_path / "cell", port=free_port(), workspace=tmp_path / "ws") as workbench:
        assert workbench.cell.name == "Planar 2R model cell"
        assert workbench.scene.poses is not None and workbench.scene.poses.measured.sum() == 3


def test_missing_cell_json_is_named(tmp_path: Path) -> None:
    with pytest.raises(CellError, match=r"cell\.json"):
        start_workbench(tmp_path, port=0, workspace=tmp_path / "ws")


def test_unreadable_urdf_is_named(tmp_path: Path) -> None:
    cell = write_cell(tmp_path / "cell")
    (cell / "robot.urdf").write_text("<robot name='x'><link")
    with pytest.raises(CellError, match=r"robot\.urdf"):
        start_workbench(cell, port=0, workspace=tmp_path / "ws")


def test_bad_measurement_names_row_and_column(tmp_path: Path) -> None:
    cell = write_cell(tmp_path / "cell")
    (cell / "measurements.csv").write_text(MEASUREMENTS.replace("-1.0,-0.5", "-1.0,oops"))
    with pytest.raises(CellError, match=r"measurements\.csv, row 3, column 'joint2'"):
        start_workbench(cell, port=0, workspace=tmp_path / "ws")


def test_cli_prints_the_error_without_traceback(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["serve", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "cell.json" in err
    assert "Traceback" not in err


# ---------------------------------------------------------------------------------------------------------
# The page in headless chromium, served by `python -m app.cli serve` in a subprocess.


@pytest.mark.browser
def test_page_draws_robot_and_pose_dropdown_moves_it(tmp_path: Path, chromium) -> None:  # noqa: ANN001
    with serve(write_cell(tmp_path / "cell"), tmp_path / "ws") as served:
        page = chromium.new_page(viewport={"width": 1280, "height": 800})
        try:
            page.goto(served.view_url)
            page.wait_for_selector("canvas")
            page.get_by_text("Two-link test cell").first.wait_for()
            first = screenshot_when(page, ARTIFACTS / "viewer_initial.png", drawn)
            assert drawn(first), "the 3-D view is blank or not drawn in full"

            # Pick row c2 (joint1 = 1.2 rad): the pose slider follows and the arm swings round.
            page.get_by_role("combobox", name="Pose", exact=True).click()
            page.get_by_role("option", name="c2 (calibration)").click()
            page.get_by_text("68.8°").first.wait_for(timeout=5000)  # 1.2 rad in the pose's joint list
            before = view_region(first).astype(int)

            def moved(png: bytes) -> bool:
                return int((np.abs(view_region(png).astype(int) - before).sum(axis=2) > 60).sum()) > 1500

            second = screenshot_when(page, ARTIFACTS / "viewer_pose_c2.png", moved)
            assert moved(second), "selecting pose c2 did not move the robot"
        finally:
            page.close()


@pytest.mark.browser
@pytest.mark.skipif(not (DEFAULT_CELL / "cell.json").is_file(), reason=f"{DEFAULT_CELL} is missing")
def test_serve_without_argument_shows_the_default_cell(tmp_path: Path, chromium) -> None:  # noqa: ANN001
    shipped = sorted(p.name for p in DEFAULT_CELL.iterdir())
    with serve(None, tmp_path / "ws") as served:
        assert served.state()["cell"]["path"] == str(tmp_path / "ws" / "puma560-sim"), "not a working copy"
        page = chromium.new_page(viewport={"width": 1280, "height": 800})
        try:
            page.goto(served.view_url)
            page.wait_for_selector("canvas")
            page.get_by_text("PUMA 560", exact=False).first.wait_for()
            text = page.inner_text("body")
            assert "measurement frame" in text and "candid." in text
            png = screenshot_when(page, ARTIFACTS / "default_cell.png", drawn)
            assert drawn(png), "the 3-D view is blank or not drawn in full"
        finally:
            page.close()
    assert sorted(p.name for p in DEFAULT_CELL.iterdir()) == shipped, "the shipped cell was modified"
