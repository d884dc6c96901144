"""The Camera step's work: calibrate the cell's camera from images, judge it, and save it into the cell.

Sources (:func:`calibrate`): a folder of images (the cell's own `images/`, or a folder inside the workspace:
:func:`images_folder` refuses paths outside both), a zip of images (uploaded), or the digital twin
(:func:`twin_detections`: views of the cell's board rendered through the camera the cell's images were made
with, truth.json's for a simulated image cell, else the cell's camera.json). The library does the work
(calib.camera: detection with per-image status, the chosen method, outliers, held-out figures); this module
adds what the workbench shows: the thumbnails with detected corners and residual vectors, the true error
when the camera that made the images is known, the coverage of the image, and the verdict.

The run's summary (:data:`SUMMARY_FORMAT`, a JSON object, px and SI) is what the session keeps and restores,
what the scene draws (the camera and every board pose) and, once saved (:func:`save_camera`), what the cell
keeps beside camera.json as :data:`SUMMARY_FILE` for the cell report.
"""

from __future__ import annotations

import datetime as _dt
import io
import json
import logging
import shutil
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from calib.camera import Board, Camera, CameraFile, CameraRun, Detection
from calib.cell import CELL_JSON, Cell
from calib.errors import CalibrationError
from calib.identify import Cancelled
from calib.io import jsonable, save_json_atomic
from calib.report._camera import SUMMARY_FILE, SUMMARY_FORMAT

log = logging.getLogger(__name__)

Array = npt.NDArray[np.float64]

CAMERA_FILE = "camera.json"
#: Views the digital twin renders by default (Zhang's method wants 10-20 tilted views).
TWIN_VIEWS = 12
#: The twin's seed (its views and image noise): the same cell gives the same views every time.
TWIN_SEED = 1
#: Thumbnails shown, and their width in px.
THUMBNAILS = 24
THUMB_WIDTH_PX = 200

# The verdict (camera_verdict). Good needs held-out evidence: with fewer than 6 usable views there are no two
# half-sets to cross-validate (calib.camera._pipeline.MIN_HELDOUT_VIEWS).
#: Fewer usable views than this: amber (Zhang's method is well conditioned from about 10 tilted views).
MIN_GOOD_VIEWS = 10
#: The two half-set cameras may differ by up to this many times their predicted spread (about 1 when the model
#: fits; a wrong distortion model or bad corners push it well above).
MAX_GOOD_CV_RATIO = 2.0
#: Held-out RMS at most this many times the in-sample RMS (over-fitting or a model error shows as a gap).
MAX_GOOD_HELDOUT_RATIO = 1.5
#: In-sample RMS above this (px) is high for sub-pixel corner detection.
MAX_GOOD_RMS_PX = 1.0
#: Fewer than this fraction of the image inside the boards' hull: its rim is extrapolated.
MIN_GOOD_COVERAGE = 0.5


@dataclass(frozen=True, eq=False)
class CameraStepRun:
    """One calibration in the Camera step.

    Attributes:
        run: the library's result.
        summary: the JSON summary (module docstring).
        thumbnails: (image name, PNG bytes) of the first THUMBNAILS images, corners and residuals drawn.
        residual_scale: how many times the residual vectors are lengthened in the thumbnails.
    """

    run: CameraRun
    summary: dict[str, Any]
    thumbnails: tuple[tuple[str, bytes], ...]
    residual_scale: float


# ---------------------------------------------------------------------------------------------------
# The cell's board and cameras.


def cell_board(cell: Cell) -> Board | None:
    """The board of an image cell (cell.json measurement.board), or None for other cells.

    Raises:
        BoardError: the board.json named is missing or invalid.
    """
    from calib.camera import read_board

    if cell.kind != "image" or cell.path is None:
        return None
    name = (cell.config.get("measurement") or {}).get("board", "board.json")
    return read_board(cell.path / str(name))


