"""Compensation on digital twins (issue 14), inverse verification (book ch. 13 Q7) and `robocal compensate`.

Simulated robots with 2 mm / 2 mrad kinematic errors (PUMA 560 in CPC, UR10 in D-H, an rtb-data KUKA
KR16 URDF and the 7-axis KUKA LBR iiwa URDF) are identified from 40 noisy poses (Type II noise), then
targets the true robot can reach are compensated: where the twin's true robot lands must be within 1.5
times the identification's forward verification RMS of each target, position and orientation, and at
least 5 times better than the uncompensated commands. Bad targets (out of reach, singular, beyond a joint
limit) are reported per target while the others are compensated.
"""

from __future__ import annotations

import csv
import importlib.util
import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from calib import se3
from calib.cell import Cell, load_cell, new_cell, save_cell
from calib.cli import main
from calib.compensate import (
    STATUSES,
    Targets,
    compensate,
    inverse_verification,
    setup_from_result,
    uncompensated_joints,
)
from calib.identify import calibrate_cell, run_to_json
from calib.models import model_to_dict, random_configurations, urdf_model_from_urdf
from calib.sim import noise_preset, perturb_parameters, random_placement, random_tool, simulate, write_simulated_cell

_SPEC = importlib.util.find_spec("rtbdata")
RTB_XACRO = Path(_SPEC.origin).parent / "xacro" if _SPEC and _SPEC.origin else None
URDFS = {"kr16_2": "kuka_description/kuka_kr16/urdf/kr16_2.urdf",
         "iiwa": "kuka_description/kuka_lbr_iiwa/urdf/lbr_iiwa_14_r820.urdf"}
ERROR_M, ERROR_RAD = 0.002, 0.002


def _library_cell(robot: str, directory: Path, seed: int) -> Cell:
    sim = simulate(robot, n_calibration=40, n_verification=20, n_candidates=0, noise=noise_preset("II"),
                   rng=np.random.default_rng(seed), length_m=ERROR_M, angle_rad=ERROR_RAD, camera="none")
    return write_simulated_cell(sim, directory)


def _urdf_cell(label: str, directory: Path, seed: int) -> Cell:
    """A pose cell of an rtb-data URDF robot with a truth.json the twin measures with (as `robocal simulate`
    writes for library robots)."""
    if RTB_XACRO is None:
        pytest.skip("rtb-data is not installed (pip install rtb-data)")
    text = (RTB_XACRO / URDFS[label]).read_text()
    nominal = urdf_model_from_urdf(text, "base_link", "tool0")
    rng = np.random.default_rng(seed)
    true = nominal.with_base_tool(perturb_parameters(nominal, rng, length_m=ERROR_M, angle_rad=ERROR_RAD),
                                  random_placement(rng), random_tool(rng))
    qs = random_configurations(nominal, 60, rng)
    noise = noise_preset("II")
    measured = noise.apply_to_poses(nominal.fk(true, qs), rng)
    truth = {"format": "robocal-truth/1", "model": model_to_dict(nominal, true),
             "noise": {"position_m": noise.position_m, "orientation_rad": noise.orientation_rad,
                       "distribution": noise.distribution}}
    cell = new_cell(name=f"{label} (simulated)", kind="pose", q=qs, positions=measured[:, :3, 3],
                    quaternions=se3.quat_from_matrix(measured), splits=["calibration"] * 40 + ["verification"] * 20,
                    urdf=text, truth=truth,
                    config={"measurement": {"noise": {"position_m": noise.position_std_m,
                                                      "orientation_rad": noise.orientation_std_rad}}})
    return save_cell(cell, directory)


def _identified(cell: Cell) -> dict[str, Any]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # conditioning warnings are not the subject here
        return run_to_json(calibrate_cell(cell, cross_validation="never"))


def _true_targets(cell: Cell, n: int, seed: int) -> tuple[Targets, np.ndarray]:
    """Targets the twin's true robot reaches (configurations within 80 % of the travel), and those joints."""
    from calib.models import model_from_dict

    assert cell.truth is not None
    true = model_from_dict(cell.truth["model"])
    lim = true.joint_limits
    mid, half = lim.mean(axis=1), 0.4 * (lim[:, 1] - lim[:, 0])
    q = np.random.default_rng(seed).uniform(mid - half, mid + half, (n, true.n_joints))
    return Targets(tuple(f"t{i:03d}" for i in range(n)), true.fk(None, q), np.zeros(n, bool)), q


