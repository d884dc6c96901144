"""robocal camera calibrate (calib/cli/camera.py, calib/camera/_pipeline.py, _report.py) end to end on images.

Rendered images (calib.camera.render) of a 9x6 chessboard through a known camera at 14 poses: three nearly
face-on (2-3.5 deg, the perpendicular method's views, which Tsai refuses) and eleven tilted 20-40 deg. The
truth is the book's radial model (k = 3e-7 / px^2) in its OpenCV form (opencv5, conversion error 0.0007 px), so
that --model book has an exact answer too. Noise-free renders detect to about 0.01 px, so K is expected to
0.1 % and the true projection error over the area the boards covered to 0.15 px (measured: 0.09 px, mostly a
centre offset of the order of the renderer-detector agreement, 0.05 px).
"""

from __future__ import annotations

import json
import re
import shutil
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calib.camera import (
    Board,
    Camera,
    CameraFile,
    convert,
    covered,
    pixel_grid,
    projection_difference,
    read_camera_json,
    render,
    write_board,
    write_camera_json,
)
from calib.cli import main

DATASETS = Path(__file__).resolve().parents[2] / "shared" / "datasets"
SIZE = (640, 480)
K = np.array([[620.0, 0.0, 324.0], [0.0, 616.0, 236.0], [0.0, 0.0, 1.0]])
BOOK = Camera(K, [3e-7], SIZE, "book")
TRUTH = convert(BOOK, model="opencv5").camera
BOARD = Board("chessboard", 9, 6, 0.025)
FACE_ON_DEG = (3.0, 2.0, 3.5)
#: Relative error of fx, fy, cx, cy and the true projection error (px, over the covered area) allowed.
K_RTOL = 1e-3
PROJECTION_PX = 0.15


def _poses(rng: np.random.Generator, tilts_deg: list[float], *, azimuth: float | None = None,
           spin_deg: float = 20.0) -> list[np.ndarray]:
    """T_camera_board per tilt, the board 0.33-0.45 m away, turned about an in-plane axis, fully in view."""
    lo, hi = BOARD.extent()
    centre = np.array([*(0.5 * (lo + hi)), 0.0])
    out: list[np.ndarray] = []
    while len(out) < len(tilts_deg):
        az = rng.uniform(0, 2 * np.pi) if azimuth is None else azimuth
        R = (Rotation.from_rotvec(np.radians(tilts_deg[len(out)]) * np.array([np.cos(az), np.sin(az), 0.0]))
             * Rotation.from_euler("z", rng.uniform(-spin_deg, spin_deg), degrees=True))
        T = np.eye(4)
        T[:3, :3] = R.as_matrix()
        T[:3, 3] = np.array([*rng.uniform(-0.05, 0.05, 2), rng.uniform(0.33, 0.45)]) - T[:3, :3] @ centre
        q = TRUTH.project_board(T, BOARD.object_points())
        if q.min() > 10 and q[:, 0].max() < SIZE[0] - 10 and q[:, 1].max() < SIZE[1] - 10:
            out.append(T)
    return out


def _write_images(folder: Path, poses: list[np.ndarray], prefix: str = "v") -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for i, T in enumerate(poses):
        cv2.imwrite(str(folder / f"{prefix}{i:02d}.png"), render(BOARD, TRUTH.K, TRUTH.dist, T, SIZE))


#: The true pixels of the rendered views' corners (the area the boards covered).
_TRUE_PIXELS: list[np.ndarray] = []


