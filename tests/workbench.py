"""Helpers for the workbench tests: a served workbench in a subprocess, screenshots and pixel checks.

`serve(cell, workspace)` runs `python -m app.cli serve CELL --port P` with ROBOCAL_WORKSPACE set, holds the
server's own PID (no shell in between), parses the two printed URLs and stops the server by PID.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
ARTIFACTS = Path(__file__).resolve().parent / "artifacts"
DEFAULT_CELL = REPO / "datasets" / "puma560-sim"


def free_port() -> int:
    """A port with its successor free too (the view and the API)."""
    for _ in range(50):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port + 1))
            except OSError:
                continue
        return port
    raise OSError("no free pair of ports")


def copy_default_cell(tmp_path: Path) -> Path:
    """A copy of the shipped default cell (the shipped dataset is never modified by tests)."""
    target = tmp_path / "puma560-sim"
    shutil.copytree(DEFAULT_CELL, target)
    return target


@dataclass
class Served:
    proc: subprocess.Popen[str]
    view_url: str
    api_url: str
    output: list[str]

    def state(self) -> dict[str, Any]:
        with urllib.request.urlopen(self.api_url, timeout=5) as r:  # noqa: S310 (local test server)
            return json.loads(r.read())

    def per_pose(self) -> dict[str, Any]:
        """GET /api/per-pose: step 6's chart, its pose ids and the pose the 3-D view shows."""
        base, _, query = self.api_url.partition("/api/state")
        with urllib.request.urlopen(f"{base}/api/per-pose{query}", timeout=5) as r:  # noqa: S310
            return json.loads(r.read())


def start(cell: Path | None, workspace: Path, *extra: str, port: int | None = None) -> Served:
    """Start `robocal serve` in a subprocess; returns once both URLs answer."""
    args = [] if cell is None else [str(cell)]
    env = {**os.environ, "ROBOCAL_WORKSPACE": str(workspace), "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", *args, "--port", str(port or free_port()),
                             *extra], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    lines: queue.Queue[str] = queue.Queue()
    output: list[str] = []

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            output.append(line)
            lines.put(line)

    threading.Thread(target=pump, daemon=True).start()
    view = api = None
    deadline = time.monotonic() + 30
    while (view is None or api is None) and time.monotonic() < deadline and proc.poll() is None:
        try:
            line = lines.get(timeout=0.2)
        except queue.Empty:
            continue
        if "http://" in line:
            url = line[line.index("http://"):].split()[0]
            if "/api/" in url:
                api = url
            else:
                view = url
    if view is None or api is None:
        stop(proc)
        raise AssertionError(f"robocal serve did not print its URLs (exit code {proc.poll()}): {''.join(output)}")
    for url in (view, api):
        while True:
            try:
                with urllib.request.urlopen(url, timeout=2):  # noqa: S310
                    break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
    return Served(proc, view, api, output)


def stop(proc: subprocess.Popen[str], *, kill: bool = False) -> int | None:
    """Stop a server started here, by its PID: SIGINT (Ctrl-C), or SIGKILL with kill=True."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGKILL if kill else signal.SIGINT)
        try:
            return proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
    return proc.returncode


@contextlib.contextmanager
def serve(cell: Path | None, workspace: Path, *extra: str) -> Iterator[Served]:
    served = start(cell, workspace, *extra)
    try:
        yield served
    finally:
        code = stop(served.proc)
        assert code == 0, f"robocal serve did not exit cleanly on Ctrl-C ({code}): {''.join(served.output)[-2000:]}"


# ---------------------------------------------------------------------------------------------------
# Screenshots.


def view_region(png: bytes) -> np.ndarray:
    """The 3-D view of a 1280x800 screenshot (BGR), without the docked panel, the notices and the gizmo."""
    import cv2

    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert image is not None, "the screenshot is not a readable PNG"
    return image[160:740, 330:930]


def orange_mask(png: bytes) -> np.ndarray:
    """Pixels of the robot's orange (hue about 30 deg) in the 3-D view."""
    import cv2

    hsv = cv2.cvtColor(view_region(png), cv2.COLOR_BGR2HSV)
    return (hsv[..., 0] >= 10) & (hsv[..., 0] <= 25) & (hsv[..., 1] >= 120) & (hsv[..., 2] >= 110)


def colours(png: bytes) -> int:
    """Distinct colours in the 3-D view: a blank (or grid-only) canvas has few."""
    return len(np.unique(view_region(png).reshape(-1, 3), axis=0))


def saturated(png: bytes) -> int:
    """Strongly coloured pixels in the 3-D view (the frames' red, green and blue axes, the robot's orange):
    few while the scene is still fading in."""
    import cv2

    hsv = cv2.cvtColor(view_region(png), cv2.COLOR_BGR2HSV)
    return int(((hsv[..., 1] >= 150) & (hsv[..., 2] >= 100)).sum())