@pytest.mark.parametrize("robot", ["puma560", "ur10", "kr16_2", "iiwa"])
def test_true_robot_lands_within_the_verification_error(robot: str, tmp_path: Path) -> None:
    """Issue 14's acceptance, per target: landing error <= 1.5 x the forward verification RMS (position
    and orientation), the uncompensated RMS at least 5 times larger; and the predicted error agrees with
    the landing error (RMS ratio within 0.5-2: the identified parameters' covariance predicts it)."""
    cell = _library_cell(robot, tmp_path, 2) if robot in ("puma560", "ur10") else _urdf_cell(robot, tmp_path, 2)
    result = _identified(cell)
    setup = setup_from_result(cell, result)
    targets, _ = _true_targets(cell, 20, 5)
    comp = compensate(setup, targets)
    assert np.all(comp.status == "ok"), comp.status
    before = uncompensated_joints(setup, targets)
    assert cell.truth is not None
    iv = inverse_verification(cell.truth, targets.Ts_world_tool, before.q, comp.q)
    after = iv["per_target"]["after"]
    ver = result["verification"]["after"]
    d, r = np.linalg.norm(after[:, :3], axis=1), np.linalg.norm(after[:, 3:], axis=1)
    assert d.max() <= 1.5 * ver["position_rms_m"], (d.max(), ver["position_rms_m"])
    assert r.max() <= 1.5 * ver["orientation_rms_rad"], (r.max(), ver["orientation_rms_rad"])
    b, a = iv["before"], iv["after"]
    assert b["position_rms_m"] >= 5 * a["position_rms_m"] and b["orientation_rms_rad"] >= 5 * a["orientation_rms_rad"]
    ratio = a["position_rms_m"] / float(np.sqrt(np.mean(comp.predicted_error_m**2)))
    assert 0.5 < ratio < 2.0, ratio


@pytest.fixture(scope="module")
def puma_cell(tmp_path_factory: pytest.TempPathFactory) -> Cell:
    directory = tmp_path_factory.mktemp("puma")
    _library_cell("puma560", directory, 3)
    assert main(["identify", str(directory), "--out", str(directory / "result.json"), "--export-urdf",
                 str(directory / "calibrated.urdf"), "--cross-validation", "never"]) == 0
    return load_cell(directory)


def _write_targets(path: Path, ids: list[str], Ts: np.ndarray, seeds: np.ndarray | None,
                   joints: tuple[str, ...]) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["id", "x", "y", "z", "qw", "qx", "qy", "qz", *(joints if seeds is not None else ())])
        quats = se3.quat_from_matrix(Ts)
        for i, rid in enumerate(ids):
            w.writerow([rid, *map(repr, Ts[i, :3, 3].tolist()), *map(repr, quats[i].tolist()),
                        *(map(repr, seeds[i].tolist()) if seeds is not None else ())])


def test_cli_writes_design_4a_and_reports_bad_targets(puma_cell: Cell, tmp_path: Path) -> None:
    """`robocal compensate` with taught start joints: the output columns exactly as DESIGN.md 4a, a JSON
    beside it; a target out of reach, one at the wrist singularity (theta5 = 0) and one whose corrected
    joint 1 would pass its limit are reported with their status, the others reached; the redefined target
    is the nominal controller's FK at the corrected joints times T_flange_tool; the corrected joints put
    the twin's true robot on the target."""
    result = json.loads((puma_cell.path / "result.json").read_text())  # type: ignore[operator]
    setup = setup_from_result(puma_cell, result)
    good, q_good = _true_targets(puma_cell, 8, 1)
    q_sing = np.array([0.4, -0.6, 0.9, 0.3, 0.0, 0.5])
    q_limit = q_good[0].copy()
    q_limit[0] = puma_cell.joint_limits[0, 1] + 2e-3  # 2 mrad beyond: a correction-sized excess
    Ts = np.concatenate([good.Ts_world_tool, setup.identified.fk(None, np.stack([q_sing, q_limit])),
                         se3.translation([5.0, 5.0, 5.0])[None]])
    seeds = np.vstack([q_good + 0.01, q_sing + 0.01, np.clip(q_limit, *puma_cell.joint_limits.T), q_good[0]])
    ids = [*good.ids, "singular", "limit", "far"]
    _write_targets(tmp_path / "targets.csv", ids, Ts, seeds, puma_cell.joint_names)
    out = tmp_path / "corrected.csv"
    assert main(["compensate", str(puma_cell.path), "--targets", str(tmp_path / "targets.csv"), "--out", str(out)]) == 0
    rows = list(csv.DictReader(out.open()))
    assert list(rows[0]) == ["id", *puma_cell.joint_names, "cx", "cy", "cz", "cqw", "cqx", "cqy", "cqz",
                             "predicted_error_m", "predicted_error_rad", "status"]
    status = {r["id"]: r["status"] for r in rows}
    assert {status[i] for i in good.ids} == {"ok"}
    assert (status["singular"], status["limit"], status["far"]) == ("singular", "joint-limit", "unreachable")
    info = json.loads(out.with_suffix(".json").read_text())
    assert info["method"] == "dls" and info["summary"]["status"] == {"ok": 8, "unreachable": 1, "joint-limit": 1,
                                                                      "singular": 1}
    T_flange_tool = np.array(info["T_flange_tool"])
    q = np.array([[float(r[j]) for j in puma_cell.joint_names] for r in rows])
    cx = np.array([[float(r[c]) for c in ("cx", "cy", "cz", "cqw", "cqx", "cqy", "cqz")] for r in rows])
    T_c = se3.transform_from_pq(cx[:, :3], cx[:, 3:])
    nominal = puma_cell.robot_model()
    p = np.array(nominal.nominal)
    p[-6:] = 0.0  # base_link to flange
    np.testing.assert_allclose(T_c, nominal.fk(p, q) @ T_flange_tool, atol=1e-12)
    assert puma_cell.truth is not None
    iv = inverse_verification(puma_cell.truth, Ts[:8], q[:8], q[:8])
    assert iv["after"]["position_max_m"] <= 1.5 * result["verification"]["after"]["position_rms_m"]
    # The calibrated URDF's tool joint is the controller's tool (DESIGN.md 4a): the library robots' CPC frames
    # coincide with the nominal URDF's.
    import yourdfpy

    assert puma_cell.path is not None
    urdf = yourdfpy.URDF.load(str(puma_cell.path / "calibrated.urdf"), load_meshes=False, build_scene_graph=False)
    tool_joint = next(j for j in urdf.robot.joints if j.name == "tool_joint")
    np.testing.assert_allclose(tool_joint.origin, T_flange_tool, atol=1e-9)


