"""Synthetic camera images of a board: any board through any OpenCV camera at any pose (the digital twin).

:func:`render` maps each image pixel back onto the board (inverse mapping): the pixel's subsamples are
undistorted to rays with cv2.undistortPoints (the inverse of cv2.projectPoints' distortion, iterated
to 1e-12 at the pixel centres, interpolated bilinearly between them), each ray meets the board plane
z = 0, and the board's pattern, the same raster the printed sheet is made of
(calib.camera._print.board_pattern), is sampled there bilinearly. Averaging the supersample x
supersample subsamples of a pixel anti-aliases the edges (area coverage). Then, in this order:
vignetting and gain/offset (lighting), Gaussian blur (defocus), Gaussian noise, rounding to uint8.

Conventions: pixel (col, row) has its centre at (u, v) = (col, row) (OpenCV's); K = [[fx, s, cx],
[0, fy, cy], [0, 0, 1]], dist in OpenCV's order; T_camera_board is the board's pose in the camera frame
(as solvePnP gives it). A second camera of a stereo rig, or a fixed camera watching a board on a robot,
is just another pose: T_camera2_board = inv(T_camera_camera2) @ T_camera_board.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from calib.camera._board import Board
from calib.camera._print import BoardPattern, board_pattern
from calib.errors import CalibrationError

Array = npt.NDArray[np.float64]
Image = npt.NDArray[np.uint8]
#: Texels per image pixel where the board is nearest to the camera (finer than the subsamples).
_TEXELS_PER_PIXEL = 2.0
#: The largest texture side, texels (memory).
_MAX_TEXTURE_PX = 8192
#: Image rows rendered per chunk (bounds the memory of the subsample arrays).
_ROWS_PER_CHUNK = 64


def _texture_resolution(board: Board, K: Array, T_camera_board: Array) -> float:
    """Texture pixels per metre: _TEXELS_PER_PIXEL texels per image pixel where the board is nearest."""
    lo, hi = board.extent()
    corners = np.array([[lo[0], lo[1], 0, 1], [hi[0], lo[1], 0, 1], [hi[0], hi[1], 0, 1], [lo[0], hi[1], 0, 1]])
    depth = (T_camera_board @ corners.T)[2]
    z_near = max(float(depth.min()), 1e-3 * float(np.abs(depth).max()) + 1e-9)
    ppm = _TEXELS_PER_PIXEL * max(K[0, 0], K[1, 1]) / z_near
    side_m = float(np.max(hi - lo)) + 4.0 * board.point_pitch  # the pattern with its quiet zone
    return min(ppm, _MAX_TEXTURE_PX / side_m)


def _rays(u: Array, v: Array, K: Array, dist: Array) -> tuple[Array, Array]:
    """Normalised undistorted coordinates (x, y) of pixels (u, v): the rays (x, y, 1) in the camera frame."""
    import cv2

    if not np.any(dist):
        y = np.asarray((v - K[1, 2]) / K[1, 1], dtype=np.float64)
        return np.asarray((u - K[0, 2] - K[0, 1] * y) / K[0, 0], dtype=np.float64), y
    pts = np.column_stack([u.ravel(), v.ravel()]).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    xy = np.asarray(cv2.undistortPoints(pts, K, dist, None, None, None, criteria), dtype=np.float64).reshape(-1, 2)
    return xy[:, 0].reshape(u.shape), xy[:, 1].reshape(u.shape)


def _subsample_rays(rows: npt.NDArray[np.intp], width: int, offsets: Array, K: Array, dist: Array
                    ) -> tuple[Array, Array]:
    """Rays (x, y) of every subsample of image rows `rows`, shaped (rows x s, width x s).

    With distortion the rays are undistorted exactly at the pixel centres (and one pixel beyond) and
    interpolated bilinearly to the subsamples: the undistortion is smooth, so this is off by about
    h^2/8 times its second derivative (below 1e-3 px for |k1| < 0.5), at a ninth of the cost.
    """
    s = len(offsets)
    if not np.any(dist):
        uu, vv = np.meshgrid((np.arange(width)[:, None] + offsets).ravel(), (rows[:, None] + offsets).ravel())
        return _rays(uu, vv, K, dist)
    uc, vc = np.meshgrid(np.arange(-1, width + 1, dtype=np.float64), np.arange(rows[0] - 1, rows[-1] + 2,
                                                                              dtype=np.float64))
    xc, yc = _rays(uc, vc, K, dist)
    out_x, out_y = np.empty((len(rows) * s, width * s)), np.empty((len(rows) * s, width * s))
    n_r, n_c = len(rows), width
    for a, ov in enumerate(offsets):
        r0 = 1 + int(np.floor(ov))  # the centre row at or above the subsample, in the padded grid
        fv = ov - np.floor(ov)
        for b, ou in enumerate(offsets):
            c0 = 1 + int(np.floor(ou))
            fu = ou - np.floor(ou)
            for src, dst in ((xc, out_x), (yc, out_y)):
                top = (1 - fu) * src[r0:r0 + n_r, c0:c0 + n_c] + fu * src[r0:r0 + n_r, c0 + 1:c0 + 1 + n_c]
                bottom = (1 - fu) * src[r0 + 1:r0 + 1 + n_r, c0:c0 + n_c] + fu * src[r0 + 1:r0 + 1 + n_r,
                                                                                      c0 + 1:c0 + 1 + n_c]
                dst[a::s, b::s] = (1 - fv) * top + fv * bottom
    return out_x, out_y


def render(board: Board, K: npt.ArrayLike, dist: npt.ArrayLike | None, T_camera_board: npt.ArrayLike,
           image_size_px: tuple[int, int], *, supersample: int = 3, blur_px: float = 0.0, noise_std: float = 0.0,
           gain: float = 1.0, offset: float = 0.0, vignetting: float = 0.0, background: float = 100.0,
           rng: np.random.Generator | None = None, pattern: BoardPattern | None = None) -> Image:
    """A grey image of `board` seen by the camera (K, dist) with the board at T_camera_board.

    Args:
        board: the board.
        K: (3, 3) the camera matrix, px.
        dist: OpenCV distortion coefficients (k1, k2, p1, p2[, k3[, k4, k5, k6]]), or None for none.
        T_camera_board: (4, 4) the board's pose in the camera frame, m.
        image_size_px: (width, height) of the image.
        supersample: subsamples per pixel side (anti-aliasing).
        blur_px: standard deviation of a Gaussian blur, px (0: none).
        noise_std: standard deviation of additive Gaussian noise, grey levels (needs `rng`).
        gain: the white paper's grey level is 255 * gain (before offset and vignetting).
        offset: added to every pixel, grey levels.
        vignetting: relative darkening at the image corners: the light falls off as
            1 - vignetting * (r / r_corner)^2, r measured from the principal point.
        background: grey level where a ray misses the board's sheet, 0-255.
        rng: the noise generator (required when noise_std > 0).
        pattern: the board's raster to sample (default: board_pattern at a resolution fine enough here).

    Returns:
        (height, width) uint8 the image.

    Raises:
        CalibrationError: a bad argument (image size, pose, a noise without rng).
    """
    import cv2

    K = np.asarray(K, dtype=np.float64)
    T = np.asarray(T_camera_board, dtype=np.float64)
    d = np.zeros(5) if dist is None else np.asarray(dist, dtype=np.float64).ravel()
    width, height = (int(x) for x in image_size_px)
    if K.shape != (3, 3) or T.shape != (4, 4) or not (np.all(np.isfinite(K)) and np.all(np.isfinite(T))):
        raise CalibrationError(f"render needs K (3, 3) and T_camera_board (4, 4) of finite numbers, got {K.shape} "
                               f"and {T.shape}")
    if not (1 <= width <= 20000 and 1 <= height <= 20000) or supersample < 1:
        raise CalibrationError(f"render: image size {width} x {height} px and supersample {supersample} must be "
                               "positive (at most 20000 px a side)")
    if noise_std > 0 and rng is None:
        raise CalibrationError("render: noise needs a random generator (rng=np.random.default_rng(seed))")
    if pattern is None:
        pattern = board_pattern(board, _texture_resolution(board, K, T))
    texture = pattern.image.astype(np.float32) / 255.0
    # A ray (x, y, 1) meets the board at b = (bx, by, 1) ~ inv([r1 r2 t]) (x, y, 1), in front of the
    # camera when the third component (1 / depth) is positive; texture pixels are an affine map of b.
    H_board_ray = np.linalg.inv(np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]]))
    G = np.array([[pattern.px_per_m, 0.0, pattern.origin_px[0]], [0.0, pattern.px_per_m, pattern.origin_px[1]],
                  [0.0, 0.0, 1.0]]) @ H_board_ray
    s = supersample
    offsets = (np.arange(s) + 0.5) / s - 0.5
    out = np.empty((height, width), np.float64)
    for row0 in range(0, height, _ROWS_PER_CHUNK):
        rows = np.arange(row0, min(row0 + _ROWS_PER_CHUNK, height))
        x, y = _subsample_rays(rows, width, offsets, K, d)
        w = G[2, 0] * x + G[2, 1] * y + G[2, 2]
        behind = w <= 0
        w[behind] = 1.0
        tex_u = ((G[0, 0] * x + G[0, 1] * y + G[0, 2]) / w).astype(np.float32)
        tex_v = ((G[1, 0] * x + G[1, 1] * y + G[1, 2]) / w).astype(np.float32)
        tex_u[behind] = -1e6  # outside the texture: the background
        sampled = cv2.remap(texture, tex_u, tex_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                            borderValue=background / 255.0)
        out[rows] = sampled.reshape(len(rows), s, width, s).mean(axis=(1, 3), dtype=np.float64)
    image = 255.0 * gain * out
    if vignetting:
        vv, uu = np.mgrid[0:height, 0:width].astype(np.float64)
        r2 = (uu - K[0, 2]) ** 2 + (vv - K[1, 2]) ** 2
        r2_corner = max((c[0] - K[0, 2]) ** 2 + (c[1] - K[1, 2]) ** 2
                        for c in ((0, 0), (width - 1, 0), (0, height - 1), (width - 1, height - 1)))
        image *= 1.0 - vignetting * r2 / r2_corner
    image += offset
    if blur_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), blur_px, borderType=cv2.BORDER_REPLICATE)
    if noise_std > 0:
        assert rng is not None
        image = image + rng.normal(0.0, noise_std, image.shape)
    return np.clip(np.round(image), 0, 255).astype(np.uint8)
