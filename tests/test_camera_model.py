"""Camera models (calib/camera/_model.py) and camera.json (calib/camera/_io.py).

Tolerances: projection against cv2.projectPoints and the inverse against cv2.undistortPoints to 1e-10 px /
normalized units (both are double-precision evaluations of the same formula); analytic Jacobians against
central differences to 1e-6 relative (the difference quotient's own error at step 1e-6).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from calib.camera._io import CameraFile, read_camera_json, write_camera_json
from calib.camera._model import Camera, CameraError, convert, pixel_grid
from calib.errors import CellError
from tests.helpers import assert_close

K = np.array([[800.0, 0.0, 330.0], [0.0, 780.0, 250.0], [0.0, 0.0, 1.0]])
CAMERAS = {
    "opencv5": Camera(K, [-0.3, 0.12, 0.001, -0.002, -0.02], (640, 480), "opencv5"),
    "opencv8": Camera(K, [0.2, -0.1, 0.001, -0.002, 0.01, 0.5, -0.05, 0.02], (640, 480), "opencv8"),
    "book": Camera(K, [7e-8], (640, 480), "book"),
    "skewed": Camera(K + [[0, 1.5, 0], [0, 0, 0], [0, 0, 0]], [-0.3, 0.12, 0.001, -0.002, -0.02], (640, 480)),
}


def _points(rng: np.random.Generator, n: int = 60) -> np.ndarray:
    return np.column_stack([rng.uniform(-0.3, 0.3, (n, 2)), rng.uniform(0.8, 1.5, n)])


def _cv2_project(cam: Camera, P: np.ndarray, rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    # cv2.projectPoints ignores K's skew entry: add s * y_d to u by hand.
    K0 = cam.K.copy()
    K0[0, 1] = 0.0
    q = cv2.projectPoints(P, rvec, tvec, K0, cam.dist)[0][:, 0]
    q[:, 0] += cam.K[0, 1] * (q[:, 1] - K0[1, 2]) / K0[1, 1]
    return q


@pytest.mark.parametrize("name", ["opencv5", "opencv8", "skewed"])
def test_projection_matches_opencv(name: str) -> None:
    cam = CAMERAS[name]
    P = _points(np.random.default_rng(1))
    ref = _cv2_project(cam, P, np.zeros(3), np.zeros(3))
    assert_close(cam.project(P), ref, atol=1e-10, what="pixels vs cv2.projectPoints")
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.array([0.3, -0.2, 0.1]))[0]
    T[:3, 3] = [0.05, -0.02, 0.3]
    board = P * [0.3, 0.3, 0.0]
    ref = _cv2_project(cam, board, cv2.Rodrigues(T[:3, :3])[0], T[:3, 3])
    assert_close(cam.project_board(T, board), ref, atol=1e-10, what="project_board vs cv2")


@pytest.mark.parametrize("name", ["opencv5", "opencv8", "skewed"])
def test_normalize_matches_opencv_and_inverts_projection(name: str) -> None:
    cam = CAMERAS[name]
    P = _points(np.random.default_rng(2))
    q = cam.project(P)
    xy = cam.normalize(q)
    assert_close(xy, P[:, :2] / P[:, 2:], atol=1e-11, what="normalize(project(p))")
    if cam.K[0, 1] == 0:  # cv2.undistortPoints ignores skew, as projectPoints does
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 500, 1e-16)
        ref = cv2.undistortPoints(q.reshape(-1, 1, 2), cam.K, cam.dist, criteria=crit)[:, 0]
        assert_close(xy, ref, atol=1e-10, what="normalize vs cv2.undistortPoints")
    rays = cam.backproject(q)
    assert_close(np.linalg.norm(rays, axis=1), np.ones(len(q)), atol=1e-15)
    assert_close(np.cross(rays, P), np.zeros_like(P), atol=1e-11, what="rays through the points")


def test_book_model_is_the_books_equation() -> None:
    """Projection satisfies eq. 2.2.21 in the book's own pixel units: X_u = X_d / (1 - k rho^2)."""
    cam = CAMERAS["book"]
    k = cam.dist[0]
    P = _points(np.random.default_rng(3))
    q = cam.project(P)
    X, Y = q[:, 0] - K[0, 2], q[:, 1] - K[1, 2]
    mu = K[1, 1] / K[0, 0]
    rho2 = mu**2 * X**2 + Y**2
    assert_close(X / (1 - k * rho2), K[0, 0] * P[:, 0] / P[:, 2], atol=1e-9, what="x of eq. 2.2.21")
    assert_close(Y / (1 - k * rho2), K[1, 1] * P[:, 1] / P[:, 2], atol=1e-9, what="y of eq. 2.2.21")
    # k > 0 is barrel distortion: points move toward the centre.
    ideal = (P[:, :2] / P[:, 2:]) * [K[0, 0], K[1, 1]]
    assert np.all(np.hypot(X, Y) < np.hypot(*ideal.T))
    assert_close(cam.normalize(q), P[:, :2] / P[:, 2:], atol=1e-14, what="book inverse")


