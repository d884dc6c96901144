"""The simulator: noise statistics match the presets, the truth reproduces the measurements, the CLI
writes cells that pass the outside contract check, and the shipped datasets regenerate exactly."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from calib import se3
from calib.cell import load_cell
from calib.cli import main
from calib.errors import CalibrationError
from calib.models import model_from_dict, robots
from calib.sim import (
    NOISE_PRESETS,
    NoiseModel,
    grid_configurations,
    noise_preset,
    perturb_parameters,
    simulate,
    write_simulated_cell,
)
from tests.helpers import assert_close

ROOT = Path(__file__).resolve().parents[1]
CONTRACT = ROOT.parent / "shared" / "contract" / "check_cell.py"


@pytest.mark.parametrize("preset", ["I", "II", "III", "handeye-I"])
def test_noise_statistics_match_the_presets(preset: str) -> None:
    noise = noise_preset(preset)
    n = 40000
    Ts = np.broadcast_to(se3.rot_z(0.3) @ se3.translation([1.0, -2.0, 0.5]), (n, 4, 4))
    noisy = noise.apply_to_poses(Ts, np.random.default_rng(7))
    e = se3.pose_error(noisy, Ts)
    # Uniform U[-w, w]: every sample within w, std w / sqrt(3); with 40000 samples the sample std is
    # within 1.5% of it (its relative standard error is about 0.45%), the mean within 4 standard errors.
    for block, width, std in ((e[:, :3], noise.position_m, noise.position_std_m),
                              (e[:, 3:], noise.orientation_rad, noise.orientation_std_rad)):
        assert np.abs(block).max() <= width * (1 + 1e-9)
        assert_close(block.std(axis=0), std, rtol=0.015, atol=0.0)
        assert np.abs(block.mean(axis=0)).max() < 4 * std / np.sqrt(n)
    assert np.allclose(std, width / np.sqrt(3))


def test_gaussian_noise_has_the_given_std() -> None:
    noise = NoiseModel(0.2e-3, 0.001, distribution="gaussian")
    pts = noise.apply_to_points(np.zeros((40000, 3)), np.random.default_rng(3))
    assert_close(pts.std(axis=0), 0.2e-3, rtol=0.015, atol=0.0)
    assert noise.position_std_m == 0.2e-3


def test_book_presets_are_the_printed_tables() -> None:
    # Table 13.3.4: I = (0.1 mm, 0.0001 rad), II = (0.1 mm, 0.0005 rad), III = (0.5 mm, 0.0005 rad).
    assert (NOISE_PRESETS["I"].position_m, NOISE_PRESETS["I"].orientation_rad) == (0.1e-3, 0.0001)
    assert (NOISE_PRESETS["II"].position_m, NOISE_PRESETS["II"].orientation_rad) == (0.1e-3, 0.0005)
    assert (NOISE_PRESETS["III"].position_m, NOISE_PRESETS["III"].orientation_rad) == (0.5e-3, 0.0005)
    # Table 8.5.1: I = (0.25 mm, 0.0005 rad), II = (1 mm, 0.0025 rad).
    assert (NOISE_PRESETS["handeye-II"].position_m, NOISE_PRESETS["handeye-II"].orientation_rad) == (1e-3, 0.0025)
    with pytest.raises(CalibrationError, match="choose one of"):
        noise_preset("IV")
    with pytest.raises(CalibrationError, match="non-negative"):
        NoiseModel(-1.0, 0.0)


def test_perturbation_touches_only_independent_parameters_within_bounds() -> None:
    model = robots.puma560_cpc_nominal()
    p = perturb_parameters(model, np.random.default_rng(0), length_m=0.002, angle_rad=0.005)
    d = p - model.nominal
    mask = model.independent_mask()
    lengths = np.array([u == "m" for u in model.param_units])
    assert np.abs(d[lengths & mask]).max() <= 0.002 and np.abs(d[lengths & mask]).max() > 0.001
    assert np.all(d[lengths & ~mask] == 0)
    b = p.reshape(7, 7)[:, :3]
    assert_close(np.linalg.norm(b, axis=1), 1.0, atol=1e-15)


def test_noise_free_cell_is_reproduced_by_its_truth(tmp_path: Path) -> None:
    sim = simulate("puma560", n_calibration=8, n_verification=3, n_candidates=4, noise=noise_preset("none"),
                   rng=np.random.default_rng(5), seed=5)
    cell = write_simulated_cell(sim, tmp_path / "cell")
    loaded = load_cell(tmp_path / "cell")
    measured = loaded.indices("calibration").tolist() + loaded.indices("verification").tolist()
    truth = model_from_dict(loaded.truth["model"])
    assert truth.joint_names == loaded.robot_model().joint_names
    assert_close(truth.fk(None, loaded.q[measured]), loaded.Ts_world_measured()[measured], atol=1e-12)
    # The robot's own convention: world placement, true model and marker compose to the same poses.
    robot_true = model_from_dict(loaded.truth["robot_model"])
    T = np.asarray(loaded.truth["T_world_cell"]) @ robot_true.fk(None, loaded.q[measured]) \
        @ np.asarray(loaded.truth["T_tool_marker"])
    assert_close(T, loaded.Ts_world_measured()[measured], atol=1e-12)
    assert np.isnan(loaded.positions[loaded.indices("candidate")]).all()
    assert cell.name == loaded.name


def test_book_errors_use_table_6_6_2(tmp_path: Path) -> None:
    sim = simulate("puma560", n_calibration=3, n_verification=0, n_candidates=0, noise=noise_preset("I"),
                   rng=np.random.default_rng(1), errors="book")
    assert_close(sim.true_params, robots.puma560_cpc_actual().nominal, atol=0.0)
    with pytest.raises(CalibrationError, match="no 'actual' table"):
        simulate("scara", n_calibration=3, n_verification=0, n_candidates=0, noise=noise_preset("I"),
                 rng=np.random.default_rng(1), errors="book")


def test_position_cells_and_prismatic_robots(tmp_path: Path) -> None:
    sim = simulate("scara", n_calibration=6, n_verification=2, n_candidates=2, noise=noise_preset("III"),
                   rng=np.random.default_rng(2), kind="position")
    write_simulated_cell(sim, tmp_path / "c", length_unit="mm", angle_unit="deg")
    cell = load_cell(tmp_path / "c")
    assert cell.kind == "position" and cell.quaternions is None
    truth = model_from_dict(cell.truth["model"])
    rows = cell.indices("calibration")
    err = truth.fk(None, cell.q[rows])[:, :3, 3] - cell.positions[rows]
    assert np.abs(err).max() <= 0.5e-3 * (1 + 1e-9)  # Type III: U[-0.5, 0.5] mm per axis


def test_simulation_is_reproducible_and_checks_its_input() -> None:
    a = simulate("rrp", n_calibration=4, n_verification=1, n_candidates=1, noise=noise_preset("II"),
                 rng=np.random.default_rng(9))
    b = simulate("rrp", n_calibration=4, n_verification=1, n_candidates=1, noise=noise_preset("II"),
                 rng=np.random.default_rng(9))
    assert np.array_equal(a.Ts_world_measured, b.Ts_world_measured, equal_nan=True)
    with pytest.raises(CalibrationError, match="non-negative"):
        simulate("rrp", n_calibration=-1, n_verification=0, n_candidates=0, noise=noise_preset("I"),
                 rng=np.random.default_rng(0))
    with pytest.raises(CalibrationError, match="at least one row"):
        simulate("rrp", n_calibration=0, n_verification=0, n_candidates=0, noise=noise_preset("I"),
                 rng=np.random.default_rng(0))


def test_grid_configurations_span_the_limits() -> None:
    model = robots.planar_2r()
    grid = grid_configurations(model, 19)  # the book's 45..135 deg in 5 deg steps (section 12.IV)
    assert grid.shape == (361, 2)
    assert_close(np.unique(np.round(np.rad2deg(grid[:, 0]), 9)), np.arange(45, 136, 5), atol=1e-9)


def test_cli_simulate_writes_a_contract_valid_cell(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cell"
    rc = main(["simulate", "--robot", "puma560", "--poses", "12", "--verify", "4", "--candidates", "20",
               "--noise", "II", "--seed", "1", "--units", "mm", "--angle-units", "deg", "--out", str(out)])
    assert rc == 0 and "12 calibration" in capsys.readouterr().out
    if CONTRACT.exists():
        res = subprocess.run([sys.executable, str(CONTRACT), str(out), "12", "4", "20"], capture_output=True,
                             text=True, check=False)
        assert res.returncode == 0, res.stderr
    assert load_cell(out).config["units"] == {"length": "mm", "angle": "deg"}
    rc = main(["simulate", "--robot", "puma560", "--poses", "-3", "--out", str(tmp_path / "bad")])
    assert rc == 2 and "non-negative" in capsys.readouterr().err


@pytest.mark.parametrize(("name", "args"), [
    ("puma560-sim", ["--robot", "puma560", "--poses", "30", "--verify", "10", "--candidates", "200", "--noise", "II",
                     "--seed", "1"]),
    ("scara-sim", ["--robot", "scara", "--poses", "15", "--verify", "5", "--candidates", "60", "--noise", "I",
                   "--seed", "2"]),
])
def test_shipped_datasets_regenerate_exactly(name: str, args: list[str], tmp_path: Path) -> None:
    assert main(["simulate", *args, "--out", str(tmp_path / name)]) == 0
    shipped = ROOT / "datasets" / name
    for file in ("cell.json", "measurements.csv", "robot.urdf"):
        assert (tmp_path / name / file).read_text() == (shipped / file).read_text(), file
    assert json.loads((tmp_path / name / "truth.json").read_text()) == json.loads((shipped / "truth.json").read_text())


@pytest.mark.parametrize("robot", ["puma560", "scara"])
def test_fixed_camera_sees_every_measured_row(robot: str, tmp_path: Path) -> None:
    """camera="fixed": the stationary camera sees the true measured frame of every measured row, the
    planning block it writes parses, and the planning filter (nominal robot, surveyed base) agrees."""
    from calib.select import CandidatePool, apply_filters, planning_inputs
    from calib.select._visibility import fixed_camera_visibility

    sim = simulate(robot, n_calibration=25, n_verification=5, n_candidates=400, noise=noise_preset("II"),
                   rng=np.random.default_rng(5), camera="fixed")
    assert sim.planning is not None
    cell = write_simulated_cell(sim, tmp_path / "cell")
    model = cell.robot_model()
    inputs = planning_inputs(cell, model, filters=["fixed-camera"])
    view = inputs.feasibility.fixed_camera
    assert view is not None and inputs.T_world_base is not None
    T_true = sim.T_world_cell @ sim.model.fk(sim.true_params, sim.q) @ sim.T_tool_marker
    seen = fixed_camera_visibility(view, T_true)["visible"]
    assert seen[:30].all()  # every measured row
    if robot == "puma560":  # the PUMA reaches beyond the view: unfiltered candidates include unseen ones
        assert not seen[30:].all()
    params = model.with_base_tool(model.nominal, inputs.T_world_base, np.eye(4))
    planned = fixed_camera_visibility(view, model.fk(params, sim.q[:30]))["visible"]
    assert planned.mean() > 0.9  # the surveyed base and the unknown marker (10 cm) move few across the edge
    kept = apply_filters(CandidatePool(tuple(cell.ids), cell.q, "cell"), model, params, inputs.feasibility)
    if robot == "puma560":  # the filter has unseen candidates to drop
        assert 0 < len(kept.ids) < len(cell.ids)
    else:
        assert len(kept.ids) == len(cell.ids)
    # The optical axis points at the workspace: the middle of the candidates (drawn anywhere within the
    # limits) is near the image centre, and the camera's y axis points down (an upright image).
    centre = np.linalg.inv(view.T_world_camera) @ np.append(T_true[30:, :3, 3].mean(axis=0), 1.0)
    assert np.degrees(np.arctan2(np.linalg.norm(centre[:2]), centre[2])) < 5.0
    assert view.T_world_camera[2, 1] < 0
