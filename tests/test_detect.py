"""Board detection (calib.camera._detect): render then detect for every board type, the statuses, folders
and zips, and the real photographs of ../shared/datasets (skipped when absent)."""

from __future__ import annotations

import dataclasses
import functools
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calib.camera._board import Board
from calib.camera._detect import DetectionError, calibration_views, detect, detect_folder
from calib.camera._render import render

K = np.array([[800.0, 0.0, 319.5], [0.0, 800.0, 239.5], [0.0, 0.0, 1.0]])
DIST = np.array([-0.15, 0.05, 0.001, -0.001, 0.0])
SIZE = (640, 480)
DATA = Path(__file__).resolve().parents[2] / "shared" / "datasets"

CHESS = Board("chessboard", 9, 6, 0.025)
CHARUCO = Board("charuco", 7, 5, 0.03, marker=0.021, dictionary="DICT_5X5_100")
TAG = Board("marker", dictionary="DICT_APRILTAG_36h11", id=10, size=0.048)


def _pose(board: Board, angles_deg: tuple[float, float, float], z: float, shift: tuple[float, float] = (0, 0),
          ) -> np.ndarray:
    """T_camera_board: the board turned by xyz Euler angles, its centre at (shift, z) in the camera frame."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", angles_deg, degrees=True).as_matrix()
    lo, hi = board.extent()
    centre = np.array([*(0.5 * (lo + hi)), 0.0])
    T[:3, 3] = np.array([shift[0], shift[1], z]) - T[:3, :3] @ centre
    return T


def _project(points: np.ndarray, T: np.ndarray, dist: np.ndarray | None) -> np.ndarray:
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    proj, _ = cv2.projectPoints(points, rvec, T[:3, 3], K, dist)
    return proj.reshape(-1, 2)


POSES = [(20.0, -25.0, 5.0), (-30.0, 20.0, 100.0), (10.0, 35.0, -170.0)]  # the last two turn the board over


@functools.cache
def _view(board: Board, angles: tuple[float, float, float] = POSES[0], z: float = 0.5) -> np.ndarray:
    """A noise-free, distortion-free render (shared by the tests that only need some view of a board)."""
    image = render(board, K, None, _pose(board, angles, z), SIZE)
    image.flags.writeable = False
    return image


@pytest.mark.parametrize(("board", "angles"), [(CHESS, POSES[0]), (CHESS, POSES[1]), (CHESS, POSES[2]),
                                               (CHARUCO, POSES[0]), (CHARUCO, POSES[2]), (TAG, POSES[1]),
                                               (TAG, POSES[2])],
                         ids=["chessboard", "chessboard-quarter-turn", "chessboard-half-turn", "charuco",
                              "charuco-half-turn", "marker-quarter-turn", "marker-half-turn"])
def test_render_then_detect_within_005_px(board: Board, angles: tuple[float, float, float]) -> None:
    """Noise-free renders, lens distortion included: every point found, numbered as DESIGN.md 4a says
    (point 0 stays point 0 when the board is turned), within 0.05 px of its true projection."""
    T = _pose(board, angles, 0.35 if board.type == "marker" else 0.5)
    det = detect(render(board, K, DIST, T, SIZE, supersample=4), board, name="view")
    assert det.status == "found", det.message
    assert det.name == "view" and det.image_size_px == SIZE
    np.testing.assert_array_equal(det.ids, np.arange(board.n_points))
    np.testing.assert_array_equal(det.object_points, board.object_points())
    error = np.linalg.norm(det.image_points - _project(board.object_points(), T, DIST), axis=1)
    assert error.max() < 0.05, error.max()
    assert det.tilt_deg == pytest.approx(np.degrees(np.arccos(T[2, 2])), abs=3.0)


def _disc_centroid(centre_xy: np.ndarray, radius: float, T: np.ndarray) -> np.ndarray:
    """The area centroid of a printed disc's image (pinhole): its projected outline as a polygon."""
    a = np.linspace(0.0, 2.0 * np.pi, 4000, endpoint=False)
    outline = np.column_stack([centre_xy[0] + radius * np.cos(a), centre_xy[1] + radius * np.sin(a), 0.0 * a])
    p = _project(outline, T, None)
    x, y = p[:, 0], p[:, 1]
    cross = x * np.roll(y, -1) - np.roll(x, -1) * y
    area = cross.sum() / 2.0
    return np.array([((x + np.roll(x, -1)) * cross).sum(), ((y + np.roll(y, -1)) * cross).sum()]) / (6.0 * area)