@pytest.fixture(scope="module")
def rendered(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder with img/ (14 views), img.zip, board.json and prior.json (the true K, no distortion)."""
    root = tmp_path_factory.mktemp("camera_cli")
    rng = np.random.default_rng(7)
    poses = _poses(rng, [*FACE_ON_DEG, *rng.uniform(20, 40, 11)])
    _TRUE_PIXELS[:] = [TRUTH.project_board(T, BOARD.object_points()) for T in poses]
    _write_images(root / "img", poses)
    with zipfile.ZipFile(root / "img.zip", "w") as z:
        for f in sorted((root / "img").iterdir()):
            z.write(f, f"img/{f.name}")
    write_board(BOARD, root / "board.json")
    write_camera_json(root / "prior.json", CameraFile(Camera(TRUTH.K, np.zeros(5), SIZE)))
    return root


def _calibrate(capsys: pytest.CaptureFixture[str], images: Path, board: Path, out: Path, *extra: str,
               ) -> tuple[int, str, str]:
    rc = main(["camera", "calibrate", str(images), "--board", str(board), "--out", str(out), *extra])
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


@pytest.mark.parametrize(("method", "model"), [("nonlinear", "opencv5"), ("opencv", "opencv5"), ("tsai", "opencv5"),
                                               ("fast-rac", "opencv5"), ("perpendicular", "opencv5"),
                                               ("tsai", "book")])
def test_every_method_recovers_the_rendered_camera(rendered: Path, tmp_path: Path, method: str, model: str,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    images = rendered / ("img.zip" if method == "nonlinear" else "img")
    extra = ["--camera", str(rendered / "prior.json")] if method == "perpendicular" else []
    out = tmp_path / "cam.json"
    rc, text, err = _calibrate(capsys, images, rendered / "board.json", out, "--method", method, "--model", model,
                               *extra)
    assert rc == 0, err
    written = json.loads(out.read_text())
    assert written["method"] == method and written["model"] == model
    camera = read_camera_json(out).camera
    truth = BOOK if model == "book" else TRUTH
    got = camera.intrinsics()[:4]
    assert np.abs(got / truth.intrinsics()[:4] - 1).max() < K_RTOL, got
    if model == "book":
        assert camera.dist[0] == pytest.approx(BOOK.dist[0], rel=0.01)
    error = projection_difference(camera, truth, grid_cols=24).values_px
    inside = covered(_TRUE_PIXELS, pixel_grid(SIZE, cols=24))
    assert np.nanmax(error[inside]) < PROJECTION_PX, np.nanmax(error[inside])
    # The printout: every image's status, the worst images first, parameters with std, outliers, held out.
    assert text.count(": found: chessboard") == 14
    assert f"{method}, {model} model: 14 of 14 images, RMS" in text
    assert "fx " in text and "+- " in text and "outlier corners" in text and "held out:" in text
    rms = [float(m) for m in re.findall(r"^  \S+\.png: ([0-9.]+) px", text, re.MULTILINE)]
    assert rms == sorted(rms, reverse=True) and len(rms) == 10
    if method in ("tsai", "fast-rac", "perpendicular"):  # each view's own result, or why the method failed on it
        assert len(re.findall(rf"^{method} v\d\d\.png: (fx |failed: )", text, re.MULTILINE)) == 14
    if method == "perpendicular":  # only the face-on views suit the small-angle model
        assert text.count("failed: perpendicular method: the board is tilted") == 11
    report = out.with_suffix(".html")
    html = report.read_text(encoding="utf-8")
    assert f"wrote {out} and the report {report}" in text
    for title in ("RMS reprojection error of each image", "Corner residuals over the image", "Projection uncertainty",
                  "Strongest correlations", "Outlier corners"):
        assert title in html
    assert html.count('data-plot="plot-') == 3 and "<script src" not in html
    assert ("The book method on each view" in html) == (method in ("tsai", "fast-rac", "perpendicular"))


@pytest.mark.realdata
def test_opencv_right_camera_photographs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = DATASETS / "opencv-chessboard-right"
    if not folder.is_dir():
        pytest.skip(f"{folder} not present")
    write_board(BOARD, tmp_path / "board.json")
    rc, text, err = _calibrate(capsys, folder, tmp_path / "board.json", tmp_path / "right.json")
    assert rc == 0, err
    cf = read_camera_json(tmp_path / "right.json")
    # The datasets README (OpenCV's findChessboardCorners + cornerSubPix + calibrateCamera): RMS 0.459 px, fx
    # 542.36. robocal's detector refines the corners on a smoothed image and halves the RMS; fx comes out 0.7 %
    # lower (538.66 +- 0.51): the two detectors disagree systematically on these photographs.
    assert cf.rms_px is not None and cf.rms_px < 0.459
    assert cf.camera.K[0, 0] == pytest.approx(542.36, rel=0.01)
    worst = next(line for line in text.splitlines() if line.startswith("  right"))
    assert worst.startswith("  right02.jpg")  # the blurred, 50-deg view
    assert "outlier corners (beyond 4 sigma): right02.jpg point" in text and "held out: 0.2" in text


# --- bad input: per-image messages, exit status 2, no camera.json ------------------------------------------------


def _refused(capsys: pytest.CaptureFixture[str], images: Path, board: Path, out: Path, *extra: str) -> tuple[str, str]:
    rc, text, err = _calibrate(capsys, images, board, out, *extra)
    assert rc == 2 and not out.exists() and not out.with_suffix(".html").exists(), (rc, text, err)
    return text, err


def test_empty_folder_and_missing_folder(rendered: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "empty").mkdir()
    _, err = _refused(capsys, tmp_path / "empty", rendered / "board.json", tmp_path / "c.json")
    assert "holds no images" in err
    _, err = _refused(capsys, tmp_path / "nowhere", rendered / "board.json", tmp_path / "c.json")
    assert "does not exist" in err


def test_images_without_the_board(rendered: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "blank"
    folder.mkdir()
    rng = np.random.default_rng(3)
    for i in range(3):
        cv2.imwrite(str(folder / f"b{i}.png"), np.full((SIZE[1], SIZE[0]), 90 + 40 * i, np.uint8))
    cv2.imwrite(str(folder / "noise.png"), rng.integers(0, 255, (SIZE[1], SIZE[0]), dtype=np.uint8))
    text, err = _refused(capsys, folder, rendered / "board.json", tmp_path / "c.json")
    assert text.count(": not found: ") == 4 and "the image is blank" in text
    assert "only 0 of 4 images show the" in err and "4 not found" in err


def test_mixed_image_sizes(rendered: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "mixed"
    folder.mkdir()
    for name in ("v03.png", "v04.png", "v05.png"):
        shutil.copy(rendered / "img" / name, folder / name)
    image = cv2.imread(str(folder / "v05.png"), cv2.IMREAD_GRAYSCALE)
    cv2.imwrite(str(folder / "v05.png"), cv2.resize(image, (800, 600)))
    _, err = _refused(capsys, folder, rendered / "board.json", tmp_path / "c.json")
    assert "different sizes" in err and "800 x 600" in err


def test_board_json_that_does_not_match(rendered: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "four"
    folder.mkdir()
    for name in ("v03.png", "v04.png", "v05.png", "v06.png"):
        shutil.copy(rendered / "img" / name, folder / name)
    write_board(Board("chessboard", 7, 6, 0.025), tmp_path / "board76.json")
    text, err = _refused(capsys, folder, tmp_path / "board76.json", tmp_path / "c.json")
    # (one view near the image border reads as a board partly out of view instead)
    assert text.count(": wrong board: found a 9 x 6 chessboard (inner corners) but board.json says 7 x 6") >= 3
    assert "only 0 of 4 images" in err and "wrong board" in err


@pytest.mark.parametrize("case", ["translations", "face-on"])
def test_degenerate_sets_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str], case: str) -> None:
    rng = np.random.default_rng(11)
    # Pure translations: one tilt, one azimuth, no spin; face-on: every board parallel to the image.
    tilts = [30.0] * 4 if case == "translations" else [0.0] * 4
    _write_images(tmp_path / "img", _poses(rng, tilts, azimuth=0.7, spin_deg=0.0))
    write_board(BOARD, tmp_path / "board.json")
    text, err = _refused(capsys, tmp_path / "img", tmp_path / "board.json", tmp_path / "c.json")
    assert text.count(": found: ") == 4
    assert "do not determine" in err and "tilt the board" in err


def test_perpendicular_needs_a_prior_camera(rendered: Path, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "three"
    folder.mkdir()
    for name in ("v00.png", "v01.png", "v02.png"):
        shutil.copy(rendered / "img" / name, folder / name)
    _, err = _refused(capsys, folder, rendered / "board.json", tmp_path / "c.json", "--method", "perpendicular")
    assert "--camera PRIOR.json" in err


def test_a_prior_camera_of_another_resolution_is_refused(rendered: Path) -> None:
    from calib.camera import CameraError, calibrate_images

    with pytest.raises(CameraError, match="prior camera is for 800 x 600 px images but these are 640 x 480"):
        calibrate_images(rendered / "img", BOARD, prior=Camera(K, np.zeros(5), (800, 600)))
