"""Data that cannot belong to the nominal robot is refused before solving, with the likely cause named;
identified robots that moved further than a calibration can are refused after."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from calib.cell import load_cell, save_cell
from calib.errors import CalibrationError, CellError
from calib.identify import (
    ImplausibleDataError,
    calibrate_cell,
    identify,
    implausible_changes,
    nominal_model,
    observations_from_cell,
    preflight,
)

DATASETS = Path(__file__).resolve().parents[1] / "datasets"


def _declare_units(tmp_path: Path, *, save_length: str = "m", save_angle: str = "rad", length: str | None = None,
                   angle: str | None = None, robot: str = "puma560-sim") -> Path:
    """A copy of a shipped cell whose measurements.csv is written in save_* units while cell.json then
    declares `length`/`angle`: the unit mix-ups users make."""
    out = tmp_path / "cell"
    save_cell(load_cell(DATASETS / robot).with_units(length=save_length, angle=save_angle), out)  # type: ignore[arg-type]
    config = json.loads((out / "cell.json").read_text())
    config["units"] = {"length": length or save_length, "angle": angle or save_angle}
    (out / "cell.json").write_text(json.dumps(config))
    return out


@pytest.mark.parametrize("robot", ["puma560-sim", "scara-sim"])
def test_shipped_cells_are_plausible(robot: str) -> None:
    cell = load_cell(DATASETS / robot)
    model, _ = nominal_model(cell, "auto")
    assert preflight(model, observations_from_cell(cell, "calibration")) == []


def test_metres_declared_as_millimetres_are_refused(tmp_path: Path) -> None:
    cell = load_cell(_declare_units(tmp_path, save_length="m", length="mm"))
    with pytest.raises(ImplausibleDataError, match=r'0\.001.* times as far.*look like metres.*set units.length to "m"'):
        calibrate_cell(cell, cross_validation="never")


def test_millimetres_declared_as_metres_are_refused(tmp_path: Path) -> None:
    # A cell's millimetres read as metres pass 1000 (m) somewhere, and the loader refuses them as beyond
    # any cell; measurements that stay below (a robot within a metre of the world origin) are named by
    # the length scale.
    with pytest.raises(CellError, match=r"beyond any calibration cell.*units"):
        load_cell(_declare_units(tmp_path, save_length="mm", length="m"))
    cell = load_cell(DATASETS / "scara-sim")
    model, _ = nominal_model(cell, "auto")
    obs = observations_from_cell(cell, "calibration")
    T = np.array(obs.T_meas)
    T[:, :3, 3] = (T[:, :3, 3] - T[:, :3, 3].mean(axis=0)) * 1e3
    with pytest.raises(ImplausibleDataError, match=r'look like millimetres.*set units.length to "mm"'):
        preflight(model, dataclasses.replace(obs, T_meas=T))


@pytest.mark.parametrize("robot", ["puma560-sim", "scara-sim"])
def test_joint_radians_declared_as_degrees_are_refused(tmp_path: Path, robot: str) -> None:
    cell = load_cell(_declare_units(tmp_path, save_angle="rad", angle="deg", robot=robot))
    with pytest.raises(ImplausibleDataError, match=r'look like radians while cell.json units.angle says "deg"'):
        calibrate_cell(cell, cross_validation="never")


def test_joint_columns_in_the_wrong_order_are_refused() -> None:
    cell = load_cell(DATASETS / "puma560-sim")
    model, _ = nominal_model(cell, "auto")
    obs = observations_from_cell(cell, "calibration")
    swapped = obs.subset(np.arange(len(obs)))
    object.__setattr__(swapped, "qs", obs.qs[:, [0, 1, 2, 4, 3, 5]])
    with pytest.raises(CalibrationError, match="joint order"):  # the limits or the rotation angles tell
        preflight(model, swapped)
    within_limits = np.clip(obs.qs[:, [0, 1, 2, 5, 4, 3]], model.joint_limits[:, 0], model.joint_limits[:, 1])
    object.__setattr__(swapped, "qs", within_limits)
    with pytest.raises(ImplausibleDataError, match="joint order"):
        preflight(model, swapped)


def test_another_robots_data_is_refused(tmp_path: Path) -> None:
    """The measurements of a robot 0.6 times the size of the nominal one (a UR5 read as a UR10, say)."""
    out = tmp_path / "cell"
    shutil.copytree(DATASETS / "puma560-sim", out)
    text = (out / "measurements.csv").read_text().splitlines()
    header = text[0].split(",")
    xyz = [header.index(c) for c in ("x", "y", "z")]
    rows = []
    for line in text[1:]:
        values = line.split(",")
        for k in xyz:
            if values[k]:
                values[k] = repr(0.6 * float(values[k]))
        rows.append(",".join(values))
    (out / "measurements.csv").write_text("\n".join([text[0], *rows]) + "\n")
    with pytest.raises(ImplausibleDataError, match=r"0\.6.* times as far.*another robot"):
        calibrate_cell(load_cell(out), cross_validation="never")


def test_large_identified_changes_are_refused_unless_allowed(tmp_path: Path) -> None:
    """A nominal robot whose upper arm is 15 cm too long: the fit 'corrects' it by 150 mm, which is a
    wrong model, not a calibration; a user who modified the robot can allow it."""
    out = tmp_path / "cell"
    shutil.copytree(DATASETS / "puma560-sim", out)
    urdf = (out / "robot.urdf").read_text()
    assert '<origin xyz="0.43182 0.0 0.0"' in urdf
    (out / "robot.urdf").write_text(urdf.replace('<origin xyz="0.43182 0.0 0.0"', '<origin xyz="0.58182 0.0 0.0"'))
    cell = load_cell(out)
    with pytest.raises(ImplausibleDataError, match=r"link2\.lx by -1(49|50)\.\d mm \(1\d% of the 1\.\d\d m reach\).*"
                       r"--allow-large-changes"):
        calibrate_cell(cell, cross_validation="never")
    run = calibrate_cell(cell, cross_validation="never", allow_large_changes=True)
    assert run.verification_after.summary()["position_rms_m"] < 1e-3  # the fit itself is good: 0.1 mm noise level


def test_a_calibration_sized_change_is_accepted() -> None:
    cell = load_cell(DATASETS / "puma560-sim")
    model, _ = nominal_model(cell, "auto")
    fit = identify(model, observations_from_cell(cell, "calibration"), subset="complete")
    assert implausible_changes(model, fit.params, fit.start, fit.selection.free) == []


def test_joint_degrees_declared_as_radians_are_refused(tmp_path: Path) -> None:
    cell = load_cell(_declare_units(tmp_path, save_angle="deg", angle="rad"))
    with pytest.raises(CalibrationError, match=r"outside its limits.*check the joint units \(rad vs deg\)"):
        calibrate_cell(cell, cross_validation="never")