def _relabel(ids: np.ndarray, board: Board, points: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Symmetric circle grids cannot fix point 0 (DESIGN.md 4a): the truth's labelling up to a half turn."""
    flipped = board.n_points - 1 - ids
    if np.abs(points - truth[flipped]).max() < np.abs(points - truth[ids]).max():
        return flipped
    return ids


@pytest.mark.parametrize("board", [Board("circles", 7, 6, 0.025), Board("asymmetric-circles", 4, 11, 0.015),
                                   Board("dots", 8, 7, 0.02, dot_radius=0.004)], ids=lambda b: b.type)
def test_circle_grids_carry_the_perspective_bias_only(board: Board) -> None:
    """Centres are found to the perspective bias of section 2.IX: the centroid of a dot's image is not the
    image of its centre. Measured here at 32 deg tilt, radius 4-6 mm, 0.5 m (no lens distortion, whose
    own bias is of the same kind): the centroid centres lie within 0.01 px (measured 0.003) and the blob
    centres within 0.06 px (measured 0.036-0.054) of the exact area centroid of each dot's image, while
    that centroid is 0.03-0.08 px from the projected centre (the bias calib.camera._dot_bias corrects)."""
    T = _pose(board, POSES[0], 0.5)
    img = render(board, K, None, T, SIZE, supersample=4)
    truth = _project(board.object_points(), T, None)
    centroid_truth = np.array([_disc_centroid(c, board.circle_radius, T) for c in board.object_points()[:, :2]])
    bias = np.linalg.norm(centroid_truth - truth, axis=1)
    assert 0.02 < bias.max() < 0.2  # the bias is there, and small for these dots
    for centres, tolerance in (("centroid", 0.01), ("blob", 0.06)):
        det = detect(img, board, centres=centres)  # type: ignore[arg-type]
        assert det.status == "found", det.message
        ids = _relabel(det.ids, board, det.image_points, truth) if board.type != "asymmetric-circles" else det.ids
        off = np.linalg.norm(det.image_points - centroid_truth[ids], axis=1)
        assert off.max() < tolerance, (centres, off.max(), bias.max())


def test_partial_charuco_view_has_the_right_ids() -> None:
    T = _pose(CHARUCO, (15.0, -20.0, 5.0), 0.3, shift=(0.06, 0.02))  # the board's left part out of view
    det = detect(render(CHARUCO, K, None, T, SIZE), CHARUCO)
    assert det.status == "partial" and det.usable, det.message
    truth = _project(CHARUCO.object_points(), T, None)
    visible = np.nonzero((truth > 8).all(axis=1) & (truth[:, 0] < SIZE[0] - 8) & (truth[:, 1] < SIZE[1] - 8))[0]
    assert 6 <= len(det.ids) < CHARUCO.n_points and set(det.ids) <= set(visible)
    assert np.abs(det.image_points - truth[det.ids]).max() < 0.05
    np.testing.assert_array_equal(det.object_points, CHARUCO.object_points()[det.ids])


def test_statuses() -> None:
    T = _pose(CHESS, POSES[0], 0.5)
    assert detect(np.full((480, 640), 128, np.uint8), CHESS).status == "not found"
    blurred = detect(render(CHESS, K, None, T, SIZE, blur_px=4.0), CHESS)
    assert blurred.status == "blurred" and "blurred" in blurred.message and not blurred.usable
    oblique = detect(_view(CHESS, (80.0, 0.0, 5.0)), CHESS)
    assert oblique.status in ("too oblique", "not found"), oblique.message
    at_76 = detect(_view(CHESS, (76.0, 0.0, 5.0)), CHESS)
    assert at_76.status == "too oblique" and "from face-on" in at_76.message
    img = _view(CHESS)
    for cols, rows in ((7, 6), (11, 6), (9, 4)):
        wrong = detect(img, Board("chessboard", cols, rows, 0.025))
        assert wrong.status == "wrong board" and "found a 9 x 6 chessboard" in wrong.message, wrong.message
        assert f"says {cols} x {rows}" in wrong.message
    cut = _pose(CHESS, (10.0, -10.0, 0.0), 0.35, shift=(0.08, 0.0))
    partial = detect(render(CHESS, K, None, cut, SIZE), CHESS)
    assert partial.status == "not found" and "whole board must be in view" in partial.message
    circles = Board("circles", 7, 6, 0.025)  # OpenCV finds a 6 x 6 grid inside it: the dots beyond tell
    larger = detect(_view(circles), Board("circles", 6, 6, 0.025))
    assert larger.status == "wrong board" and "goes on beyond 6 x 6" in larger.message, larger.message
    other_tag = detect(_view(TAG, POSES[0], 0.35), dataclasses.replace(TAG, id=11))
    assert other_tag.status == "wrong board" and "marker id 10" in other_tag.message


def test_charuco_layout_mismatch_says_which_layout_was_printed() -> None:
    legacy = Board("charuco", 7, 6, 0.03, marker=0.021, dictionary="DICT_5X5_100", legacy=True)
    current = dataclasses.replace(legacy, legacy=False)
    assert detect(_view(legacy), legacy).status == "found"
    det = detect(_view(legacy), current)
    assert det.status == "wrong board" and "pre-4.6 (legacy)" in det.message and '"legacy": true' in det.message
    det = detect(_view(current), legacy)
    assert det.status == "wrong board" and '"legacy": false' in det.message
    smaller = detect(_view(current), Board("charuco", 5, 4, 0.03, marker=0.021, dictionary="DICT_5X5_100"))
    assert smaller.status == "wrong board" and "count its squares" in smaller.message


def test_detect_folder_and_zip(tmp_path: Path) -> None:
    folder = tmp_path / "images"
    folder.mkdir()
    for k, angles in enumerate(POSES[:2]):
        cv2.imwrite(str(folder / f"view{k}.png"), _view(CHESS, angles))
    cv2.imwrite(str(folder / "blank.png"), np.full((480, 640), 200, np.uint8))
    (folder / "notes.txt").write_text("not an image")
    dets = detect_folder(folder, CHESS)
    assert [d.name for d in dets] == ["blank.png", "view0.png", "view1.png"]
    assert [d.status for d in dets] == ["not found", "found", "found"]
    objects, images, names = calibration_views(dets)
    assert names == ["view0.png", "view1.png"] and objects[0].shape == (54, 3) and images[1].shape == (54, 2)
    archive = tmp_path / "images.zip"
    with zipfile.ZipFile(archive, "w") as z:
        for p in sorted(folder.glob("view*.png")):
            z.write(p, f"shots/{p.name}")
    assert [(d.name, d.status) for d in detect_folder(archive, CHESS)] == [("shots/view0.png", "found"),
                                                                          ("shots/view1.png", "found")]
    cv2.imwrite(str(folder / "small.png"), np.zeros((240, 320), np.uint8))
    with pytest.raises(DetectionError, match="different sizes: 3 of 640 x 480 px .* 1 of 320 x 240 px"):
        detect_folder(folder, CHESS)
    (folder / "small.png").write_bytes(b"not a png")
    with pytest.raises(DetectionError, match="small.png cannot be read as an image"):
        detect_folder(folder, CHESS)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DetectionError, match="holds no images"):
        detect_folder(tmp_path / "empty", CHESS)


