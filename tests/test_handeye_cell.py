"""Hand/eye from a cell (issue 12, "robocal handeye CELL"): simulated image cells with the camera on the hand and
fixed, read as flange poses from the robot model and camera poses by PnP, against the simulator's truth.json."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from calib import se3
from calib.cell import Cell, load_cell
from calib.cli import main
from calib.errors import CalibrationError
from calib.handeye import HandEyeError, calibrate_hand_eye, flange_poses, hand_eye_data_from_cell, result_to_json
from calib.identify import calibrate_cell, run_to_json
from calib.models import model_from_dict

Array = npt.NDArray[np.float64]
MOUNTS = ("hand", "fixed")
N_POSES = 10
_BUILT: dict[str, Path] = {}


def _image_cell(mount: str, factory: pytest.TempPathFactory) -> Path:
    """A small rendered image cell (10 views of 640 x 480 px), made through the CLI once per test process."""
    if mount not in _BUILT:
        out = factory.mktemp(mount) / "cell"
        assert main(["simulate", "--robot", "puma560", "--measure", "images", "--camera", mount, "--poses",
                     str(N_POSES), "--verify", "0", "--candidates", "2", "--image-px", "640", "480", "--seed", "3",
                     "--out", str(out)]) == 0
        _BUILT[mount] = out
    return _BUILT[mount]


@pytest.fixture(scope="module", params=MOUNTS)
def image_cell(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> tuple[str, Path]:
    return str(request.param), _image_cell(str(request.param), tmp_path_factory)


def true_flange(cell: Cell) -> Array:
    """(N, 4, 4) T_base_flange of the simulated robot (truth.json's robot_model, its base and flange frames)."""
    assert cell.truth is not None
    return model_from_dict(cell.truth["robot_model"]).fk(None, cell.q)


def true_xy(cell: Cell, mount: str) -> tuple[Array, Array]:
    """The true (X, Y): truth.json's world is T_world_cell . robot . T_tool_marker with the world the board's
    (hand) or the camera's (fixed) and the marker the camera (hand) or the board (fixed)."""
    assert cell.truth is not None
    return np.array(cell.truth["T_tool_marker"]), se3.inverse(np.array(cell.truth["T_world_cell"]))


def exact_pose_cell(cell: Cell) -> Cell:
    """The image cell as a pose cell of its true measured poses (truth.json's full model), no covariances."""
    assert cell.truth is not None and cell.images is not None
    T = model_from_dict(cell.truth["model"]).fk(None, cell.q)
    rows = np.array([bool(s) for s in cell.images])
    positions = np.full((len(cell), 3), np.nan)
    quaternions = np.full((len(cell), 4), np.nan)
    positions[rows], quaternions[rows] = T[rows, :3, 3], se3.quat_from_matrix(T[rows, :3, :3])
    mount = cell.config["measurement"]["mount"]
    config = {**cell.config, "measurement": {"kind": "pose", "measured_from": {"mount": mount}}}
    return Cell(path=None, name=cell.name, robot=cell.robot, kind="pose", joint_names=cell.joint_names,
                joint_limits=cell.joint_limits, ids=cell.ids, splits=cell.splits, q=cell.q, positions=positions,
                quaternions=quaternions, weights=cell.weights, config=config, truth=cell.truth,
                robot_text=cell.robot_text)


def test_noise_free_poses_give_the_true_mount_in_both_directions(image_cell: tuple[str, Path]) -> None:
    # The frame conversions alone (mount -> setup, which pose to invert): exact poses must give the truth to
    # rounding (1e-9 m and rad).
    mount, path = image_cell
    cell = exact_pose_cell(load_cell(path))
    source = hand_eye_data_from_cell(cell, Ts_base_flange=true_flange(cell))
    assert source.setup == {"hand": "eye-in-hand", "fixed": "eye-to-hand"}[mount]
    assert source.data.n == N_POSES and not source.left_out
    result = calibrate_hand_eye(source.data, source.setup)
    X, Y = true_xy(cell, mount)
    assert np.abs(se3.pose_error(result.X, X)).max() < 1e-9
    assert np.abs(se3.pose_error(result.Y, Y)).max() < 1e-9


def test_images_give_the_true_mount_within_the_predicted_covariance(image_cell: tuple[str, Path]) -> None:
    # PnP of rendered images (sensor noise, blur): the answer's error in the metric of its predicted covariance
    # is chi-square with 12 degrees of freedom when the covariance is right; 0.999 quantile (one test in a
    # thousand fails by chance). The error itself is at the PnP's accuracy, far below the robot's 2 mm
    # kinematic errors that the nominal model would add.
    mount, path = image_cell
    cell = load_cell(path)
    source = hand_eye_data_from_cell(cell, Ts_base_flange=true_flange(cell))
    assert source.data.camera_covariances is not None
    result = calibrate_hand_eye(source.data, source.setup)
    X, Y = true_xy(cell, mount)
    e = np.concatenate([se3.pose_error(result.X, X), se3.pose_error(result.Y, Y)])
    nees = float(e @ np.linalg.solve(result.refined.covariance, e))
    assert nees < chi2.ppf(0.999, 12), nees
    assert np.abs(e[[0, 1, 2, 6, 7, 8]]).max() < 1e-4 and np.abs(e[[3, 4, 5, 9, 10, 11]]).max() < 1e-3
    nominal = calibrate_hand_eye(hand_eye_data_from_cell(cell).data, source.setup)
    assert np.linalg.norm(se3.pose_error(nominal.X, X)[:3]) > 10 * np.linalg.norm(e[:3])


def test_identified_flange_poses_fit_an_exact_cell_exactly(tmp_path_factory: pytest.TempPathFactory) -> None:
    # On exact poses the identified robot reproduces every measured pose, so hand/eye on its flange poses has
    # zero residuals (1e-9), where the nominal robot leaves its millimetre kinematic errors.
    cell = exact_pose_cell(load_cell(_image_cell("fixed", tmp_path_factory)))
    result = run_to_json(calibrate_cell(cell, cross_validation="never"))
    F, words = flange_poses(cell, result)
    assert "identified" in words
    source = hand_eye_data_from_cell(cell, result=result)
    assert np.allclose(source.data.Ts_base_flange, F[cell.measured & (cell.splits_array != "candidate")])
    identified = calibrate_hand_eye(source.data, source.setup)
    assert np.abs(identified.residuals).max() < 1e-9
    nominal = calibrate_hand_eye(hand_eye_data_from_cell(cell).data, source.setup)
    assert np.sqrt(np.mean(nominal.residuals[:, :3] ** 2)) > 1e-4
    other = {**result, "nominal_world_parameters": [v * 1.01 for v in result["nominal_world_parameters"]]}
    with pytest.raises(CalibrationError, match="not this cell's robot"):
        flange_poses(cell, other)


def test_a_setup_against_the_mount_is_refused(image_cell: tuple[str, Path]) -> None:
    mount, path = image_cell
    cell = exact_pose_cell(load_cell(path))
    wrong = "eye-to-hand" if mount == "hand" else "eye-in-hand"
    with pytest.raises(HandEyeError, match=f"measurement.mount '{mount}'"):
        hand_eye_data_from_cell(cell, setup=wrong)
    unsaid = cell.replace(config={**cell.config, "measurement": {"kind": "pose"}})
    with pytest.raises(HandEyeError, match="give the setup"):
        hand_eye_data_from_cell(unsaid)
    # a pose cell that does not say takes the given setup
    assert hand_eye_data_from_cell(unsaid, setup=wrong).setup == wrong


def test_robocal_handeye_cell_reports_and_leaves_out_an_unreadable_view(
        tmp_path_factory: pytest.TempPathFactory, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cell_dir = tmp_path / "cell"
    shutil.copytree(_image_cell("hand", tmp_path_factory), cell_dir)
    first = load_cell(cell_dir).images[0]  # type: ignore[index]
    image = cv2.imread(str(cell_dir / first))
    cv2.imwrite(str(cell_dir / first), np.full_like(image, 128))  # no board in this view
    out = tmp_path / "handeye.json"
    assert main(["handeye", str(cell_dir / "cell.json"), "--method", "all", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "left out cal0000" in printed and "inverted to T_camera_target" in printed
    doc = json.loads(out.read_text())
    assert doc["setup"] == "eye-in-hand" and doc["n_poses"] == N_POSES - 1
    assert doc["source"]["mount"] == "hand" and doc["source"]["flange_poses"] == "nominal robot model"
    assert [r["id"] for r in doc["source"]["left_out"]] == ["cal0000"]
    assert "T_flange_camera" in doc and "T_base_target" in doc and "methods" in doc
    assert main(["handeye", str(cell_dir), "--setup", "eye-to-hand", "--out", str(out)]) == 2
    assert "which is eye-in-hand, not eye-to-hand" in capsys.readouterr().err
    assert main(["handeye", str(cell_dir), "--model", "identified", "--out", str(out)]) == 2
    assert "identify the cell first" in capsys.readouterr().err


def test_a_pose_list_still_needs_its_setup(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    poses = tmp_path / "poses.csv"
    poses.write_text("id,x,y,z,qw,qx,qy,qz,cam_x,cam_y,cam_z,cam_qw,cam_qx,cam_qy,cam_qz\n")
    assert main(["handeye", str(poses), "--out", str(tmp_path / "h.json")]) == 2
    assert "give --setup" in capsys.readouterr().err


def moved_world(cell: Cell) -> Cell:
    """The cell with its world frame (board or camera) moved by 1 m and turned by 90 deg about z."""
    S = se3.make_transform(Rotation.from_euler("z", 90, degrees=True).as_matrix(), [1.0, 0.0, 0.0])
    T = S @ cell.Ts_world_measured()
    rows = cell.measured
    positions, quaternions = np.array(cell.positions), np.array(cell.quaternions)
    positions[rows], quaternions[rows] = T[rows, :3, 3], se3.quat_from_matrix(T[rows, :3, :3])
    return cell.replace(positions=positions, quaternions=quaternions)


def test_identification_started_from_handeye_json_reaches_the_same_robot(image_cell: tuple[str, Path],
                                                                         tmp_path: Path) -> None:
    # Noise-free poses, the world 1 m and 90 deg from where it was: hand/eye on the nominal robot gives BASE and
    # TOOL, and identification started there finds the robot the closed-form start finds: the same poses at
    # every row, candidates included, to 1e-9 m and rad (the parameters themselves may differ along the
    # model's redundancy, which the start's frame alignment resolves). The hand/eye start is the closer one.
    mount, path = image_cell
    cell = moved_world(exact_pose_cell(load_cell(path)))
    source = hand_eye_data_from_cell(cell)
    handeye = result_to_json(calibrate_hand_eye(source.data, source.setup))
    plain = calibrate_cell(cell, cross_validation="never")
    started = calibrate_cell(cell, cross_validation="never", handeye=handeye)
    assert started.after.initial.source == "handeye" and plain.after.initial.source == "data"
    assert np.abs(se3.pose_error(started.after.predict(cell.q), plain.after.predict(cell.q))).max() < 1e-9
    assert max(started.after.calibration_rms) < 1e-9
    assert started.before.convergence.cost_history[0] < plain.before.convergence.cost_history[0]
    doc = run_to_json(started)
    assert doc["initial_base_tool"]["source"] == "handeye" and "hand/eye" in doc["initial_base_tool"]["method"]
    other = "eye-to-hand" if mount == "hand" else "eye-in-hand"
    with pytest.raises(CalibrationError, match=f"handeye.json solves {other}"):
        calibrate_cell(cell, cross_validation="never", handeye={**handeye, "setup": other})
    with pytest.raises(CalibrationError, match="not a robocal hand/eye result"):
        calibrate_cell(cell, cross_validation="never", handeye={"setup": source.setup})


def test_robocal_identify_takes_handeye_json(tmp_path_factory: pytest.TempPathFactory, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    from calib.cell import save_cell

    cell_dir = tmp_path / "poses"
    save_cell(exact_pose_cell(load_cell(_image_cell("hand", tmp_path_factory))), cell_dir)
    handeye = tmp_path / "handeye.json"
    assert main(["handeye", str(cell_dir), "--out", str(handeye)]) == 0
    out = tmp_path / "result.json"
    assert main(["identify", str(cell_dir), "--handeye", str(handeye), "--cross-validation", "never",
                 "--no-record", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["initial_base_tool"]["source"] == "handeye" and doc["converged"]
    capsys.readouterr()
    assert main(["identify", str(cell_dir), "--handeye", str(tmp_path / "none.json"), "--out", str(out)]) == 2
    assert "none.json" in capsys.readouterr().err
