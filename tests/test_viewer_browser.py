"""The workbench page (`robocal serve`): cell reading errors, and the page drawn in headless chromium."""

from __future__ import annotations

import json
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from app.viewer import read_cell, start_viewer
from calib.errors import CellError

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

MEASUREMENTS = """id,split,joint1,joint2,x,y,z,qw,qx,qy,qz
c1,calibration,0.0,0.0,0.3,0.0,0.5,1,0,0,0
c2,calibration,1.2,0.6,0.13,0.20,0.33,0.8,0.1,0.2,0.3
v1,verification,-1.0,-0.5,0.14,-0.22,0.64,0.9,0,0.3,0
v2,,2.0,1.0,-0.07,0.15,0.25,1,0,0,0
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


# ---------------------------------------------------------------------------------------------------------
# Reading the cell (no server, no browser).


def test_read_cell_counts_splits_and_joints(tmp_path: Path) -> None:
    cell = read_cell(write_cell(tmp_path / "cell"))
    assert cell.joint_names == ("joint1", "joint2")
    assert (cell.count("calibration"), cell.count("verification"), cell.count("candidate")) == (3, 1, 0)
    c2 = cell.rows[1]
    np.testing.assert_allclose(c2.q, [1.2, 0.6])
    assert c2.wxyz is not None
    assert np.linalg.norm(c2.wxyz) == pytest.approx(1.0)


def test_missing_cell_json_is_named(tmp_path: Path) -> None:
    with pytest.raises(CellError, match=r"cell\.json"):
        start_viewer(tmp_path, port=0)


def test_unreadable_urdf_is_named(tmp_path: Path) -> None:
    cell = write_cell(tmp_path / "cell")
    (cell / "robot.urdf").write_text("<robot name='x'><link")
    with pytest.raises(CellError, match=r"robot\.urdf"):
        read_cell(cell)


def test_bad_measurement_names_row_and_column(tmp_path: Path) -> None:
    cell = write_cell(tmp_path / "cell")
    (cell / "measurements.csv").write_text(MEASUREMENTS.replace("-1.0,-0.5", "-1.0,oops"))
    with pytest.raises(CellError, match=r"measurements\.csv, row 3, column 'joint2'"):
        read_cell(cell)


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


def _orange_mask(png: bytes) -> np.ndarray:
    """Pixels of the URDF's orange (hue about 30 deg), inside the 3-D view only.

    The view region leaves out the GUI panel (right), the software-WebGL notice (top left, it has an
    orange bar) and the orientation gizmo (bottom left).
    """
    import cv2

    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    hsv = cv2.cvtColor(image[160:760, 100:930], cv2.COLOR_BGR2HSV)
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


@pytest.fixture
def served_cell(tmp_path: Path):  # noqa: ANN201
    """`robocal serve CELL --port P` in a subprocess; yields its URL; stops it with SIGINT (Ctrl-C), by PID."""
    cell = write_cell(tmp_path / "cell")
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", str(cell), "--port", str(_free_port())],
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
        assert url is not None, f"robocal serve did not print its URL (exit code {proc.poll()})"
        while urllib.request.urlopen(url, timeout=2).status != 200:  # noqa: S310 (local test server)
            time.sleep(0.1)
        yield url
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10) == 0, "robocal serve did not exit cleanly on Ctrl-C"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)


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
        import cv2

        view = cv2.imdecode(np.frombuffer(first, np.uint8), cv2.IMREAD_COLOR)[160:760, 100:930]
        assert len(np.unique(view.reshape(-1, 3), axis=0)) > 200, "the 3-D view has too few colours"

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
