"""The 3-D view frames each cell it opens, in headless chromium: the robot is in view, centred and of a
reasonable size, on a cell served directly (the SCARA: viser's initial camera) and on one uploaded into the
running workbench (the real UR10 import, framed in the connected browser; skipped when the shared data is
absent); Frame robot and Zoom out move the camera.

The robot's pixels are those that change when the "Nominal robot (ghost)" layer is switched off (the
ghost is a translucent grey that no colour threshold separates from the grid). Screenshots go to
tests/artifacts/framing_*.png.
"""

from __future__ import annotations

import io
import shutil
import time
import urllib.request
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.workbench import ARTIFACTS, REPO, open_view, saturated, serve

pytestmark = pytest.mark.browser

UR10 = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "ur10-figaroh"
GHOST = "Nominal robot (ghost)"
CANVAS_RIGHT = 880  # the docked panel starts beyond this x (1280-wide page)


def _canvas(png: bytes) -> np.ndarray:
    """The 3-D view of a 1280x800 screenshot (BGR) left of the panel; the notices' corner blanked (toasts
    come and go) and viser's orientation gizmo too."""
    import cv2

    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[:, :CANVAS_RIGHT].astype(int)
    image[:280, :330] = 0
    image[700:, :90] = 0
    return image


def _changed(a: np.ndarray, b: np.ndarray) -> bool:
    return int((np.abs(a - b).sum(axis=2) > 40).sum()) > 2000


def _settled(page: Any, path: Path, *, after: np.ndarray | None = None, timeout_s: float = 40.0) -> np.ndarray:
    """The canvas once drawn in full colour (the scene fades in), changed from `after` (what an action is
    to change: a camera move arrives a moment after the click) and still (two screenshots alike: the camera
    has stopped moving); saved. The first screenshot of a page can take 15 s in SwiftShader."""
    deadline = time.monotonic() + timeout_s
    last = None
    while True:
        page.mouse.move(640, 795)  # no hover tooltip
        png = page.screenshot()
        canvas = _canvas(png)
        colourful = saturated(png) > 1000 and len(np.unique(canvas.reshape(-1, 3), axis=0)) > 200
        done = (colourful and last is not None and np.array_equal(canvas, last)
                and (after is None or _changed(canvas, after)))
        if done or time.monotonic() > deadline:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(png)
            assert done, f"{path.name}: the 3-D view was not drawn, did not change or kept moving for {timeout_s} s"
            return canvas
        last = canvas
        page.wait_for_timeout(200)


def _robot_box(page: Any, name: str, *, after: np.ndarray | None = None) -> tuple[np.ndarray, tuple[float, ...]]:
    """The canvas, and (width, height, centre x, centre y) of the robot's pixels in it as fractions of the
    canvas: the difference between the view with the ghost shown and hidden. `after`: the canvas the view
    must have changed from first. A camera move that arrives during the measurement (opening a cell
    re-frames every browser a moment later) changes the whole canvas: the view is shown again after, and
    the measurement repeated until it comes back as it was."""
    for _ in range(3):
        with_robot = _settled(page, ARTIFACTS / f"framing_{name}.png", after=after)
        page.get_by_label(GHOST, exact=True).uncheck()
        hidden = _settled(page, ARTIFACTS / f"framing_{name}_no_robot.png", after=with_robot)
        page.get_by_label(GHOST, exact=True).check()
        again = _settled(page, ARTIFACTS / f"framing_{name}.png", after=hidden)
        if not _changed(again, with_robot):
            break
        after = None  # the view moved on its own: measure where it now stands
    else:
        raise AssertionError(f"{name}: the view kept moving while the robot was measured")
    mask = np.abs(hidden - with_robot).sum(axis=2) > 40
    ys, xs = np.nonzero(mask)
    # The ghost's outline, robust to a stray pixel: the 1st to 99th percentiles of the changed pixels.
    x0, x1 = np.percentile(xs, [1, 99])
    y0, y1 = np.percentile(ys, [1, 99])
    h, w = mask.shape
    return with_robot, ((x1 - x0) / w, (y1 - y0) / h, (x0 + x1) / 2 / w, (y0 + y1) / 2 / h)


def _assert_framed(box: tuple[float, ...], name: str) -> None:
    width, height, cx, cy = box
    assert max(width, height) > 0.3, f"{name}: the robot is too small in the view ({box})"
    assert 0.2 < cx < 0.8 and 0.2 < cy < 0.8, f"{name}: the robot is not in the middle of the view ({box})"


def _upload(served: Any, cell_dir: Path, name: str) -> None:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for path in cell_dir.rglob("*"):
            if path.is_file():
                archive.write(path, path.relative_to(cell_dir))
    base, _, query = served.api_url.partition("/api/state")  # the query carries the access token
    request = urllib.request.Request(f"{base}/api/upload{query}&name={name}" if query else
                                     f"{base}/api/upload?name={name}", data=buffer.getvalue(), method="POST",
                                     headers={"Content-Type": "application/zip"})
    with urllib.request.urlopen(request, timeout=10):  # noqa: S310 (local test server)
        pass
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        state = served.state()
        if Path(state["cell"]["path"]).name.startswith(name) and state["job"]["state"] != "running":
            return
        time.sleep(0.2)
    raise AssertionError(f"the uploaded cell {name} was not opened: {served.state()['job']}")


def test_opened_and_uploaded_cells_frame_their_robot(tmp_path: Path, chromium) -> None:  # noqa: ANN001
    scara = tmp_path / "scara-sim"
    shutil.copytree(REPO / "datasets" / "scara-sim", scara)
    with serve(scara, tmp_path / "ws") as served:
        page = open_view(chromium, served)
        try:
            page.get_by_text("Intelledex SCARA", exact=False).first.wait_for()
            canvas, framed = _robot_box(page, "scara")
            _assert_framed(framed, "SCARA")

            # Frame robot: the arm as it stands (not its sweep over the measured configurations) fills the view.
            page.get_by_role("button", name="Robot", exact=True).click()
            canvas, robot = _robot_box(page, "scara_frame_robot", after=canvas)
            _assert_framed(robot, "SCARA, Frame robot")
            assert max(robot[:2]) > 1.2 * max(framed[:2]), f"Frame robot: {framed} -> {robot}"
            # Zoom out (zooming in would push the framed arm past the edges, where its size is not seen).
            page.get_by_role("button", name="Out", exact=True).click()
            canvas, farther = _robot_box(page, "scara_zoomed_out", after=canvas)
            assert 1.2 < max(robot[:2]) / max(farther[:2]) < 1.9, f"Zoom out: {robot} -> {farther}"

            if not (UR10 / "calibration.csv").is_file():
                pytest.skip(f"{UR10} is absent: the UR10 import was not tried")
            from calib.importers import import_figaroh

            ur10 = tmp_path / "ur10"
            import_figaroh(UR10 / "calibration.csv", UR10 / "urdf" / "ur10_robot.urdf", base_link="base_link",
                           tool_link="wrist_3_link", out_dir=ur10, rng=0)
            _upload(served, ur10, "ur10")
            page.get_by_text("ur10e (calibration.csv", exact=False).first.wait_for()
            _assert_framed(_robot_box(page, "ur10", after=canvas)[1], "UR10 import")
        finally:
            page.close()