def board_from_upload(name: str, data: bytes) -> Board:
    """A board from an uploaded board.json.

    Raises:
        BoardError: not UTF-8 JSON, or not a valid board.
    """
    from calib.camera._board import BoardError, board_from_dict

    try:
        obj = json.loads(data.decode("utf-8-sig"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BoardError(f"is not a board.json (JSON text): {exc}", file=name) from exc
    return board_from_dict(obj, label=name)


def cell_camera(cell: Cell) -> CameraFile | None:
    """The camera.json an image cell names (measurement.camera), or None (not an image cell, or no file)."""
    from calib.camera import read_camera_json

    if cell.kind != "image" or cell.path is None:
        return None
    path = cell.path / str((cell.config.get("measurement") or {}).get("camera", CAMERA_FILE))
    return read_camera_json(path) if path.is_file() else None


def true_camera(cell: Cell) -> Camera | None:
    """The camera a simulated image cell's images were rendered with (truth.json "images"), or None."""
    from calib.camera import camera_file_from_json

    spec = (cell.truth or {}).get("images") if isinstance(cell.truth, dict) else None
    if not isinstance(spec, dict) or not isinstance(spec.get("camera"), dict):
        return None
    return camera_file_from_json(spec["camera"], "truth.json images.camera").camera


def twin_camera(cell: Cell) -> tuple[Camera, str] | None:
    """The camera the digital twin renders through, and where it comes from; None when the cell has none."""
    truth = true_camera(cell)
    if truth is not None:
        return truth, "the simulated cell's true camera (truth.json)"
    stated = cell_camera(cell)
    if stated is not None:
        return stated.camera, "the cell's camera.json"
    return None


# ---------------------------------------------------------------------------------------------------
# Sources.


def images_folder(text: str, cell_dir: Path, workspace: Path) -> Path:
    """The folder (or .zip) of images named by `text`: relative to the cell directory, or absolute; it must lie
    inside the cell directory or the workspace.

    Raises:
        CalibrationError: empty, outside both, or not an existing folder or zip file.
    """
    text = text.strip()
    if not text:
        raise CalibrationError("give the folder of images: 'images' (the cell's own) or a folder in the workspace")
    path = (cell_dir / text).resolve()
    roots = (cell_dir.resolve(), workspace.resolve())
    if not any(path == root or path.is_relative_to(root) for root in roots):
        raise CalibrationError(f"{text} is outside the cell directory and the workspace ({workspace}); copy the "
                               "images into the workspace, or upload them as a zip")
    if not (path.is_dir() or (path.is_file() and zipfile.is_zipfile(path))):
        raise CalibrationError(f"{text} is not a folder (or zip file) of images; give a folder inside the cell "
                               f"directory or the workspace, such as 'images'")
    return path


def twin_poses(board: Board, camera: Camera, n: int, rng: np.random.Generator) -> Array:
    """(n, 4, 4) T_camera_board of `n` views for calibration: the board tilted 15-45 degrees about a random
    in-plane axis and turned about its normal, 40-60 % of the image wide, its centre moved in turn towards each
    corner, each edge and the middle of the image (so that the views cover it), wholly inside (2 % margin)."""
    from scipy.spatial.transform import Rotation

    lo, hi = board.extent()
    centre = np.array([*(0.5 * (lo + hi)), 0.0])
    width_m = float(np.max(hi - lo))
    w, h = camera.image_size_px
    fx, fy, cx, cy = (float(camera.K[i, j]) for i, j in ((0, 0), (1, 1), (0, 2), (1, 2)))
    corners = np.array([[lo[0], lo[1], 0], [hi[0], lo[1], 0], [hi[0], hi[1], 0], [lo[0], hi[1], 0]])
    margin = 0.02 * w
    towards = [(-1, -1), (1, 1), (1, -1), (-1, 1), (0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)]
    Ts: list[Array] = []
    for k in range(n):
        ox, oy = towards[k % len(towards)]
        for attempt in range(100):
            shrink = 1.0 - attempt / 100  # towards the middle when the view does not fit
            azimuth = rng.uniform(0, 2 * np.pi)
            tilt = np.radians(rng.uniform(15, 45)) * np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
            R = (Rotation.from_rotvec(tilt) * Rotation.from_euler("z", rng.uniform(-np.pi, np.pi))).as_matrix()
            fraction = rng.uniform(0.4, 0.6)
            z = fx * width_m / (fraction * w)
            u = w / 2 + shrink * ox * (1 - fraction) * w / 2
            v = h / 2 + shrink * oy * (h - fraction * w * h / w) / 2
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = np.array([(u - cx) * z / fx, (v - cy) * z / fy, z]) - R @ centre
            try:
                q = camera.project_board(T, corners)
            except CalibrationError:  # outside the model's valid region
                continue
            if q.min() >= margin and q[:, 0].max() <= w - 1 - margin and q[:, 1].max() <= h - 1 - margin:
                Ts.append(T)
                break
        else:
            raise CalibrationError(f"the {board.describe()} board does not fit tilted views into the {w} x {h} px "
                                   "image of this camera; check board.json against the camera")
    return np.array(Ts)


def twin_detections(board: Board, camera: Camera, n: int, rng: np.random.Generator, *,
                    progress: Callable[[int, int], None] | None = None,
                    ) -> tuple[tuple[Detection, ...], dict[str, npt.NDArray[np.uint8]]]:
    """Render `n` views of `board` through `camera` (mild blur and noise, as the simulated cells' images) and
    detect the board in each: the detections and the images by name."""
    from calib.camera import detect, render

    detections, images = [], {}
    for k, T in enumerate(twin_poses(board, camera, n, rng)):
        name = f"twin{k:02d}.png"
        image = render(board, camera.K, camera.dist if camera.model != "book" else None, T, camera.image_size_px,
                       supersample=2, blur_px=0.8, noise_std=2.0, rng=rng)
        detections.append(detect(image, board, name=name))
        images[name] = image
        if progress is not None:
            progress(k + 1, n)
    return tuple(detections), images


def _read_images(source: Path, names: list[str]) -> dict[str, npt.NDArray[np.uint8]]:
    """Grey images `names` of a folder or zip (those that decode)."""
    import cv2

    out = {}
    z = zipfile.ZipFile(source) if source.is_file() else None
    try:
        for name in names:
            data = z.read(name) if z is not None else (source / name).read_bytes()
            img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
            if img is not None:
                out[name] = img
    finally:
        if z is not None:
            z.close()
    return out


# ---------------------------------------------------------------------------------------------------
# Calibrating.


def calibrate(board: Board, *, source: Path | None = None, twin: tuple[Camera, int, int] | None = None,
              label: str, method: str = "nonlinear", model: str = "opencv5", prior: Camera | None = None,
              truth: Camera | None = None, progress: Callable[[float, str], None] | None = None,
              cancelled: Callable[[], bool] = lambda: False) -> CameraStepRun:
    """Calibrate from a folder or zip (`source`) or from the twin (`twin` = (camera, views, seed)).

    Args:
        board: the board in the images.
        source: a folder or zip file of images.
        twin: render this many views through this camera, with this seed, instead.
        label: the source in words (shown and saved).
        method, model: as `robocal camera calibrate`'s (calib.camera._pipeline.CLI_METHODS, calib.camera.MODELS).
        prior: the camera the perpendicular method takes its focal lengths and centre from.
        truth: the camera that made the images, when known: the summary then states the true error.
        progress: progress(fraction, words).
        cancelled: polled between images; True stops the job (Cancelled).

    Raises:
        CalibrationError: what the library refuses (no images, mixed sizes, a board not found, too few or
            degenerate views); Cancelled.
    """
    from calib.camera import detect_folder
    from calib.camera._pipeline import calibrate_detections

    def detected(done: int, total: int) -> None:
        if cancelled():
            raise Cancelled("the camera calibration was cancelled")
        if progress is not None:
            progress(0.7 * done / total, f"detecting the board: {done} of {total} images")

    if twin is not None:
        camera, n, seed = twin
        detections, images = twin_detections(board, camera, n, np.random.default_rng(seed), progress=detected)
        truth = camera
    else:
        assert source is not None
        detections = detect_folder(source, board, progress=detected)
        images = {}
    if progress is not None:
        progress(0.75, f"calibrating ({method}, {model}) from {sum(d.usable for d in detections)} usable images")
    run = calibrate_detections(detections, board, method=method, model=model, fix=("skew",),
                               prior=prior if method == "perpendicular" else None)
    if cancelled():
        raise Cancelled("the camera calibration was cancelled")
    if progress is not None:
        progress(0.95, "drawing the thumbnails")
    if source is not None:
        images = _read_images(source, [d.name for d in detections[:THUMBNAILS]])
    scale = residual_scale(run)
    thumbs = thumbnails(run, images, scale)
    return CameraStepRun(run, summarize(run, label=label, truth=truth), thumbs, scale)


def residual_scale(run: CameraRun) -> float:
    """The residual vectors' magnification in the thumbnails: the report's rule (the 95th percentile of their
    lengths drawn as calib.camera._report.ARROW_FRACTION of the image width)."""
    from calib.camera._report import ARROW_FRACTION

    r = np.concatenate(run.calibration.residuals_px)
    typical = float(np.percentile(np.linalg.norm(r, axis=1), 95)) if len(r) else 0.0
    return ARROW_FRACTION * run.calibration.camera.image_size_px[0] / typical if typical > 0 else 1.0


def thumbnails(run: CameraRun, images: dict[str, npt.NDArray[np.uint8]], scale: float
               ) -> tuple[tuple[str, bytes], ...]:
    """PNG thumbnails (THUMB_WIDTH_PX wide) of the first THUMBNAILS images: detected points green, residual
    vectors (observed minus reprojected, times `scale`) red, outlier corners circled magenta."""
    import cv2

    cal = run.calibration
    residuals = dict(zip(cal.names, cal.residuals_px, strict=True))
    outliers: dict[str, list[int]] = {}
    for o in run.outliers.outliers:
        outliers.setdefault(o.name, []).append(o.index)
    out = []
    for d in run.detections[:THUMBNAILS]:
        image = images.get(d.name)
        if image is None:
            continue
        f = THUMB_WIDTH_PX / image.shape[1]
        small = cv2.cvtColor(cv2.resize(image, (THUMB_WIDTH_PX, max(1, round(image.shape[0] * f))),
                                        interpolation=cv2.INTER_AREA), cv2.COLOR_GRAY2BGR)
        r = residuals.get(d.name)
        for k, p in enumerate(d.image_points):
            a = (round(f * p[0]), round(f * p[1]))
            if r is not None:
                tip = p + scale * r[k]
                cv2.line(small, a, (round(f * tip[0]), round(f * tip[1])), (40, 40, 230), 1, cv2.LINE_AA)
            cv2.circle(small, a, 1, (60, 200, 60), -1, cv2.LINE_AA)
        for k in outliers.get(d.name, []):
            if r is not None and 0 <= k < len(d.image_points):
                p = d.image_points[k]
                cv2.circle(small, (round(f * p[0]), round(f * p[1])), 5, (200, 0, 200), 1, cv2.LINE_AA)
        ok, png = cv2.imencode(".png", small)
        if ok:
            out.append((d.name, png.tobytes()))
    return tuple(out)


def summarize(run: CameraRun, *, label: str, truth: Camera | None = None) -> dict[str, Any]:
    """The run's summary (module docstring), with its verdict."""
    from calib.camera import camera_json, covered, projection_difference, projection_uncertainty

    cal = run.calibration
    cam = cal.camera
    held = dict(run.heldout)
    rms_of = dict(zip(cal.names, (float(r) for r in cal.view_rms_px), strict=True))
    import cv2

    unc = projection_uncertainty(cal)
    obs = [d.image_points for d in run.detections if d.usable]
    inside = covered(obs, unc.pixels)
    hull = cv2.convexHull(np.concatenate(obs).astype(np.float32)).reshape(-1, 2)
    true_error = None
    if truth is not None and truth.image_size_px == cam.image_size_px:
        diff = projection_difference(cam, truth)
        true_error = {"rms_px": diff.rms_px, "max_px": diff.max_px}
    summary = {
        "format": SUMMARY_FORMAT,
        "time": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "source": label, "method": run.method, "model": cam.model, "board": run.board.describe(),
        "board_extent_m": [list(v) for v in run.board.extent()],
        "image_size_px": list(cam.image_size_px),
        "images": len(run.detections), "usable": len(cal.names),
        "rms_px": cal.rms_px, "sigma_px": cal.sigma_px, "heldout_rms_px": run.heldout_rms_px,
        "cv_ratio": None if run.cross_validation is None else run.cross_validation.ratio,
        "uncertainty_rms_px": unc.rms_px, "uncertainty_max_px": unc.max_px, "coverage": float(np.mean(inside)),
        "uncertainty_map": {"u_px": unc.pixels[0, :, 0], "v_px": unc.pixels[:, 0, 1],
                            "values_px": [[None if not np.isfinite(x) else float(x) for x in row]
                                          for row in unc.values_px], "inside": inside},
        "hull_px": hull.astype(np.float64),
        "true_error": true_error,
        "camera": camera_json(CameraFile.from_calibration(cal)),
        "parameters": [{"name": n, "value": float(v), "std": float(cal.std[n]), "held": n in cal.fixed}
                       for n, v in zip(cal.parameter_names, cam.intrinsics(), strict=True)],
        "views": [{"name": d.name, "status": d.status, "message": d.message, "rms_px": rms_of.get(d.name),
                   "heldout_px": held.get(d.name), "points": len(d.image_points)} for d in run.detections],
        "outliers": [{"name": o.name, "index": int(o.index), "normalized": float(o.normalized)}
                     for o in run.outliers.outliers],
        "outlier_threshold": float(run.outliers.threshold),
        "Ts_camera_board": {n: T for n, T in zip(cal.names, cal.Ts_camera_board, strict=True)},
        "saved": None,
    }
    summary = jsonable(summary)
    level, text = camera_verdict(summary)
    summary["verdict"] = {"level": level, "text": text}
    return summary


def camera_verdict(summary: dict[str, Any]) -> tuple[str, str]:
    """The Camera step's light ("green" or "amber") and its words, from a summary's evidence: green only when the
    held-out error and the cross-validation say good, with enough views, a low RMS and the image covered."""
    n, rms, held, cv = summary["usable"], summary["rms_px"], summary["heldout_rms_px"], summary["cv_ratio"]
    figures = f"RMS {rms:.3f} px"
    if held is not None and cv is not None:
        figures += f", held out {held:.3f} px, cross-validation ratio {cv:.2f}"
    figures += f", {100 * summary['coverage']:.0f} % of the image covered"
    where = f"{n} of {summary['images']} images ({summary['method']}, {summary['model']}): {figures}"
    problems = []
    if held is None or cv is None:
        problems.append("too few usable images for a held-out check (6 or more are needed)")
    else:
        if cv > MAX_GOOD_CV_RATIO:
            problems.append(f"the two half-set cameras differ by {cv:.1f} times their predicted spread (about 1 when "
                            "the model fits): try another distortion model, or look for bad corners")
        if held > MAX_GOOD_HELDOUT_RATIO * rms:
            problems.append(f"held-out error {held / rms:.1f} times the in-sample error: more varied views, or a "
                            "simpler model")
    if n < MIN_GOOD_VIEWS:
        problems.append(f"few images ({n}; {MIN_GOOD_VIEWS} or more tilted views are better)")
    if rms > MAX_GOOD_RMS_PX:
        problems.append(f"high RMS ({rms:.2f} px; sharp corners give well under {MAX_GOOD_RMS_PX:g} px)")
    if summary["coverage"] < MIN_GOOD_COVERAGE:
        problems.append("poor coverage: the boards cover little of the image, so its rim is extrapolated; add "
                        "views with the board near the corners")
    if problems:
        return "amber", f"Calibrated from {where}. Check: " + "; ".join(problems) + "."
    return "green", f"Calibrated from {where}."


# ---------------------------------------------------------------------------------------------------
# Saving.


def backup_name(cell_dir: Path) -> str:
    """The first free `camera.previous-N.json` in the cell directory."""
    k = 1
    while (cell_dir / f"camera.previous-{k}.json").exists():
        k += 1
    return f"camera.previous-{k}.json"


def save_camera(cell: Cell, summary: dict[str, Any]) -> tuple[Cell, dict[str, Any]]:
    """Write the summary's camera as the cell's camera.json (the previous one copied to camera.previous-N.json
    first, so that nothing saved is lost), the summary as camera-calibration.json, and, for an image cell, point
    cell.json measurement.camera at camera.json (so the Measure step uses it).

    Returns:
        The cell (with its new cell.json) and the summary with "saved" filled in.

    Raises:
        CalibrationError: the camera cannot be written (nothing already saved is changed).
    """
    from calib.camera import camera_file_from_json, write_camera_json

    assert cell.path is not None
    cell_dir = cell.path
    camera = camera_file_from_json(summary["camera"], "the calibrated camera")
    target = cell_dir / CAMERA_FILE
    backup = None
    if target.exists():
        backup = backup_name(cell_dir)
        shutil.copy2(target, cell_dir / backup)
    write_camera_json(target, camera)
    saved = {**summary, "saved": {"file": CAMERA_FILE, "backup": backup,
                                  "time": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")}}
    save_json_atomic(cell_dir / SUMMARY_FILE, saved)
    if cell.kind == "image" and (cell.config.get("measurement") or {}).get("camera") != CAMERA_FILE:
        config = {**cell.config, "measurement": {**cell.config["measurement"], "camera": CAMERA_FILE}}
        cell = cell.replace(config=config)  # validates before anything is written
        save_json_atomic(cell_dir / CELL_JSON, config)
    log.info("saved the calibrated camera in %s (previous one: %s)", target, backup)
    return cell, saved


def zip_to_temp(data: bytes, directory: Path) -> Path:
    """Write an uploaded zip to a file in `directory` (the detector reads files).

    Raises:
        CalibrationError: the upload is not a zip file.
    """
    if not zipfile.is_zipfile(io.BytesIO(data)):
        raise CalibrationError("the upload is not a zip file; zip the folder of calibration images")
    path = directory / "images.zip"
    path.write_bytes(data)
    return path
