"""The image centre by polytope (simplex) search around Tsai's method (Zhuang & Roth 1996, ch. 2 §VIII).

With the true centre and purely radial distortion the RAC holds exactly, so the camera model Tsai fits at
the right centre leaves no residual; at a wrong one it does. The cost of a centre c is the book's sum of
squared model residuals (eq. 2.6.4) of Tsai's linear fit at c, summed over the views; the search is scipy's
Nelder-Mead from the simplex ``c0, c0 + h (1, 0), c0 + h (0, 1)`` (the book's polytope, h = 5-10 px; its
result depends on h, not on the reflection and contraction factors, book L1167-1173). Tsai is re-run at every
cost evaluation (the notes' robust variant of the book's alternation).

Without distortion the cost is flat along a valley (a planar view's homography absorbs a centre shift) and the
centre cannot be found (book L1401); with image noise of about 0.3 px or more the search no longer reaches the
true centre (L1403). Both show in the curvature of the cost at the minimum, which this module turns into a
predicted standard deviation of the centre and a `reliable` flag.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.optimize import minimize

from calib.camera._tsai import Array, CameraInputError, book_residuals, calibrate_tsai, default_centre
from calib.errors import CalibrationError

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class ImageCentreResult:
    """The estimated image centre and how well the data determine it.

    Attributes:
        centre_px: (cx, cy), pixels.
        std_px: (2,) predicted standard deviation of cx and cy from the cost's curvature at the minimum, for
            image noise `noise_px` (the larger of the declared noise and the one the residuals show).
        reliable: False when the data do not determine the centre to `max_std_px` (no distortion, too much
            noise): then keep a nominal or separately calibrated centre.
        cost_px2: the cost (eq. 2.6.4, summed over views) at `centre_px`, px^2.
        noise_px: the image noise the std is computed for.
        evaluations: number of Tsai calibrations the search ran.
        message: what the result means, in words.
    """

    centre_px: tuple[float, float]
    std_px: Array
    reliable: bool
    cost_px2: float
    noise_px: float
    evaluations: int
    message: str


def _cost(views: Sequence[tuple[Array, Array]], image_size_px: tuple[int, int], mu: float,
          centre: Array) -> float:
    """Sum over views of eq. 2.6.4's squared residuals of Tsai's linear fit at `centre`."""
    total = 0.0
    for P, uv in views:
        try:
            fit = calibrate_tsai(P, uv, image_size_px, mu=mu, centre_px=(float(centre[0]), float(centre[1])),
                                 refine=False, min_tilt_deg=0.0)
        except CalibrationError:
            return 1e30  # a centre at which Tsai cannot even run is as bad as it gets
        total += float(np.sum(book_residuals(fit.camera, fit.T_camera_board, P, uv) ** 2))
    return total


def estimate_image_centre(object_points: Sequence[npt.ArrayLike], image_points: Sequence[npt.ArrayLike],
                          image_size_px: tuple[int, int], *, mu: float = 1.0,
                          start_px: tuple[float, float] | None = None, step_px: float = 8.0,
                          noise_px: float = 0.1, max_std_px: float = 1.0) -> ImageCentreResult:
    """Estimate the image centre from planar views by the book's polytope search (§VIII).

    Args:
        object_points: per view, (M_i, 3) board points with z = 0, metres.
        image_points: per view, (M_i, 2) measured pixels, same order.
        image_size_px: (width, height).
        mu: the ratio of scale factors (estimate it first, :mod:`calib.camera._scale_ratio`).
        start_px: the starting centre; default the nominal ((W - 1) / 2, (H - 1) / 2).
        step_px: the initial simplex size h (book: 5-10 px).
        noise_px: the image noise the reliability is judged for (the residuals' own level if larger).
        max_std_px: the predicted std of either coordinate above which the centre is called unreliable.

    Returns:
        The centre, its predicted std and whether the data determine it.

    Raises:
        CameraInputError: no views, or views of different lengths.
    """
    if len(object_points) == 0 or len(object_points) != len(image_points):
        raise CameraInputError(f"image centre search: need one or more views and as many image point arrays, "
                               f"got {len(object_points)} and {len(image_points)}")
    views = [(np.asarray(P, dtype=np.float64), np.asarray(uv, dtype=np.float64))
             for P, uv in zip(object_points, image_points, strict=True)]
    start = np.asarray(default_centre(image_size_px) if start_px is None else start_px, dtype=np.float64)
    # The first evaluation runs every check of Tsai's method on the real input, so bad views fail here, plainly.
    for P, uv in views:
        calibrate_tsai(P, uv, image_size_px, mu=mu, centre_px=(float(start[0]), float(start[1])), refine=False)

    def cost(c: Array) -> float:
        return _cost(views, image_size_px, mu, c)

    simplex = np.array([start, start + [step_px, 0.0], start + [0.0, step_px]])
    sol = minimize(cost, start, method="Nelder-Mead",
                   options={"initial_simplex": simplex, "xatol": 1e-6, "fatol": 1e-12, "maxiter": 400})
    centre = np.asarray(sol.x, dtype=np.float64)
    f0 = float(sol.fun)
    # Curvature of the cost at the minimum by central differences (h = 1 px): cost ~ f0 + d^T H d / 2, and for a
    # least-squares cost H = 2 J^T J, so cov(centre) = sigma^2 (J^T J)^-1 = 2 sigma^2 H^-1.
    h = 1.0
    H = np.empty((2, 2))
    e = np.eye(2) * h
    for i in range(2):
        for j in range(2):
            H[i, j] = (cost(centre + e[i] + e[j]) - cost(centre + e[i] - e[j]) - cost(centre - e[i] + e[j])
                       + cost(centre - e[i] - e[j])) / (4 * h * h)
    n_obs = sum(2 * len(P) for P, _ in views)
    n_par = 8 * len(views) + 2
    sigma = max(noise_px, np.sqrt(f0 / max(n_obs - n_par, 1)))
    flat = np.linalg.eigvalsh(H)[0] <= 0  # no curvature in some direction: a valley, the centre is free along it
    std = np.full(2, np.inf) if flat else np.sqrt(np.diag(2 * sigma**2 * np.linalg.inv(H)))
    reliable = bool(np.all(std <= max_std_px))
    if reliable:
        message = (f"image centre ({centre[0]:.2f}, {centre[1]:.2f}) px, std ({std[0]:.2f}, {std[1]:.2f}) px at "
                   f"{sigma:.2f} px image noise")
    else:
        message = (f"the views do not determine the image centre (predicted std ({std[0]:.3g}, {std[1]:.3g}) px at "
                   f"{sigma:.2f} px image noise): the lens shows too little distortion or the image noise is too "
                   "high (book L1401-1403); keep the nominal centre or calibrate it with the nonlinear method")
        logger.warning(message)
    return ImageCentreResult(centre_px=(float(centre[0]), float(centre[1])), std_px=std, reliable=reliable,
                             cost_px2=f0, noise_px=float(sigma), evaluations=int(sol.nfev), message=message)