def drawn(png: bytes) -> bool:
    """The 3-D view is drawn: many colours, and the frames in full colour (not blank, not fading in)."""
    return colours(png) > 200 and saturated(png) > 1500


def screenshot_when(page: Any, path: Path, ready: Callable[[bytes], bool], timeout_s: float = 15.0) -> bytes:
    """Take screenshots until `ready(png)` holds (WebGL in SwiftShader needs a moment); save the last."""
    deadline = time.monotonic() + timeout_s
    while True:
        page.mouse.move(640, 795)  # no hover tooltip over the panel
        png = page.screenshot()
        if ready(png) or time.monotonic() > deadline:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(png)
            return png
        page.wait_for_timeout(250)


def open_view(browser: Any, served: Served) -> Any:
    """A 1280x800 page on the served workbench, once its 3-D canvas is there."""
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    page.goto(served.view_url)
    page.wait_for_selector("canvas")
    return page


def choose_file(page: Any, button: Any, path: Path, attempts: int = 3) -> None:
    """Click an upload button and give its file chooser `path`; a click that lands while the panel still
    moves (a folder opening, on a loaded machine) opens no chooser, so it is tried again."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    for attempt in range(attempts):
        try:
            with page.expect_file_chooser(timeout=10000) as chooser:
                button.click()
            chooser.value.set_files(str(path))
            return
        except PlaywrightTimeout:
            if attempt == attempts - 1:
                raise


def wait_for_state(served: Served, ready: Callable[[dict[str, Any]], bool], timeout_s: float = 120.0) -> dict[str, Any]:
    """Poll GET /api/state until `ready(state)` holds; the last state's job in the failure message."""
    deadline = time.monotonic() + timeout_s
    while True:
        state = served.state()
        if ready(state):
            return state
        assert time.monotonic() < deadline, f"timed out; last state: {state.get('job')}"
        time.sleep(0.25)


def step_state(state: dict[str, Any], title: str) -> dict[str, Any]:
    """The status of the step titled `title` in a GET /api/state answer (its `steps` map is keyed by number)."""
    from app.steps import step_number

    return state["steps"][str(step_number(title))]


def goto_step(page: Any, title: str) -> None:
    """Click the step's button in the step list (the step named by its title, app.steps.STEPS) and wait for its
    panel (a folder of the same title) to open."""
    from app.steps import step_number

    # playwright writes the pattern between slashes: a title's own slash ("Hand/eye") is escaped
    title = re.compile(rf"^{step_number(title)}\. {re.escape(title)}$".replace("/", r"\/"))
    page.get_by_role("button", name=title).click()
    page.get_by_text(title).nth(1).wait_for()


# ---------------------------------------------------------------------------------------------------
# Step 6's per-pose chart (app/charts.py): plotly draws bars as `.barlayer .trace.bars .point path`.


def bar_of(frame: Any, k: int) -> Any:
    """The k-th pose's "before" position bar (the tall one) of a per-pose chart (a page or frame)."""
    return frame.locator(".subplot.xy .barlayer .trace.bars").first.locator(".point path").nth(k)


def click_bar(page: Any, frame: Any, bar: Any) -> None:
    """A real mouse click on the visible part of `bar` in `frame` (a page or frame locator): on a log axis
    a bar's path reaches far below the plot, which clips it."""
    box, plot = bar.bounding_box(), frame.locator(".draglayer .xy .nsewdrag").first.bounding_box()
    assert box is not None and plot is not None and box["width"] > 2, f"the bar is not drawn: {box}"
    top, bottom = max(box["y"], plot["y"]), min(box["y"] + box["height"], plot["y"] + plot["height"])
    assert bottom - top > 2, f"the bar {box} is not inside the plot {plot}"
    x, y = box["x"] + box["width"] / 2, (top + bottom) / 2
    page.mouse.move(x, y)
    page.wait_for_timeout(100)  # plotly's hover (which the click reports) is throttled
    page.mouse.click(x, y)


def assert_shaded(frame: Any, bar: Any, timeout_s: float = 5.0) -> None:
    """The selected pose's shaded band (a shape behind the bars) comes to span `bar` (the page redraws on
    its next poll)."""
    band = box = None
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        shapes = frame.locator(".shapelayer path")
        band, box = (shapes.first.bounding_box() if shapes.count() else None), bar.bounding_box()
        if band and box and band["x"] <= box["x"] and box["x"] + box["width"] <= band["x"] + band["width"]:
            return
        time.sleep(0.1)
    raise AssertionError(f"the shaded band {band} is not behind the clicked pose's bar {box}")