@pytest.mark.parametrize("name", list(CAMERAS))
def test_jacobians_match_central_differences(name: str) -> None:
    cam = CAMERAS[name]
    P = _points(np.random.default_rng(4), 20)
    q, J_theta, J_point = cam.jacobians(P)
    assert_close(q, cam.project(P), atol=1e-12)
    theta = cam.intrinsics()
    for i, pname in enumerate(cam.parameter_names):
        if cam.model == "book" and pname == "skew":
            continue  # the book's model has no skew
        h = 1e-4 / np.abs(J_theta[:, :, i]).max()  # moves the pixels by ~1e-4 px: far above rounding
        e = np.zeros_like(theta)
        e[i] = h
        num = (cam.with_intrinsics(theta + e).project(P) - cam.with_intrinsics(theta - e).project(P)) / (2 * h)
        scale = np.abs(num).max()
        assert_close(J_theta[:, :, i] / scale, num / scale, atol=1e-6, what=f"d pixels / d {pname}")
    for j in range(3):
        e = np.zeros(3)
        e[j] = 1e-6
        num = (cam.project(P + e) - cam.project(P - e)) / 2e-6
        assert_close(J_point[:, :, j] / np.abs(num).max(), num / np.abs(num).max(), atol=1e-6, what="d pixels / d p")


def test_points_outside_the_valid_region_are_refused() -> None:
    # Strong barrel distortion: the radial map folds at r ~ 0.9, inside a wide image.
    cam = Camera(K, [-0.6, 0.0, 0.0, 0.0, 0.0], (1600, 1200))
    with pytest.raises(CameraError, match="outside the camera model's valid region"):
        cam.normalize(np.array([[1590.0, 1190.0]]))
    assert cam.valid_pixels(np.array([[330.0, 250.0], [1590.0, 1190.0]])).tolist() == [True, False]
    book = Camera(K, [-2e-6], (640, 480), "book")  # pincushion: 1 - k rho^2 > 0 always; forward limited
    with pytest.raises(CameraError, match="valid region"):
        book.project(np.array([[1.0, 1.0, 1.0]]))
    barrel_book = Camera(K, [1.5e-5], (640, 480), "book")
    with pytest.raises(CameraError, match="1 - k rho"):
        barrel_book.normalize(np.array([[639.0, 479.0]]))
    with pytest.raises(CameraError, match="behind the camera"):
        cam.project(np.array([[0.0, 0.0, -1.0]]))


def test_bad_cameras_are_refused() -> None:
    with pytest.raises(CameraError, match="takes 5 finite distortion"):
        Camera(K, [0.1, 0.2], (640, 480))
    with pytest.raises(CameraError, match="focal lengths must be positive"):
        Camera(K * [[-1, 1, 1], [1, 1, 1], [1, 1, 1]], [], (640, 480))
    with pytest.raises(CameraError, match="no skew"):
        Camera(CAMERAS["skewed"].K, [0.0], (640, 480), "book")
    with pytest.raises(CameraError, match="unknown camera model"):
        Camera(K, [], (640, 480), "fisheye")


def test_conversion_book_to_opencv_and_back() -> None:
    book = Camera(np.array([[1596.755, 0, 256], [0, 1980.2167, 240], [0, 0, 1]]), [7e-8], (512, 480), "book")
    to_cv = convert(book, model="opencv5")
    # First order k1 = -k fy^2 (notes section 13); the fit adds k2, k3 for the higher orders of the division.
    assert to_cv.camera.dist[0] == pytest.approx(-7e-8 * 1980.2167**2, rel=0.05)
    q = pixel_grid(book.image_size_px, cols=25).reshape(-1, 2)
    diff = np.linalg.norm(to_cv.camera.project(np.column_stack([book.normalize(q), np.ones(len(q))])) - q, axis=1)
    assert to_cv.max_px == pytest.approx(diff.max(), rel=1e-6, abs=1e-9)
    assert to_cv.max_px < 0.01 and to_cv.rms_px <= to_cv.max_px
    back = convert(to_cv.camera, model="book")
    assert back.camera.dist[0] == pytest.approx(7e-8, rel=1e-3)
    assert_close(back.camera.K, book.K, atol=1e-3)
    # A model converted to itself is exact.
    same = convert(CAMERAS["opencv5"], model="opencv5")
    assert same.max_px < 1e-9
    assert_close(same.camera.intrinsics(), CAMERAS["opencv5"].intrinsics(), atol=1e-7)


