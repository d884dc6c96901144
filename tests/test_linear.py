"""Linear identification (book chapter 6, issue 13): both methods recover the robot exactly from noise-free
full poses, n + 1 rows releasing one joint at a time (7 for the PUMA, as the notes found), on the book's PUMA,
on random robots with prismatic joints and axes of every sign, and on an industrial URDF; they start the
error model where the nominal is far off; bad input gets a clear error.

Tolerances: noise-free recoveries to 1e-9 (parameters in m and unit-vector components, poses in m and rad);
they reach 1e-13 to 1e-15, the round-off of the chain products. Under noise, held-out error against the
noise floor (the true robot's own error on the same rows) within 1.25 (the expected excess with 30
parameters and 33 calibration rows is sqrt(1 + 30 / 198) = 1.07, its spread over 60 verification rows
about 5 per cent).
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from calib import se3
from calib.cell import new_cell, save_cell
from calib.cli import main
from calib.errors import CalibrationError
from calib.identify import (
    ConvergenceError,
    ImplausibleDataError,
    LinearIdentificationError,
    MeasurementNoise,
    Observations,
    calibrate_cell,
    cell_model_choice,
    identify,
    linear_identify,
    observations_from_cell,
    release_configurations,
)
from calib.identify._linear_cell import choose_method, start_model
from calib.models import CONVENTIONS, CPCModel, Joint, URDFModel, convert, random_configurations, robots
from calib.sim import noise_preset, perturb_parameters, random_placement, random_tool
from tests.test_industrial_urdfs import ROBOTS, _urdf_text

METHODS = ("hybrid", "recursive")


def _fk_error(model_a, params_a, model_b, qs) -> float:  # noqa: ANN001
    return float(np.abs(se3.pose_error(model_a.fk(params_a, qs), model_b.fk(None, qs))).max())


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("table", ["nominal", "actual"])
def test_puma_from_seven_poses(method: str, table: str) -> None:
    """Table 6.6.2 (axes a little off perpendicular, b_3z and b_4z < 0) and Table 6.6.1 (exactly
    perpendicular: the printed gauge of section 6.IV is singular there) from n + 1 = 7 rows."""
    truth = robots.puma560_cpc_actual() if table == "actual" else robots.puma560_cpc_nominal()
    rng = np.random.default_rng(1)
    qs = release_configurations(truth.joints, 1, rng)
    assert qs.shape == (7, 6)
    sol = linear_identify(truth.joints, qs, truth.fk(None, qs), method=method)
    assert isinstance(sol.model, CPCModel)
    np.testing.assert_allclose(sol.model.nominal, truth.nominal, rtol=0, atol=1e-9)
    assert sol.position_rms_m < 1e-12 and sol.orientation_rms_rad < 1e-12
    assert _fk_error(truth, None, sol.model, random_configurations(truth, 30, rng)) < 1e-9
    assert sum(sol.pairs.values()) == 6 * 7 // 2  # step i pairs the i + 1 rows that share the later (earlier) joints


def test_five_positions_per_joint_and_every_convention() -> None:
    """The book's 30-row design (5 moves of each joint) is as exact, and the CPC solution converts to every
    other convention with the same FK."""
    truth = robots.puma560_cpc_actual()
    rng = np.random.default_rng(2)
    qs = release_configurations(truth.joints, 5, rng)
    qv = random_configurations(truth, 30, rng)
    for method in METHODS:
        sol = linear_identify(truth.joints, qs, truth.fk(None, qs), method=method)
        np.testing.assert_allclose(sol.model.nominal, truth.nominal, rtol=0, atol=1e-9)
        for convention in CONVENTIONS:
            assert _fk_error(truth, None, convert(sol.model, convention), qv) < 1e-9, (method, convention)


_AXES = [np.array(v, dtype=float) for v in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))]


def _random_robot(rng: np.random.Generator, kinds: str | None = None) -> tuple[URDFModel, np.ndarray]:
    """A URDF robot of 2 to 6 joints, axes along +-x, +-y, +-z in frames turned by multiples of 90 deg (so
    consecutive axes are parallel, antiparallel or perpendicular), and its true parameters: every joint
    origin perturbed by up to 1 cm and 0.05 rad, any world placement."""
    if kinds is None:
        kinds = "".join(rng.choice(["R", "R", "P"], rng.integers(2, 7)))
    n = len(kinds)
    blocks = [np.concatenate([rng.uniform(-0.5, 0.5, 3), rng.uniform(-np.pi, np.pi, 3)])]
    for _ in range(n):
        blocks.append(np.concatenate([rng.uniform(-0.4, 0.4, 3), rng.integers(-2, 3, 3) * np.pi / 2, [0.0]]))
    blocks.append(np.concatenate([rng.uniform(-0.1, 0.1, 3), rng.integers(-2, 3, 3) * np.pi / 2]))
    joints = tuple(Joint(f"j{i + 1}", "revolute", -np.pi, np.pi) if k == "R" else Joint(f"j{i + 1}", "prismatic",
                                                                                          -0.3, 0.3)
                   for i, k in enumerate(kinds))
    nominal = URDFModel(joints=joints, nominal=np.concatenate(blocks),
                        axes=np.array([_AXES[rng.integers(0, 6)] for _ in range(n)]))
    return nominal, perturb_parameters(nominal, rng, length_m=0.01, angle_rad=0.05)


@pytest.mark.parametrize("method", METHODS)
def test_random_robots_with_prismatic_joints_and_axes_of_every_sign(method: str) -> None:
    rng = np.random.default_rng(3)
    kinds_seen = set()
    for _ in range(25):
        nominal, true = _random_robot(rng)
        qs = release_configurations(nominal.joints, 1, rng)
        sol = linear_identify(nominal.joints, qs, nominal.fk(true, qs), method=method)
        assert _fk_error(nominal, true, sol.model, random_configurations(nominal, 20, rng)) < 1e-9
        kinds_seen.update(j.kind for j in nominal.joints)
    assert kinds_seen == {"revolute", "prismatic"}


@pytest.mark.parametrize("method", METHODS)
def test_prismatic_joints_parallel_to_the_previous_axis(method: str) -> None:
    """A prismatic joint along the previous revolute axis, and two parallel prismatic joints (a gantry's
    redundant pair), are no degeneracy for either method: their directions come from translations and the
    redundant offsets have a gauge (the random robots above cover the other pairings)."""
    rng = np.random.default_rng(4)
    for kinds, axes in (("RPR", [(0, 0, 1), (0, 0, 1), (1, 0, 0)]), ("RPPR", [(0, 0, 1), (1, 0, 0), (1, 0, 0),
                                                                               (0, 0, -1)])):
        random, _ = _random_robot(rng, kinds)
        p = np.array(random.nominal)
        for j in random.joints:  # joint origins unrotated, so that the axes are as listed
            sl = random.block_slices()[j.name]
            p[sl.start + 3:sl.start + 6] = 0.0
        nominal = URDFModel(joints=random.joints, nominal=p, axes=np.array(axes, dtype=float))
        true = perturb_parameters(nominal, rng, length_m=0.01, angle_rad=0.0)
        qs = release_configurations(nominal.joints, 2, rng)
        sol = linear_identify(nominal.joints, qs, nominal.fk(true, qs), method=method)
        assert _fk_error(nominal, true, sol.model, random_configurations(nominal, 20, rng)) < 1e-9, kinds


def test_industrial_urdf() -> None:
    """The KUKA KR16 of rtb-data (parallel joints 2 and 3, a spherical wrist), joint origins perturbed, any
    world and tool: both methods exact from 7 rows."""
    from calib.models import urdf_model_from_urdf

    _, _, base, tool = next(r for r in ROBOTS if r[0] == "kr16_2")
    nominal = urdf_model_from_urdf(_urdf_text("kr16_2"), base, tool)
    rng = np.random.default_rng(5)
    true = nominal.with_base_tool(perturb_parameters(nominal, rng, length_m=0.005, angle_rad=0.02),
                                  random_placement(rng), random_tool(rng))
    qs = release_configurations(nominal.joints, 1, rng)
    for method in METHODS:
        sol = linear_identify(nominal.joints, qs, nominal.fk(true, qs), method=method)
        assert _fk_error(nominal, true, sol.model, random_configurations(nominal, 30, rng)) < 1e-9, method


# --------------------------------------------------------------------------------------------------
# Bad input.


def test_too_few_rows_says_how_many() -> None:
    truth = robots.puma560_cpc_actual()
    qs = release_configurations(truth.joints, 1, np.random.default_rng(6))[:6]
    with pytest.raises(LinearIdentificationError, match="at least 7"):
        linear_identify(truth.joints, qs, truth.fk(None, qs))


def test_rows_without_a_released_joint() -> None:
    truth = robots.puma560_cpc_actual()
    rng = np.random.default_rng(7)
    qs = random_configurations(truth, 20, rng)
    for method in METHODS:
        with pytest.raises(LinearIdentificationError, match=r"joint \d \(q\d, revolute\).*releasing the joints"):
            linear_identify(truth.joints, qs, truth.fk(None, qs), method=method)


def test_position_only_measurements_are_refused_clearly(tmp_path) -> None:  # noqa: ANN001
    truth = robots.puma560_cpc_actual()
    qs = release_configurations(truth.joints, 2, np.random.default_rng(8))
    Ts = truth.fk(None, qs)
    orientationless = Ts.copy()
    orientationless[:, :3, :3] = np.nan
    with pytest.raises(LinearIdentificationError, match="full pose"):
        linear_identify(truth.joints, qs, orientationless)
    cell = new_cell(name="positions", kind="position", q=qs, positions=Ts[:, :3, 3], model=robots.puma560_cpc_nominal())
    for method in ("linear", "linear+error-model"):
        with pytest.raises(CalibrationError, match="full pose measurements.*measures positions"):
            calibrate_cell(cell, method=method, cross_validation="never")
    with pytest.raises(CalibrationError, match="one of auto, error-model"):
        calibrate_cell(cell, method="nonlinear")


# --------------------------------------------------------------------------------------------------
# The far-from-nominal case.


def _far_cell(deg: float, seed: int):  # noqa: ANN202
    """A PUMA cell whose every CPC axis (BASE and TOOL z included) is `deg` off the nominal Table 6.6.1, in a
    random direction; 13 rows releasing the joints (2 moves each) and 20 random calibration rows, 60
    verification rows, Type II noise declared. Returns the cell and the noise floor."""
    nominal = robots.puma560_cpc_nominal()
    rng = np.random.default_rng(seed)
    p = nominal.nominal.reshape(-1, 7).copy()
    for row in p:
        w = np.cross(row[:3], rng.normal(size=3))
        row[:3] = se3.axis_angle_rotation(w / np.linalg.norm(w), np.radians(deg))[:3, :3] @ row[:3]
    T_world, T_marker = random_placement(rng), random_tool(rng)
    q_cal = np.vstack([release_configurations(nominal.joints, 2, rng), random_configurations(nominal, 20, rng)])
    qs = np.vstack([q_cal, random_configurations(nominal, 60, rng)])
    exact = T_world @ nominal.fk(p.reshape(-1), qs) @ T_marker
    noise = noise_preset("II")
    measured = noise.apply_to_poses(exact, rng)
    ver = slice(len(q_cal), None)
    floor = float(np.sqrt(np.mean(np.sum((measured[ver, :3, 3] - exact[ver, :3, 3]) ** 2, axis=1))))
    cell = new_cell(name=f"PUMA {deg} deg off", kind="pose", q=qs, positions=measured[:, :3, 3],
                    quaternions=se3.quat_from_matrix(measured),
                    splits=["calibration"] * len(q_cal) + ["verification"] * 60, model=nominal,
                    config={"measurement": {"noise": {"position_m": noise.position_std_m,
                                                      "orientation_rad": noise.orientation_std_rad}}})
    return cell, floor


def _held_out_ratio(run, floor: float) -> float:  # noqa: ANN001
    return run.verification_after.summary()["position_rms_m"] / floor


def test_twenty_degrees_off_nominal() -> None:
    """20 deg: the error-model path refuses the data (they turn 20 deg unlike the nominal robot's; no flag
    overrides that check); `auto` then takes the linear start and reaches the noise floor. The solver
    itself, started from the nominal past that check, still converges here (Levenberg-Marquardt from the
    data-fitted BASE and TOOL: more robust than the book's Gauss-Newton, which fails past about 15 deg);
    it fails at 45 deg, the next test."""
    cell, floor = _far_cell(20.0, seed=0)
    with pytest.raises(ImplausibleDataError, match="differ from the nominal robot's by 2"):
        calibrate_cell(cell, method="error-model", cross_validation="never")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run = calibrate_cell(cell, method="auto", cross_validation="never")
        linear = calibrate_cell(cell, method="linear", cross_validation="never")
    assert run.method["used"] == "linear+error-model"
    assert run.method["reason"].startswith("the error-model fit from the nominal failed")
    assert _held_out_ratio(run, floor) < 1.25
    assert any("differs from the nominal robot more than a calibration would" in n for n in run.notes)
    # The linear solution alone is further from the floor (its stages are not jointly optimal, section 6.VI.D).
    assert 1.2 < _held_out_ratio(linear, floor) < 4.0
    model = cell_model_choice(cell, "auto").model
    direct = identify(model, observations_from_cell(cell, "calibration"), noise=MeasurementNoise(1e-4, 5e-4, True))
    assert direct.convergence.converged and direct.calibration_rms[0] < 2 * floor


def test_forty_five_degrees_off_nominal_error_model_fails() -> None:
    """45 deg: from the nominal the solver does not converge (seed 0) or converges to a wrong minimum
    (seed 2, 200 mm off); from the linear solution it reaches the floor."""
    noise = MeasurementNoise(noise_preset("II").position_std_m, noise_preset("II").orientation_std_rad, True)
    outcomes = []
    for seed in (0, 2):
        cell, floor = _far_cell(45.0, seed)
        cal = observations_from_cell(cell, "calibration")
        ver = observations_from_cell(cell, "verification")
        model = cell_model_choice(cell, "auto").model
        try:
            direct = identify(model, cal, noise=noise)
        except ConvergenceError:
            outcomes.append("no convergence")
        else:
            error = np.sqrt(np.mean(np.sum((direct.predict(ver.qs)[:, :3, 3] - ver.T_meas[:, :3, 3]) ** 2, axis=1)))
            assert error > 100 * floor
            outcomes.append("wrong minimum")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            run = calibrate_cell(cell, method="linear+error-model", cross_validation="never")
        assert _held_out_ratio(run, floor) < 1.25, seed
    assert outcomes == ["no convergence", "wrong minimum"]


def test_auto_judges_a_fit_far_above_the_noise() -> None:
    """A robot 2 deg off passes the plausibility check; a trial fit that ends at millimetres (here base and
    tool only) while the linear solution fits to the noise is a wrong minimum, and auto starts from the
    linear solution; a fit at the noise is kept."""
    cell, _ = _far_cell(2.0, seed=1)
    cal = observations_from_cell(cell, "calibration")
    model = cell_model_choice(cell, "auto").model
    noise = MeasurementNoise(1e-4, 5e-4, True)
    poor = choose_method("auto", model, cal, lambda m: identify(m, cal, subset="base-tool", noise=noise),
                         declared_noise=True)
    assert poor.used == "linear+error-model" and "ended far above the noise" in poor.reason
    good = choose_method("auto", model, cal, lambda m: identify(m, cal, noise=noise), declared_noise=True)
    assert good.used == "error-model" and good.trial is not None and good.model is model


def test_auto_without_release_rows_is_the_error_model() -> None:
    truth = robots.puma560_cpc_actual()
    rng = np.random.default_rng(9)
    qs = random_configurations(truth, 30, rng)
    cell = new_cell(name="random rows", kind="pose", q=qs, positions=truth.fk(None, qs)[:, :3, 3],
                    quaternions=se3.quat_from_matrix(truth.fk(None, qs)), model=robots.puma560_cpc_nominal())
    run = calibrate_cell(cell, method="auto", cross_validation="never")
    assert run.method["used"] == "error-model"
    assert "the linear methods cannot run on these rows" in run.method["reason"]


def test_cli_method_and_result_json(tmp_path, capsys) -> None:  # noqa: ANN001
    cell, _ = _far_cell(20.0, seed=3)
    save_cell(cell, tmp_path / "cell")
    out = tmp_path / "result.json"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["identify", str(tmp_path / "cell"), "--out", str(out), "--cross-validation", "never",
                     "--no-record"]) == 0
    result = json.loads(out.read_text())
    assert result["method"]["requested"] == "auto" and result["method"]["used"] == "linear+error-model"
    assert result["method"]["linear"]["method"] == "hybrid"
    assert set(result["method"]["linear"]["pairs"]) == {f"q{i}" for i in range(1, 7)}
    for key in ("model", "converged", "iterations", "observability", "parameters", "calibration", "verification"):
        assert key in result
    assert "method: linear+error-model (the error-model fit from the nominal failed" in capsys.readouterr().out


def test_start_model_keeps_the_nominal_structure() -> None:
    """The linear solution becomes the cell model's own parameters (same senses and placement), so the
    result's nominal and identified columns compare; a solution of another size is refused."""
    cell, _ = _far_cell(20.0, seed=4)
    cal = observations_from_cell(cell, "calibration")
    model = cell_model_choice(cell, "auto").model
    from calib.identify._linear_cell import linear_solution

    solution = linear_solution(model, cal)
    start, notes = start_model(model, solution)
    assert not notes and start.param_names == model.param_names and start.placement is model.placement
    T = np.array(cal.T_meas)  # positions read as mm while cell.json says m
    T[:, :3, 3] *= 1000.0
    big = linear_solution(model, Observations("pose", cal.ids, cal.qs, T_meas=T))
    with pytest.raises(ImplausibleDataError, match="times as far as the nominal robot"):
        start_model(model, big)
