"""Stereo image cells (issue 11; DESIGN.md 4a: camera.json's camera2 and T_camera_camera2, measurements.csv's
image2): a simulated fixed stereo rig watching a board on the flange (`robocal simulate --measure images --stereo`),
measured from both images per row (`robocal measure`), against the truth, against one camera, and identified
against the exact-pose twin; a row the board is found in by one camera only is measured by that camera."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.stats import chi2

from calib import se3
from calib.camera import MeasurementError, board_pose, detect, measure_image_cell, read_board, read_camera_json
from calib.cell import load_cell
from calib.cli import main
from tests.test_image_cells import (
    IMAGE_PX,
    N_CAL,
    N_CAND,
    N_VER,
    TWIN_DRAWS,
    exact_poses,
    heldout_rms_m,
    nees_per_row,
    twin_cell,
)


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(stereo image cell, its measured pose cell), through the CLI."""
    root = tmp_path_factory.mktemp("stereo")
    assert main(["simulate", "--robot", "puma560", "--measure", "images", "--camera", "fixed", "--stereo",
                 "--poses", str(N_CAL), "--verify", str(N_VER), "--candidates", str(N_CAND), "--image-px", *IMAGE_PX,
                 "--seed", "3", "--out", str(root / "images")]) == 0
    assert main(["measure", str(root / "images"), "--out", str(root / "poses")]) == 0
    return root / "images", root / "poses"


def test_the_stereo_cell_is_what_design_4a_describes(rig: tuple[Path, Path]) -> None:
    images, _ = rig
    cell = load_cell(images)
    image2 = cell.extra_columns["image2"]
    assert [bool(s) for s in image2] == [s != "candidate" for s in cell.splits]
    rig_file = read_camera_json(images / "camera.json")
    assert rig_file.camera2 is not None and rig_file.T_camera_camera2 is not None
    assert cell.truth is not None
    truth = cell.truth["images"]["camera"]
    assert np.array_equal(rig_file.T_camera_camera2, truth["T_camera_camera2"])
    assert np.array_equal(rig_file.camera2.K, truth["camera2"]["K"])
    assert not np.array_equal(rig_file.camera2.K, rig_file.camera.K)  # two units, each its own intrinsics
    # Each second image shows the board where the rig puts it: T_camera2_board = T_camera_camera2^-1 T_camera_board.
    board = read_board(images / "board.json")
    for r in (0, N_CAL):
        det = detect(cv2.imread(str(images / image2[r]), cv2.IMREAD_UNCHANGED), board)
        est = board_pose(det.object_points, det.image_points, rig_file.camera2)
        e = se3.pose_error(est.T, se3.inverse(rig_file.T_camera_camera2) @ exact_poses(cell)[r])
        assert float(e @ np.linalg.solve(est.covariance, e)) < chi2.ppf(0.9999, 6)


def test_stereo_poses_agree_with_their_covariances_and_beat_one_camera(rig: tuple[Path, Path]) -> None:
    """NEES per row against the truth as for one camera (mean 6 at 99 %, no row beyond 99.99 %); each row's
    stereo std below the first camera's alone, on its images, in every component."""
    images, poses = rig
    cell = load_cell(poses)
    assert int(cell.measured.sum()) == N_CAL + N_VER
    measured = cell.with_rows(np.flatnonzero(cell.measured))
    nees = nees_per_row(measured)
    n = len(nees)
    assert chi2.ppf(0.005, 6 * n) / n < nees.mean() < chi2.ppf(0.995, 6 * n) / n, nees
    assert nees.max() < chi2.ppf(0.9999, 6), nees
    image_cell = load_cell(images)
    assert image_cell.images is not None and measured.covariances is not None
    camera = read_camera_json(images / "camera.json").camera
    board = read_board(images / "board.json")
    ratios = []
    for k, rid in enumerate(measured.ids):
        det = detect(cv2.imread(str(images / image_cell.images[image_cell.ids.index(rid)]), cv2.IMREAD_UNCHANGED),
                     board)
        mono = board_pose(det.object_points, det.image_points, camera)
        ratios.append(np.sqrt(np.diag(measured.covariances[k]) / np.diag(mono.covariance)))
    ratios = np.array(ratios)
    assert np.all(ratios < 1.0), ratios.max(axis=0)
    assert np.median(ratios[:, :3]) < 0.75  # the position, weakest along depth for one camera


