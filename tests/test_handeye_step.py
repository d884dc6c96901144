"""The workbench Hand/eye step's non-GUI work (app.handeye_step, issue 12 "Interfaces"): solving a cell's camera
mount against the simulator's truth, the verdict, the solved frames' covariance for the 3-D view, saving
handeye.json, and the refusal of a SCARA's parallel axes in words."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from app import handeye_step as he
from calib import se3
from calib.cell import Cell, load_cell
from calib.cli import main
from calib.handeye import DegenerateMotionError, book_linear_axyb
from calib.models import model_from_dict

Array = npt.NDArray[np.float64]


def true_mount(cell: Cell) -> tuple[Array, Array]:
    """The true (X, Y) of a simulated camera cell in the nominal robot's base and flange frames: truth.json's
    measured pose is T_world_cell F_true T_tool_marker, and the true robot's frames are the nominal robot's moved by
    constants (F_true Q^-1 = P F_nominal, exact for a robot without kinematic errors), so X = Q T_tool_marker,
    Y = (T_world_cell P)^-1 (eye-in-hand T_flange_camera, T_base_target; eye-to-hand T_flange_target,
    T_base_camera)."""
    assert cell.truth is not None
    F_true = model_from_dict(cell.truth["robot_model"]).fk(None, cell.q)
    F_nominal = cell.robot_model().fk(None, cell.q)
    Q_inv, P = book_linear_axyb(F_true, F_nominal)
    assert np.abs(F_true @ Q_inv - P @ F_nominal).max() < 1e-9, "the cell's robot has kinematic errors"
    return se3.inverse(Q_inv) @ np.array(cell.truth["T_tool_marker"]), \
        se3.inverse(np.array(cell.truth["T_world_cell"]) @ P)


def _pose_cell(tmp_path: Path, robot: str, poses: int, mount: str = "hand") -> Cell:
    """A simulated pose cell of a camera on the hand or fixed (cell.json measured_from.mount, as a measured image
    cell says), without kinematic errors, with the book's Table 8.5.1 type I noise on the camera poses."""
    out = tmp_path / robot
    assert main(["simulate", "--robot", robot, "--poses", str(poses), "--verify", "0", "--candidates", "0",
                 "--noise", "handeye-I", "--gaussian", "--error-mm", "0", "--error-mrad", "0", "--seed", "2",
                 "--out", str(out)]) == 0
    cell = load_cell(out)
    return cell.replace(config={**cell.config, "measurement": {**cell.config["measurement"],
                                                               "measured_from": {"mount": mount}}})


@pytest.fixture(scope="module")
def hand_cell(tmp_path_factory: pytest.TempPathFactory) -> Cell:
    return _pose_cell(tmp_path_factory.mktemp("hand"), "puma560", 16)


def test_the_solution_holds_the_truth_within_its_predicted_covariance(hand_cell: Cell) -> None:
    # The answer's error in the metric of its predicted covariance is chi-square with 12 degrees of freedom when
    # the covariance is right (0.999 quantile: one run in a thousand fails by chance).
    doc = he.solve(hand_cell, flange="nominal", result=None, method="all")
    assert doc["setup"] == "eye-in-hand" and doc["method"] == "refined" and doc["n_poses"] == 16
    X, Y = true_mount(hand_cell)
    e = np.concatenate([se3.pose_error(np.array(doc["T_flange_camera"]), X),
                        se3.pose_error(np.array(doc["T_base_target"]), Y)])
    nees = float(e @ np.linalg.solve(np.array(doc["uncertainty"]["covariance"]), e))
    assert nees < chi2.ppf(0.999, 12), nees
    assert set(doc["methods"]) >= {"refined", "book-linear", "tsai", "shah"}
    assert doc["source"]["flange"] == "nominal" and doc["time"]
    # 0.25 mm camera noise: a 3-sigma uncertainty of some 0.5 mm is small against a 5 mm target, not against 1 mm
    loose = {**hand_cell.config, "accuracy_target": {"position_m": 5e-3}}
    assert he.verdict(doc, loose).level == "green", he.verdict(doc, loose).text
    # a target the uncertainty cannot meet turns the light amber, and says why
    v = he.verdict(doc, hand_cell.config)
    assert v.level == "amber" and "uncertainty of T_flange_camera" in v.text and "the default target" in v.text


def test_few_poses_are_amber_and_the_flange_choice_needs_an_identification(hand_cell: Cell) -> None:
    few = hand_cell.with_rows(np.arange(5))
    doc = he.solve(few, flange="nominal", result=None, method="refined")
    v = he.verdict(doc, {**few.config, "accuracy_target": {"position_m": 1.0}})
    assert v.level == "amber" and "5 poses: 8 or more" in v.text
    assert "methods" not in doc
    with pytest.raises(he.CalibrationError, match="no identification of this cell"):
        he.solve(few, flange="identified", result=None, method="refined")


def test_a_scara_is_refused_with_what_cannot_be_found(tmp_path: Path) -> None:
    cell = _pose_cell(tmp_path, "scara", 10)
    with pytest.raises(DegenerateMotionError, match="rotation axes \\(nearly\\) parallel") as info:
        he.solve(cell, flange="nominal", result=None, method="refined")
    assert "cannot be found" in str(info.value)