def test_every_method_compensates_and_redefined_targets_drive_the_nominal_controller(puma_cell: Cell) -> None:
    """newton, dls, lqr and redefine give the same joints (1e-8 rad) on reachable targets, without seed
    joints; a nominal controller's inverse kinematics of the redefined target returns those joints."""
    from calib.compensate import inverse_kinematics

    setup = setup_from_result(puma_cell, json.loads((puma_cell.path / "result.json").read_text()))  # type: ignore[operator]
    targets, _ = _true_targets(puma_cell, 10, 8)
    comps = {m: compensate(setup, targets, method=m) for m in ("dls", "lqr", "newton", "redefine")}
    for m, c in comps.items():
        assert np.all(c.status == "ok"), m
        assert np.all(c.residual[:, :3] ** 2 < 1e-14), m
    # The same target can have several arm branches; every method must agree with dls where it took the same one.
    for m in ("lqr", "newton", "redefine"):
        same = np.abs(comps[m].q - comps["dls"].q).max(axis=1) < 1e-3
        assert same.sum() >= 8, m
        np.testing.assert_allclose(comps[m].q[same], comps["dls"].q[same], atol=1e-8)
    c = comps["dls"]
    ctrl = setup.controller
    T_world = ctrl.T_world_base @ c.Ts_base_tool
    back = inverse_kinematics(ctrl.world_model(), T_world, c.q + 1e-3)
    np.testing.assert_allclose(back.q, c.q, atol=1e-8)


def test_bad_targets_files_say_what_is_wrong(puma_cell: Cell, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    """Missing columns, a bad quaternion, a decimal comma and a repeated id: an error naming the file, row
    and column, never a traceback."""
    cases = {"id,x,y\nt1,0.1,0.2\n": "no column z",
             "id,x,y,z,qw,qx,qy,qz\nt1,0.1,0.2,0.3,1,1,0,0\n": "norm",
             "id,x,y,z\nt1,0,1,0.2,0.3\n": "decimal comma",
             "id,x,y,z\nt1,0.1,0.2,0.3\nt1,0.1,0.2,0.3\n": "repeats id"}
    for text, expected in cases.items():
        path = tmp_path / "targets.csv"
        path.write_text(text)
        assert main(["compensate", str(puma_cell.path), "--targets", str(path), "--out", str(tmp_path / "o.csv")]) == 2
        err = capsys.readouterr().err
        assert expected in err and "Traceback" not in err, err
    assert set(STATUSES) == {"ok", "unreachable", "joint-limit", "singular"}


def test_position_only_targets(puma_cell: Cell, tmp_path: Path) -> None:
    """A targets.csv with x,y,z only: every target reached in position, its orientation error reported as 0."""
    targets, _ = _true_targets(puma_cell, 5, 9)
    path = tmp_path / "targets.csv"
    with path.open("w") as f:
        f.write("id,x,y,z\n" + "".join(f"{i},{float(T[0, 3])!r},{float(T[1, 3])!r},{float(T[2, 3])!r}\n"
                                       for i, T in zip(targets.ids, targets.Ts_world_tool, strict=True)))
    out = tmp_path / "corrected.csv"
    assert main(["compensate", str(puma_cell.path), "--targets", str(path), "--out", str(out)]) == 0
    rows = list(csv.DictReader(out.open()))
    assert {r["status"] for r in rows} == {"ok"} and all(float(r["predicted_error_rad"]) == 0.0 for r in rows)
