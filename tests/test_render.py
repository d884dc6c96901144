"""The board renderer (calib.camera._render): geometry against an analytic image, the distortion path,
lighting, blur and noise."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calib.camera._board import Board
from calib.camera._render import _rays, _subsample_rays, render
from calib.errors import CalibrationError

K = np.array([[800.0, 0.0, 319.5], [0.0, 800.0, 239.5], [0.0, 0.0, 1.0]])
CHESS = Board("chessboard", 9, 6, 0.025)


def _facing(t: list[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = t
    return T


def test_face_on_chessboard_matches_the_analytic_image() -> None:
    """Face-on, a pixel's grey level is the black area it covers: computed here with 32 x 32 subsamples of
    the exact board (floor of the board coordinates), independently of the renderer's texture."""
    T = _facing([-0.1013, -0.0627, 0.5])  # corners at sub-pixel positions
    img = render(CHESS, K, None, T, (640, 480), supersample=4).astype(np.float64)[120:180, 140:200]
    v, u = np.mgrid[120:180, 140:200].astype(np.float64)
    n = 32
    offsets = (np.arange(n) + 0.5) / n - 0.5
    acc = np.zeros_like(u)
    for a in offsets:
        for b in offsets:
            x = (u + a - K[0, 2]) / K[0, 0] * 0.5 - T[0, 3]
            y = (v + b - K[1, 2]) / K[1, 1] * 0.5 - T[1, 3]
            i, j = np.floor(x / 0.025) + 1, np.floor(y / 0.025) + 1  # square (i, j); (0, 0) is the black corner
            black = ((i + j) % 2 == 0) & (i >= 0) & (i <= 9) & (j >= 0) & (j <= 6)
            acc += np.where(black, 0.0, 255.0)
    acc /= n * n
    # The texture's bilinear sampling smears an edge over half a pixel, so single edge pixels differ by
    # up to ~12 grey levels while the ink (the edge's position) is kept: the mean difference is ~0.
    assert np.abs(img - acc).max() < 16.0
    assert abs(np.mean(img - acc)) < 0.5
    # The edge position along a row: the ink between two square edges equals the analytic one to 0.02 px.
    row = 150 - 120
    assert abs((255.0 - img[row]).sum() - (255.0 - acc[row]).sum()) / 255.0 < 0.02


def test_distorted_rays_invert_project_points() -> None:
    """The rays behind the subsamples reproject (cv2.projectPoints) to the subsamples within 1e-3 px."""
    dist = np.array([-0.3, 0.08, 0.001, -0.001, 0.01])
    offsets = (np.arange(3) + 0.5) / 3 - 0.5
    rows = np.array([0, 1, 2, 240, 478, 479])
    for chunk in (rows[:3], rows[3:4], rows[4:]):
        x, y = _subsample_rays(chunk, 640, offsets, K, dist)
        uu, vv = np.meshgrid((np.arange(640)[:, None] + offsets).ravel(), (chunk[:, None] + offsets).ravel())
        pts = np.column_stack([x.ravel(), y.ravel(), np.ones(x.size)])
        proj, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, dist)
        proj = proj.reshape(-1, 2)
        assert np.abs(proj[:, 0] - uu.ravel()).max() < 1e-3
        assert np.abs(proj[:, 1] - vv.ravel()).max() < 1e-3
    # Without distortion the rays are the pinhole's, exactly.
    x, y = _rays(np.array([319.5, 0.0]), np.array([239.5, 0.0]), K, np.zeros(5))
    np.testing.assert_allclose([x, y], [[0.0, -319.5 / 800], [0.0, -239.5 / 800]], atol=1e-15)


def test_lighting_blur_and_noise() -> None:
    T = _facing([-0.1, -0.0625, 0.5])
    plain = render(CHESS, K, None, T, (640, 480), background=40)
    assert plain[0, 0] == 40  # outside the sheet
    white = plain == 255
    assert white.mean() > 0.2 and (plain == 0).mean() > 0.1
    lit = render(CHESS, K, None, T, (640, 480), gain=0.8, offset=10, background=40)
    assert np.all(lit[white] == 214)  # 255 * 0.8 + 10
    vignetted = render(CHESS, K, None, T, (640, 480), vignetting=0.5, background=255)
    vv, uu = np.mgrid[0:480, 0:640]
    falloff = 1.0 - 0.5 * ((uu - 319.5) ** 2 + (vv - 239.5) ** 2) / (319.5**2 + 239.5**2)
    assert vignetted[0, 0] == 128  # 255 * (1 - 0.5) at the corner, outside the sheet
    assert np.abs(vignetted[white] - 255.0 * falloff[white]).max() <= 0.5 + 1e-9
    blurred = render(CHESS, K, None, T, (640, 480), blur_px=3.0)
    assert np.abs(np.diff(blurred.astype(float), axis=1)).max() < 0.2 * np.abs(np.diff(plain.astype(float),
                                                                                           axis=1)).max()
    rng = np.random.default_rng(4)
    noisy = render(CHESS, K, None, T, (640, 480), noise_std=5.0, rng=rng, gain=0.7)
    inside_white = render(CHESS, K, None, T, (640, 480), gain=0.7) == round(255 * 0.7)
    residual = noisy[inside_white].astype(float) - 255 * 0.7  # 178.5 before rounding to whole grey levels
    assert residual.std() == pytest.approx(5.0, rel=0.02) and abs(residual.mean()) < 0.1
    with pytest.raises(CalibrationError, match="random generator"):
        render(CHESS, K, None, T, (640, 480), noise_std=1.0)


def test_a_second_camera_is_another_pose() -> None:
    """A stereo rig's second camera renders the board at inv(T_camera_camera2) @ T_camera_board; a board
    behind the camera is not drawn."""
    T_camera_board = _facing([-0.1, -0.0625, 0.5])
    T_camera_camera2 = np.eye(4)
    T_camera_camera2[:3, 3] = [0.05, 0.0, 0.0]  # 50 mm baseline to the right
    img2 = render(CHESS, K, None, np.linalg.inv(T_camera_camera2) @ T_camera_board, (640, 480))
    ok, corners = cv2.findChessboardCorners(img2, (9, 6))
    assert ok
    proj, _ = cv2.projectPoints(CHESS.object_points(), np.zeros(3), T_camera_board[:3, 3] - [0.05, 0, 0], K, None)
    # The first corner moved 800 * 0.05 / 0.5 = 80 px left of where the first camera sees it.
    assert np.min(np.linalg.norm(corners.reshape(-1, 2)[[0, -1]] - proj.reshape(-1, 2)[0], axis=1)) < 0.5
    behind = _facing([-0.1, -0.0625, -0.5])
    assert np.all(render(CHESS, K, None, behind, (64, 48), background=77) == 77)
