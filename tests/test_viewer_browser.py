"""The workbench page (`robocal serve`): what it draws of a cell, and the page in headless chromium."""

from __future__ import annotations

import contextlib
import json
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

import app.viewer
from app.cli import DEFAULT_CELL, main
from app.viewer import candidate_tool_positions, measured_rows, robot_drawing, start_viewer
from calib.cell import Cell, load_cell
from calib.errors import CellError
from calib.models import model_to_dict, robots

REPO = Path(__file__).resolve().parents[1]
ARTIFACTS = Path(__file__).resolve().parent / "artifacts"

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
    for name in ("read_cell", "CellView", "MeasurementRow", "_read_cell_json", "_read_measurements", "_number"):
        assert not hasattr(app.viewer, name), f"app.viewer.{name} duplicates calib.cell"


def test_measured_rows_leave_candidates_out(tmp_path: Path) -> None:
    cell = load_cell(write_cell(tmp_path / "cell"))
    rows = measured_rows(cell)
    assert [cell.ids[i] for i in rows["calibration"]] == ["c1", "c2", "v2"]
    assert [cell.ids[i] for i in rows["verification"]] == ["v1"]
    assert candidate_tool_positions(cell).shape == (1, 3)


def test_drawn_urdf_agrees_with_the_cell_model(tmp_path: Path) -> None:
    """The grey candidate points (model FK, placed at T_root_model) sit where the drawn tool is."""
    cell = load_cell(write_cell(tmp_path / "cell"))
    drawing = robot_drawing(cell)
    assert drawing.source == "robot.urdf"
    assert len(drawing.urdf.scene.geometry) == 3  # the three cylinders were loaded
    q = cell.q[cell.indices("candidate")[0]]
    expected = drawing.T_root_model @ cell.robot_model().fk(None, q)
    np.testing.assert_allclose(_tool_in_urdf_root(cell, q), expected, atol=1e-9)
    T = drawing.T_root_model
    np.testing.assert_allclose(T[:3, :3] @ candidate_tool_positions(cell)[0] + T[:3, 3], expected[:3, 3], atol=1e-9)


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
    with start_viewer(tmp_path / "cell", port=_free_port()) as workbench:
        assert workbench.cell.name == "Planar 2R model cell"
        assert workbench.drawing.source.startswith("model.json")


def test_missing_cell_json_is_named(tmp_path: Path) -> None:
    with pytest.raises(CellError, match=r"cell\.json"):
        start_viewer(tmp_path, port=0)


def test_unreadable_urdf_is_named(tmp_path: Path) -> None:
    cell = write_cell(tmp_path / "cell")
    (cell / "robot.urdf").write_text("<robot name='x'><link")
    with pytest.raises(CellError, match=r"robot\.urdf"):
        start_viewer(cell, port=0)


def test_bad_measurement_names_row_and_column(tmp_path: Path) -> None:
    cell = write_cell(tmp_path / "cell")
    (cell / "measurements.csv").write_text(MEASUREMENTS.replace("-1.0,-0.5", "-1.0,oops"))
    with pytest.raises(CellError, match=r"measurements\.csv, row 3, column 'joint2'"):
        start_viewer(cell, port=0)