def test_a_cell_without_a_mount_has_no_step() -> None:
    cell = load_cell(Path(__file__).resolve().parents[1] / "datasets" / "puma560-sim")
    assert not he.has_mount(cell)


def test_the_base_origin_covariance_is_the_first_order_map_of_the_unknowns() -> None:
    # the Jacobian of the inverse's origin against central differences of the stated perturbation
    rng = np.random.default_rng(4)
    T = se3.make_transform(Rotation.from_rotvec(rng.normal(size=3)).as_matrix(), rng.normal(size=3))
    J = he.inverse_position_jacobian(T)
    h = 1e-6
    for k in range(6):
        d = np.zeros(6)
        d[k] = h

        def moved(s: float, d: Array = d) -> Array:
            R = Rotation.from_rotvec(s * d[3:]).as_matrix() @ T[:3, :3]
            return se3.inverse(se3.make_transform(R, T[:3, 3] + s * d[:3]))

        numeric = (moved(1.0)[:3, 3] - moved(-1.0)[:3, 3]) / (2 * h)
        assert np.allclose(J[:, k], numeric, atol=1e-8)


def test_saving_keeps_the_previous_solution(hand_cell: Cell, tmp_path: Path) -> None:
    doc = he.solve(hand_cell.with_rows(np.arange(8)), flange="nominal", result=None, method="refined")
    first = he.save_handeye(tmp_path, doc)
    assert first["saved"]["backup"] is None and he.saved_handeye(tmp_path) == first
    second = he.save_handeye(tmp_path, {**doc, "method": "tsai"})
    assert second["saved"]["backup"] == "handeye.previous-1.json"
    assert he.saved_handeye(tmp_path)["method"] == "tsai"  # type: ignore[index]
    assert "the hand/eye solution of " in he.start_words(second) and "UTC (eye-in-hand, method tsai)" in \
        he.start_words(second)
    (tmp_path / he.HANDEYE_FILE).write_text("{not json")
    assert he.saved_handeye(tmp_path) is None


def test_the_solved_frames_put_the_camera_on_the_flange_and_the_base_in_the_world(hand_cell: Cell) -> None:
    doc = he.solve(hand_cell, flange="nominal", result=None, method="refined")
    camera, base = he.solved_frames(doc)
    X, Y = true_mount(hand_cell)
    assert camera.parent == "flange" and np.allclose(camera.T, doc["T_flange_camera"])
    assert base.parent == "world" and np.allclose(base.T, se3.inverse(np.array(doc["T_base_target"])))
    for frame in (camera, base):
        assert np.all(np.linalg.eigvalsh(frame.position_cov) > 0)
    # the base's origin error against its stated covariance (chi-square, 3 degrees of freedom, 0.999)
    e = base.T[:3, 3] - se3.inverse(Y)[:3, 3]
    assert float(e @ np.linalg.solve(base.position_cov, e)) < chi2.ppf(0.999, 3)
    assert np.linalg.norm(camera.T[:3, 3] - X[:3, 3]) < 1e-3


def test_eye_to_hand_puts_the_target_on_the_flange_and_the_base_in_the_cameras_frame(tmp_path: Path) -> None:
    cell = _pose_cell(tmp_path, "puma560", 12, mount="fixed")
    doc = he.solve(cell, flange="nominal", result=None, method="refined")
    assert doc["setup"] == "eye-to-hand"
    X, Y = true_mount(cell)
    target, base = he.solved_frames(doc)
    assert target.label == "target" and np.allclose(target.T, doc["T_flange_target"])
    assert np.allclose(base.T, se3.inverse(np.array(doc["T_base_camera"])))
    for frame, truth in ((target, X), (base, se3.inverse(Y))):  # chi-square, 3 degrees of freedom, 0.999
        e = frame.T[:3, 3] - truth[:3, 3]
        assert float(e @ np.linalg.solve(frame.position_cov, e)) < chi2.ppf(0.999, 3), frame.label


def test_the_flange_poses_can_come_from_the_cells_identification(hand_cell: Cell) -> None:
    from calib.identify import calibrate_cell, run_to_json

    result = run_to_json(calibrate_cell(hand_cell, cross_validation="never"))
    doc = he.solve(hand_cell, flange="identified", result=result, method="refined")
    assert doc["source"]["flange"] == "identified" and "identified" in doc["source"]["flange_poses"]
    # The identified robot was fitted to the same noisy poses, so the answer's error is not independent of them and
    # the chi-square bound does not strictly apply: each component within 5 predicted std (2.7 seen).
    X, Y = true_mount(hand_cell)
    e = np.concatenate([se3.pose_error(np.array(doc["T_flange_camera"]), X),
                        se3.pose_error(np.array(doc["T_base_target"]), Y)])
    std = np.sqrt(np.diag(np.array(doc["uncertainty"]["covariance"])))
    assert np.abs(e / std).max() < 5, e / std
