"""Camera models (calib/camera/_model.py) and camera.json (calib/camera/_io.py).

Tolerances: projection against cv2.projectPoints and the inverse against cv2.undistortPoints to 1e-10 px /
normalized units (both are double-precision evaluations of the same formula); analytic Jacobians against
central differences to 1e-6 relative (the difference quotient's own error at step 1e-6).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calib.camera._model import Camera, CameraError, convert, pixel_grid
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