# --- camera.json ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["opencv5", "opencv8", "book"])
def test_camera_json_round_trip(tmp_path: Path, name: str) -> None:
    cam = CAMERAS[name]
    T = np.eye(4)
    T[:3, 3] = [0.12, 0.0, 0.001]
    cf = CameraFile(cam, 0.21, "nonlinear", {"fx": 0.4, "cx": 0.5}, camera2=CAMERAS["opencv5"], T_camera_camera2=T,
                    rms2_px=0.3, std2={"fy": 0.2})
    write_camera_json(tmp_path / "camera.json", cf)
    back = read_camera_json(tmp_path / "camera.json")
    assert back.camera.model == cam.model and back.camera.image_size_px == cam.image_size_px
    assert_close(back.camera.K, cam.K, atol=0)
    assert_close(back.camera.dist, cam.dist, atol=0)
    assert (back.rms_px, back.method, back.std, back.rms2_px, back.std2) == (0.21, "nonlinear", cf.std, 0.3, cf.std2)
    assert back.camera2 is not None and back.T_camera_camera2 is not None
    assert_close(back.T_camera_camera2, T, atol=0)
    raw = json.loads((tmp_path / "camera.json").read_text())
    assert raw["format"] == "robocal-camera/1"
    if name == "book":
        # The top-level K/dist stay OpenCV's: an OpenCV reader projects like the book model to the stated error.
        opencv = Camera(np.array(raw["K"]), raw["dist"], cam.image_size_px)
        q = pixel_grid(cam.image_size_px, cols=10).reshape(-1, 2)
        rays = np.column_stack([cam.normalize(q), np.ones(len(q))])
        assert np.abs(opencv.project(rays) - q).max() <= raw["book"]["conversion_max_px"] * (1 + 1e-6) + 1e-9
        assert raw["book"]["conversion_max_px"] < 0.05


@pytest.mark.parametrize(("edit", "message"), [
    ({"format": "robocal-camera/2"}, '"format" must be'),
    ({"K": [[1, 0, 0], [0, 1, 0]]}, '"K" must be a 3x3'),
    ({"K": [[500, 0, 320], [0, 500, 240], [0, 0, 2]]}, '"K": K must read'),
    ({"K": [[-500, 0, 320], [0, 500, 240], [0, 0, 1]]}, "focal lengths must be positive"),
    ({"dist": [0.1, 0.2, 0.0]}, '"dist" must hold 0, 4, 5 or 8'),
    ({"dist": [0.1, "x", 0, 0, 0]}, '"dist" must be a finite number'),
    ({"image_size_px": [640.5, 480]}, '"image_size_px" must be'),
    ({"rms_px": -1}, '"rms_px" must not be negative'),
    ({"model": "opencv8"}, '"model" is \'opencv8\' but "dist" has 5'),
    ({"std": {"fx": -0.1}}, '"std.fx" must not be negative'),
    ({"camera2": {"K": [[500, 0, 320], [0, 500, 240], [0, 0, 1]], "dist": []}}, "needs both"),
    ({"camera2": {"K": [[500, 0, 320], [0, 500, 240], [0, 0, 1]], "dist": []}, "T_camera_camera2": np.eye(4).tolist()},
     '"camera2.image_size_px" is missing'),
])
def test_bad_camera_json_names_the_key(tmp_path: Path, edit: dict, message: str) -> None:
    obj = {"format": "robocal-camera/1", "image_size_px": [640, 480], "K": K.tolist(), "dist": [0.1, 0, 0, 0, 0]}
    obj.update(edit)
    (tmp_path / "camera.json").write_text(json.dumps(obj))
    with pytest.raises(CellError, match=re.escape(message)) as info:
        read_camera_json(tmp_path / "camera.json")
    assert str(info.value).startswith("camera.json: ")


def test_camera_json_missing_or_not_json(tmp_path: Path) -> None:
    with pytest.raises(CellError, match="not found"):
        read_camera_json(tmp_path / "camera.json")
    (tmp_path / "camera.json").write_text("{")
    with pytest.raises(CellError, match="cannot be read as JSON"):
        read_camera_json(tmp_path / "camera.json")