def test_identification_from_stereo_images_reaches_the_exact_pose_twin(rig: tuple[Path, Path]) -> None:
    """Held-out RMS against the true poses within 20 % of the exact-pose twin's mean (or within its 90 % range),
    as tests/test_image_cells.py asks of one hand camera."""
    _, poses = rig
    cell = load_cell(poses)
    after, before, after_true = heldout_rms_m(cell)
    rng = np.random.default_rng(11)
    twins = np.array([heldout_rms_m(twin_cell(cell, rng)) for _ in range(TWIN_DRAWS)])
    assert after_true <= max(1.2 * twins[:, 2].mean(), float(np.quantile(twins[:, 2], 0.9))), (after_true, twins)
    assert after < 0.2 * before


def test_a_row_one_camera_misses_is_measured_by_the_other(rig: tuple[Path, Path], tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    copy = Path(shutil.copytree(rig[0], tmp_path / "copy"))
    blank = np.full((480, 640), 100, np.uint8)
    cv2.imwrite(str(copy / "images" / "cal0001_2.png"), blank)  # camera 2 misses cal0001
    cv2.imwrite(str(copy / "images" / "cal0002.png"), blank)  # camera 1 misses cal0002
    cv2.imwrite(str(copy / "images" / "cal0003.png"), blank)  # both miss cal0003
    cv2.imwrite(str(copy / "images" / "cal0003_2.png"), blank)
    capsys.readouterr()
    assert main(["measure", str(copy), "--out", str(tmp_path / "poses")]) == 0
    out = capsys.readouterr().out
    rows = {line.split()[0]: line.split() for line in out.splitlines() if line.startswith(("cal", "ver"))}
    assert rows["cal0000"][3] == "1+2" and rows["cal0001"][3] == "1" and rows["cal0002"][3] == "2"
    assert rows["cal0003"][2:5] == ["not", "found", "-"]
    assert "cal0001: camera 1: " in out and "the pose is from camera 1 alone" in out
    assert "the pose is from camera 2 alone" in out
    assert "left out of the pose cell (1):" in out and "cal0003 (calibration): not found" in out
    poses = load_cell(tmp_path / "poses")
    assert "cal0003" not in poses.ids and "image2" not in poses.extra_columns
    one = poses.with_rows([poses.ids.index("cal0001"), poses.ids.index("cal0002")])
    assert np.all(nees_per_row(one) < chi2.ppf(0.9999, 6))  # camera 2's pose carried into camera 1's frame


def test_an_image2_column_needs_a_stereo_camera_json(rig: tuple[Path, Path], tmp_path: Path) -> None:
    copy = Path(shutil.copytree(rig[0], tmp_path / "copy"))
    camera = json.loads((copy / "camera.json").read_text())
    del camera["camera2"], camera["T_camera_camera2"]
    (copy / "camera.json").write_text(json.dumps(camera))
    with pytest.raises(MeasurementError, match="image2 column.*one camera"):
        measure_image_cell(load_cell(copy))


def test_stereo_is_for_image_cells(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    capsys.readouterr()
    assert main(["simulate", "--stereo", "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err
    assert "--measure images" in err and "Traceback" not in err


def test_saving_a_stereo_cell_elsewhere_takes_both_cameras_images(rig: tuple[Path, Path], tmp_path: Path) -> None:
    from calib.cell import save_cell

    images, _ = rig
    saved = save_cell(load_cell(images), tmp_path / "copy")
    copy = load_cell(saved.path)
    for first, second in zip(copy.images or (), copy.extra_columns["image2"], strict=True):
        for name in (first, second):
            if name:
                assert (tmp_path / "copy" / name).read_bytes() == (images / name).read_bytes()
    assert measure_image_cell(copy).stereo
