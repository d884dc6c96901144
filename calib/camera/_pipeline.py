"""From a folder of images to one calibrated camera: detection, the chosen method, outliers, held-out figures.

This is what `robocal camera calibrate` (and the workbench's Camera step) runs:

1. the board is detected in every image (calib.camera._detect), each image keeping its status and message;
2. "nonlinear" and "opencv" calibrate the usable views directly (calib.camera._bundle.calibrate);
   the book's per-view methods ("tsai", "fast-rac", "perpendicular", Zhuang & Roth (1996) ch. 2 §III-§V)
   calibrate each usable view on its own, a view's failure kept as its message, and the bundle over every
   usable view starts from their consensus (the median fx, fy, centre and k), so that the result is one
   camera for all views. The perpendicular method's premise is known intrinsics (book §V): it takes fx, fy and
   the centre from the prior camera and the bundle holds them;
3. outlier corners are searched for (calib.camera._uncertainty.find_outliers) and, with enough views, the
   calibration is cross-validated: calibrated on alternate halves, each half's camera scoring the other
   half's views (heldout_rms_px) and both compared against their predicted spread (cross_validate).

Every refusal is a CalibrationError that says why and what to do; a wrong camera is never returned.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from calib.camera._board import Board
from calib.camera._bundle import CameraCalibration, calibrate
from calib.camera._detect import Detection, calibration_views, detect_folder
from calib.camera._model import DIST_NAMES, Camera, CameraError, DegenerateViewsError, convert
from calib.camera._tsai import BookCalibration
from calib.camera._uncertainty import CrossValidation, OutlierReport, cross_validate, find_outliers, heldout_rms_px
from calib.errors import CalibrationError

Array = npt.NDArray[np.float64]
log = logging.getLogger(__name__)

#: The methods of `robocal camera calibrate --method`.
CLI_METHODS: tuple[str, ...] = ("nonlinear", "tsai", "fast-rac", "perpendicular", "opencv")
#: The book's per-view methods, which seed the bundle.
BOOK_METHODS: tuple[str, ...] = ("tsai", "fast-rac", "perpendicular")
#: Fewest usable views for a calibration (Zhang's closed form needs 3 planar views).
MIN_VIEWS = 3
#: Fewest usable views for the held-out figures (two halves of at least 3).
MIN_HELDOUT_VIEWS = 6


@dataclass(frozen=True, eq=False)
class BookView:
    """One view calibrated by a book method on its own.

    Attributes:
        name: the image's name.
        result: the view's calibration, or None when the method failed on it.
        message: why it failed ("" when it did not).
    """

    name: str
    result: BookCalibration | None
    message: str = ""


@dataclass(frozen=True, eq=False)
class CameraRun:
    """A camera calibrated from images, with everything a report shows.

    Attributes:
        method: the method asked for (CLI_METHODS); calibration.method is the same.
        board: the board looked for.
        detections: one per image, in name order.
        calibration: the camera over every usable view.
        book_views: the book method's per-view results (empty for nonlinear and opencv).
        start: the camera the bundle started from (the book views' consensus, or the prior), or None.
        outliers: the outlier search (its calibration is the one without them; `calibration` keeps every point).
        cross_validation: the two half-set calibrations compared, or None with too few views.
        heldout: (image name, held-out RMS px) of every view, scored by the half it was not calibrated on.
    """

    method: str
    board: Board
    detections: tuple[Detection, ...]
    calibration: CameraCalibration
    book_views: tuple[BookView, ...]
    start: Camera | None
    outliers: OutlierReport
    cross_validation: CrossValidation | None
    heldout: tuple[tuple[str, float], ...]

    @property
    def heldout_rms_px(self) -> float | None:
        """RMS over the held-out views' RMS (px), or None without cross-validation."""
        if not self.heldout:
            return None
        return float(np.sqrt(np.mean([r**2 for _, r in self.heldout])))


def calibrate_images(source: str | os.PathLike[str], board: Board, *, method: str = "nonlinear",
                     model: str = "opencv5", fix: Collection[str] = ("skew",), prior: Camera | None = None,
                     progress: Callable[[int, int], None] | None = None) -> CameraRun:
    """Detect `board` in every image of `source` and calibrate the camera (see the module docstring).

    Args:
        source: a folder or .zip of images of one camera at one resolution.
        board: the board in the images.
        method: one of CLI_METHODS.
        model: "opencv5", "opencv8" or "book".
        fix: parameters held (calibrate's `fix`).
        prior: a camera to start from (nonlinear, opencv), whose centre and fy/fx the book methods use, and
            whose fx, fy and centre the perpendicular method needs.
        progress: called as progress(done, total) after each image's detection.

    Raises:
        CalibrationError: no images, mixed sizes, too few usable views, a degenerate set, a method that needs
            a prior camera without one (the message says what to do).
    """
    detections = detect_folder(source, board, progress=progress)
    return calibrate_detections(detections, board, method=method, model=model, fix=fix, prior=prior)


def calibrate_detections(detections: Sequence[Detection], board: Board, *, method: str = "nonlinear",
                         model: str = "opencv5", fix: Collection[str] = ("skew",),
                         prior: Camera | None = None) -> CameraRun:
    """:func:`calibrate_images` on detections already made (one per image, all of one image size)."""
    if method not in CLI_METHODS:
        raise CameraError(f"unknown method {method!r}; use one of {', '.join(CLI_METHODS)}")
    if method == "perpendicular" and prior is None:
        raise CameraError("the perpendicular method needs the focal lengths and the image centre of a calibrated "
                          "camera (book §V): give --camera PRIOR.json (calibrate one first with tilted views, "
                          "--method tsai or nonlinear)")
    P, q, names = calibration_views(detections)
    unusable = [d for d in detections if not d.usable]
    if len(P) < MIN_VIEWS:
        counts = ", ".join(f"{sum(d.status == s for d in unusable)} {s}" for s in sorted({d.status for d in unusable}))
        raise DegenerateViewsError(
            f"only {len(P)} of {len(detections)} images show the {board.describe()} board usably ({counts}); "
            f"a calibration needs at least {MIN_VIEWS}, better 10-20 views tilted in different directions: fix "
            "what the per-image messages say, or check board.json against the printed board")
    size = detections[0].image_size_px
    if prior is not None and prior.image_size_px != size:
        raise CameraError(f"the prior camera is for {prior.image_size_px[0]} x {prior.image_size_px[1]} px images but "
                          f"these are {size[0]} x {size[1]} px; give the camera.json of this camera at this resolution")
    start = None if prior is None else _in_model(prior, model)
    book_views: tuple[BookView, ...] = ()
    held = tuple(fix)
    if method in BOOK_METHODS:
        book_views = tuple(_book_view(method, Pv, qv, size, name, prior) for Pv, qv, name in zip(P, q, names,
                                                                                                 strict=True))
        good = [v.result for v in book_views if v.result is not None]
        if not good:
            why = "; ".join(f"{v.name}: {v.message}" for v in book_views[:3]) + (" ..." if len(book_views) > 3 else "")
            raise DegenerateViewsError(f"the {method} method failed on every view ({why}); use --method nonlinear, or "
                                       "views that suit the method")
        start = _consensus(good, size, model)
        if method == "perpendicular":
            held = tuple(dict.fromkeys([*held, "fx", "fy", "cx", "cy"]))
    bundle_method = "opencv" if method == "opencv" else "nonlinear"
    cal = calibrate(P, q, size, method=bundle_method, model=model, names=names, fix=held, initial=start)
    cal = dataclasses.replace(cal, method=method)
    outliers = find_outliers(P, q, size, names=names, fix=held, model=model, method=bundle_method, initial=start)
    cv, heldout = None, ()
    if len(P) >= MIN_HELDOUT_VIEWS:
        try:
            cv = cross_validate(P, q, size, names=names, model=model, fix=held, method=bundle_method, initial=start)
            scores = {}
            for cal_x, views in ((cv.calibration_a, cv.views_b), (cv.calibration_b, cv.views_a)):
                rms = heldout_rms_px(cal_x.camera, [P[i] for i in views], [q[i] for i in views])
                scores.update({names[i]: float(r) for i, r in zip(views, rms, strict=True)})
            heldout = tuple((n, scores[n]) for n in names)
        except CalibrationError as exc:  # a half-set that cannot be calibrated on its own: no held-out figure
            log.warning("no held-out figure: %s", exc)
            cv, heldout = None, ()
    return CameraRun(method, board, tuple(detections), cal, book_views, start, outliers, cv, heldout)


def _in_model(camera: Camera, model: str) -> Camera:
    """`camera` in `model` (converted over the image when its model differs)."""
    return camera if camera.model == model else convert(camera, model=model).camera


def _book_view(method: str, P: Array, q: Array, size: tuple[int, int], name: str, prior: Camera | None) -> BookView:
    """One view by the book's method; a CalibrationError becomes the view's message."""
    from calib.camera._fast_rac import calibrate_fast_rac
    from calib.camera._perpendicular import calibrate_perpendicular
    from calib.camera._tsai import calibrate_tsai

    centre = None if prior is None else (float(prior.K[0, 2]), float(prior.K[1, 2]))
    mu = 1.0 if prior is None else float(prior.K[1, 1] / prior.K[0, 0])
    try:
        if method == "tsai":
            result = calibrate_tsai(P, q, size, mu=mu, centre_px=centre, name=name)
        elif method == "fast-rac":
            result = calibrate_fast_rac(P, q, size, mu=mu, centre_px=centre, name=name)
        else:
            assert prior is not None
            result = calibrate_perpendicular(P, q, size, fx_px=float(prior.K[0, 0]), fy_px=float(prior.K[1, 1]),
                                             centre_px=centre, name=name)
    except CalibrationError as exc:
        return BookView(name, None, str(exc))
    return BookView(name, result)


def _consensus(views: Sequence[BookCalibration], size: tuple[int, int], model: str) -> Camera:
    """The median of the views' fx, fy, centre and k, as a camera of `model` (the bundle's start)."""
    fx, fy, cx, cy, k = (float(np.median([getattr(v.camera, a) for v in views]))
                         for a in ("fx_px", "fy_px", "cx_px", "cy_px", "k_per_px2"))
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    book = Camera(K, np.array([k]), size, "book")
    if model == "book":
        return book
    try:
        return convert(book, model=model).camera
    except CameraError:  # a k that folds over inside the image: start without distortion, the bundle fits it
        return Camera(K, np.zeros(len(DIST_NAMES[model])), size, model)