def test_cli_prints_the_error_without_traceback(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["serve", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "cell.json" in err
    assert "Traceback" not in err


# ---------------------------------------------------------------------------------------------------------
# The page in headless chromium, served by `python -m app.cli serve` in a subprocess.


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _view(png: bytes) -> np.ndarray:
    """The 3-D view region of a 1280x800 screenshot, BGR."""
    import cv2

    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert image is not None, "the screenshot is not a readable PNG"
    return image[160:760, 100:930]


def _orange_mask(png: bytes) -> np.ndarray:
    """Pixels of the URDF's orange (hue about 30 deg), inside the 3-D view only.

    The view region (`_view`) leaves out the GUI panel (docked right), the software-WebGL notice (top
    left, it has an orange bar) and the orientation gizmo (bottom left).
    """
    import cv2

    hsv = cv2.cvtColor(_view(png), cv2.COLOR_BGR2HSV)
    return (hsv[..., 0] >= 12) & (hsv[..., 0] <= 25) & (hsv[..., 1] >= 150) & (hsv[..., 2] >= 120)


def _screenshot_when(page, path: Path, ready, timeout_s: float = 15.0) -> bytes:  # noqa: ANN001
    """Take screenshots until `ready(png)` holds (WebGL in SwiftShader needs a moment); keep the last."""
    deadline = time.monotonic() + timeout_s
    while True:
        png = page.screenshot()
        if ready(png) or time.monotonic() > deadline:
            path.write_bytes(png)
            return png
        page.wait_for_timeout(250)


@contextlib.contextmanager
def _serve(*cell: str) -> Iterator[str]:
    """`robocal serve [CELL] --port P` in a subprocess; yields its URL; stops it with SIGINT (Ctrl-C), by PID."""
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", *cell, "--port", str(_free_port())],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line) for line in proc.stdout], daemon=True).start()  # type: ignore[union-attr]
    try:
        url = None
        deadline = time.monotonic() + 20
        while url is None and time.monotonic() < deadline and proc.poll() is None:
            try:
                line = lines.get(timeout=0.2)
            except queue.Empty:
                continue
            if "http://" in line:
                url = line[line.index("http://"):].split()[0]
        output = "".join(lines.queue)
        assert url is not None, f"robocal serve did not print its URL (exit code {proc.poll()}): {output}"
        while urllib.request.urlopen(url, timeout=2).status != 200:  # noqa: S310 (local test server)
            time.sleep(0.1)
        yield url
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10) == 0, "robocal serve did not exit cleanly on Ctrl-C"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)


@pytest.fixture
def served_cell(tmp_path: Path) -> Iterator[str]:
    """The two-link test cell, served."""
    with _serve(str(write_cell(tmp_path / "cell"))) as url:
        yield url


@pytest.mark.browser
def test_page_draws_robot_and_pose_dropdown_moves_it(served_cell: str, chromium) -> None:  # noqa: ANN001
    ARTIFACTS.mkdir(exist_ok=True)
    page = chromium.new_page(viewport={"width": 1280, "height": 800})
    try:
        page.goto(served_cell)
        page.wait_for_selector("canvas")
        page.get_by_text("Two-link test cell").wait_for()

        first = _screenshot_when(page, ARTIFACTS / "viewer_initial.png", lambda png: _orange_mask(png).sum() > 3000)
        before = _orange_mask(first)
        assert before.sum() > 3000, "the robot's orange is missing from the 3-D view (blank canvas?)"
        assert len(np.unique(_view(first).reshape(-1, 3), axis=0)) > 200, "the 3-D view has too few colours"

        # Pick row c2 (joint1 = 1.2 rad): the sliders follow and the arm swings round.
        page.get_by_role("combobox", name="Pose").click()
        page.get_by_role("option", name="c2 (calibration)").click()
        page.locator("[role=slider][aria-valuenow^='68.75']").wait_for(timeout=5000)  # 1.2 rad in degrees

        def moved(png: bytes) -> bool:
            return (_orange_mask(png) ^ before).sum() > 1500

        second = _screenshot_when(page, ARTIFACTS / "viewer_pose_c2.png", moved)
        assert moved(second), "selecting pose c2 did not move the robot"
    finally:
        page.close()


@pytest.mark.browser
@pytest.mark.skipif(not (DEFAULT_CELL / "cell.json").is_file(), reason=f"{DEFAULT_CELL} is missing")
def test_serve_without_argument_shows_the_default_cell(chromium) -> None:  # noqa: ANN001
    ARTIFACTS.mkdir(exist_ok=True)
    with _serve() as url:
        page = chromium.new_page(viewport={"width": 1280, "height": 800})
        try:
            page.goto(url)
            page.wait_for_selector("canvas")
            page.get_by_text("PUMA 560", exact=False).first.wait_for()
            text = page.inner_text("body")
            assert "PUMA 560" in text
            assert "measurement frame" in text and "candidate configurations" in text

            png = _screenshot_when(page, ARTIFACTS / "default_cell.png", lambda png: _orange_mask(png).sum() > 3000)
            assert _orange_mask(png).sum() > 3000, "the PUMA's orange links are missing (blank canvas?)"
            assert len(np.unique(_view(png).reshape(-1, 3), axis=0)) > 200, "the 3-D view has too few colours"
        finally:
            page.close()