def _need(folder: str) -> Path:
    path = DATA / folder
    if not path.is_dir():
        pytest.skip(f"{path} is not present")
    return path


def _factory_K() -> np.ndarray:
    return np.array([[607.5931396484375, 0.0, 323.46282958984375], [0.0, 607.574951171875, 243.25529479980469],
                     [0.0, 0.0, 1.0]])  # franka_camera.xml, no distortion


@pytest.mark.realdata
@pytest.mark.parametrize(("folder", "board", "expected"), [
    ("opencv-chessboard-right", Board("chessboard", 9, 6, 0.025), 13),
    ("visp-eye-in-hand", Board("chessboard", 9, 6, 0.0236), 8),
    ("visp-circles", Board("circles", 6, 6, 0.034), 5),
    ("visp-eye-to-hand-apriltag", TAG, 8),
])
def test_real_photographs(folder: str, board: Board, expected: int) -> None:
    dets = detect_folder(_need(folder), board)
    assert len(dets) == expected
    assert [d.status for d in dets] == ["found"] * expected, [(d.name, d.message) for d in dets if d.status != "found"]
    if folder.startswith("visp-eye"):
        # With the factory intrinsics, each view's pose (solvePnP) reprojects to ~0.5 px and has the
        # board's z axis pointing away from the camera: +z into the target (DESIGN.md 4a).
        for d in dets:
            ok, rvec, tvec = cv2.solvePnP(d.object_points, d.image_points, _factory_K(), None,
                                          flags=cv2.SOLVEPNP_IPPE if board.type == "marker" else cv2.SOLVEPNP_ITERATIVE)
            assert ok
            R, _ = cv2.Rodrigues(rvec)
            assert R[2, 2] > 0.5 and tvec[2, 0] > 0.1, (d.name, R[:, 2], tvec.ravel())
            proj, _ = cv2.projectPoints(d.object_points, rvec, tvec, _factory_K(), None)
            assert np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - d.image_points) ** 2, axis=1))) < 1.0
