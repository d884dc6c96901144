"""Tests of the cell format (calib/cell.py): round trips, validation messages, the outside contract."""

from __future__ import annotations

import csv
import dataclasses
import json
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from calib import se3
from calib.cell import (
    Cell,
    joints_outside_limits,
    load_cell,
    new_cell,
    read_measurements_csv,
    save_cell,
)
from calib.errors import CellError
from calib.io import save_json_atomic, write_text_atomic
from calib.models import model_to_dict, robots

CHECK_CELL = Path("/work/shared/contract/check_cell.py")

# Two revolute joints with limits, then a fixed tool joint (the brief's tiny robot).
URDF_2R = """<?xml version="1.0" encoding="utf-8"?>
<robot name="tiny2r">
  <link name="base_link"/><link name="link1"/><link name="flange"/><link name="tool0"/>
  <joint name="j1" type="revolute"><parent link="base_link"/><child link="link1"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.5" upper="2.5" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="link1"/><child link="flange"/>
    <origin xyz="0.4 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-1.5" upper="1.5" effort="1" velocity="1"/></joint>
  <joint name="tool_joint" type="fixed"><parent link="flange"/><child link="tool0"/>
    <origin xyz="0.1 0 0.05" rpy="0 0 0"/></joint>
</robot>
"""

# Adds a prismatic joint, whose reading is a length (mm in a mm cell), before the fixed tool joint.
URDF_RRP = """<?xml version="1.0"?>
<robot name="tinyrrp">
  <link name="base_link"/><link name="link1"/><link name="link2"/><link name="flange"/><link name="tool0"/>
  <joint name="j1" type="revolute"><parent link="base_link"/><child link="link1"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.5" upper="2.5" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="link1"/><child link="link2"/>
    <origin xyz="0.4 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-1.5" upper="1.5" effort="1" velocity="1"/></joint>
  <joint name="j3" type="prismatic"><parent link="link2"/><child link="flange"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="0.2" effort="1" velocity="1"/></joint>
  <joint name="tool_joint" type="fixed"><parent link="flange"/><child link="tool0"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/></joint>
</robot>
"""

CELL_JSON: dict[str, Any] = {
    "format": "robocal-cell/1",
    "name": "tiny test cell",
    "robot": {"urdf": "robot.urdf", "base_link": "base_link", "tool_link": "tool0"},
    "measurement": {"kind": "pose"},
    "units": {"length": "m", "angle": "rad"},
}

GOOD_CSV = """id,split,j1,j2,x,y,z,qw,qx,qy,qz
a,calibration,0.1,0.2,0.5,0.1,0.3,1,0,0,0
b,,0.3,-0.2,0.4,0.2,0.3,0.7071067811865476,0.7071067811865476,0,0
c,verification,-0.1,0.5,0.45,-0.1,0.35,0,0,1,0
d,candidate,1.0,1.0,,,,,,,
"""


def write_cell(directory: Path, csv_text: str = GOOD_CSV, *, config: dict[str, Any] | None = None,
               urdf: str | None = URDF_2R) -> Path:
    """A cell directory on disk with the given measurements.csv and cell.json (default: a valid cell)."""
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "cell.json").write_text(json.dumps(CELL_JSON if config is None else config))
    (directory / "measurements.csv").write_text(csv_text)
    if urdf is not None:
        (directory / "robot.urdf").write_text(urdf)
    return directory


def with_config(**changes: Any) -> dict[str, Any]:
    cfg = json.loads(json.dumps(CELL_JSON))
    cfg.update(changes)
    return cfg


def where(file: str, row: int | None = None, column: str | None = None) -> str:
    """The regex matching CellError's location prefix, followed by anything (the message comes next)."""
    parts = [file]
    if row is not None:
        parts.append(f"row {row}")
    if column is not None:
        parts.append(f"column {column!r}")
    return re.escape(", ".join(parts) + ": ") + ".*"


def random_quaternions(rng: np.random.Generator, n: int) -> np.ndarray:
    return Rotation.random(n, rng=rng).as_quat(scalar_first=True)


def read_csv_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def assert_cells_equal(a: Cell, b: Cell, *, exact: bool) -> None:
    # repr floats read back bit for bit, so an SI cell is exact; mm/deg pass through one multiplication and
    # one division, which costs at most an ulp or two: 1e-12 relative is far above that, far below any
    # measurement.
    tol = {"rtol": 0.0, "atol": 0.0} if exact else {"rtol": 1e-12, "atol": 1e-12}
    assert a.ids == b.ids
    assert a.splits == b.splits
    assert a.kind == b.kind
    assert a.joint_names == b.joint_names
    np.testing.assert_allclose(a.q, b.q, **tol)
    np.testing.assert_allclose(a.positions, b.positions, **tol)  # NaN rows compare equal
    np.testing.assert_allclose(a.weights, b.weights, **tol)
    if a.quaternions is None:
        assert b.quaternions is None
    else:
        assert b.quaternions is not None
        np.testing.assert_allclose(a.quaternions, b.quaternions, **tol)
    np.testing.assert_array_equal(a.joint_limits, b.joint_limits)
    assert a.extra_columns == b.extra_columns
    assert a.truth == b.truth


# --------------------------------------------------------------------------------------------------
# Round trips.


@st.composite
def cells(draw: st.DrawFn) -> Cell:
    kind = draw(st.sampled_from(["pose", "position"]))
    urdf = draw(st.sampled_from([URDF_2R, URDF_RRP]))
    n_joints = 2 if urdf is URDF_2R else 3
    N = draw(st.integers(1, 12))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    splits = draw(st.lists(st.sampled_from(["calibration", "verification", "candidate"]), min_size=N, max_size=N))
    q = rng.uniform(-4.0, 4.0, (N, n_joints)) * rng.choice([1e-3, 1.0], (N, n_joints))
    positions = rng.normal(scale=draw(st.sampled_from([1e-4, 1.0, 50.0])), size=(N, 3))
    quaternions = random_quaternions(rng, N) if kind == "pose" else None
    is_candidate = np.array(splits) == "candidate"
    # A candidate may carry a measurement (taken after planning) or not; leave half of them empty.
    empty = is_candidate & (rng.random(N) < 0.5)
    positions[empty] = np.nan
    if quaternions is not None:
        quaternions[empty] = np.nan
    weights = rng.uniform(0.0, 3.0, N) if draw(st.booleans()) else None
    # Lone surrogates are excluded: they are not text and cannot be written as UTF-8.
    name = draw(st.text(st.characters(exclude_categories=("Cs",)), min_size=1, max_size=20))
    return new_cell(
        name=name, kind=kind, q=q, positions=positions, quaternions=quaternions,
        ids=[f"row-{i},{seed}" for i in range(N)], splits=splits, weights=weights, urdf=urdf,
        length_unit=draw(st.sampled_from(["m", "mm"])), angle_unit=draw(st.sampled_from(["rad", "deg"])),
        truth={"parameters": {"base.tx": 0.01}, "seed": seed} if draw(st.booleans()) else None,
        config={"base": {"known": False}, "x-vendor-key": [1, 2, 3]})


@settings(max_examples=30, deadline=None)
@given(cell=cells())
def test_save_load_round_trip(tmp_path_factory: pytest.TempPathFactory, cell: Cell) -> None:
    directory = tmp_path_factory.mktemp("cell")
    save_cell(cell, directory)
    loaded = load_cell(directory)
    exact = cell.length_unit == "m" and cell.angle_unit == "rad"
    assert_cells_equal(cell, loaded, exact=exact)
    assert loaded.name == cell.name
    assert loaded.config["x-vendor-key"] == [1, 2, 3]  # unknown keys survive
    assert loaded.config["base"] == {"known": False}
    assert (loaded.length_unit, loaded.angle_unit) == (cell.length_unit, cell.angle_unit)
    # Saving the loaded cell again reproduces the same SI values (a second round trip does not drift).
    again = load_cell(save_cell(loaded, tmp_path_factory.mktemp("again")).path or directory)
    assert_cells_equal(loaded, again, exact=exact)


def test_mm_deg_cell_writes_mm_and_deg(tmp_path: Path) -> None:
    q = np.array([[np.pi / 2, -np.pi / 4, 0.125]])
    cell = new_cell(name="units", kind="position", q=q, positions=[[0.5, -0.25, 1.0]], urdf=URDF_RRP,
                    length_unit="mm", angle_unit="deg")
    save_cell(cell, tmp_path)
    (row,) = read_csv_rows(tmp_path / "measurements.csv")
    assert float(row["j1"]) == pytest.approx(90.0, abs=1e-12)
    assert float(row["j2"]) == pytest.approx(-45.0, abs=1e-12)
    assert float(row["j3"]) == pytest.approx(125.0, abs=1e-12)  # a prismatic reading is a length: mm
    assert [float(row[c]) for c in "xyz"] == [500.0, -250.0, 1000.0]
    assert json.loads((tmp_path / "cell.json").read_text())["units"] == {"length": "mm", "angle": "deg"}
    loaded = load_cell(tmp_path)
    np.testing.assert_allclose(loaded.q, q, rtol=1e-15, atol=0)
    np.testing.assert_allclose(loaded.positions, [[0.5, -0.25, 1.0]], rtol=0, atol=0)
    # A cell saved in other units keeps its SI values.
    save_cell(loaded.with_units(length="m", angle="rad"), tmp_path / "si")
    (row,) = read_csv_rows(tmp_path / "si" / "measurements.csv")
    assert float(row["j3"]) == pytest.approx(0.125, abs=1e-15)


def test_loaded_values_are_si(tmp_path: Path) -> None:
    csv_text = "id,split,j1,j2,x,y,z\np1,,90,-45,100,200,300\n"
    write_cell(tmp_path, csv_text, config=with_config(measurement={"kind": "position"},
                                                      units={"length": "mm", "angle": "deg"}))
    cell = load_cell(tmp_path)
    np.testing.assert_allclose(cell.q, [[np.pi / 2, -np.pi / 4]], rtol=1e-15)
    np.testing.assert_allclose(cell.positions, [[0.1, 0.2, 0.3]], rtol=1e-15)
    assert cell.quaternions is None
    assert cell.splits == ("calibration",)


def test_loaded_cell_fields_and_helpers(tmp_path: Path) -> None:
    cell = load_cell(write_cell(tmp_path))
    assert cell.path == tmp_path
    assert cell.name == "tiny test cell"
    assert cell.kind == "pose"
    assert cell.joint_names == ("j1", "j2")
    np.testing.assert_array_equal(cell.joint_limits, [[-2.5, 2.5], [-1.5, 1.5]])
    assert cell.ids == ("a", "b", "c", "d")
    assert cell.splits == ("calibration", "calibration", "verification", "candidate")
    np.testing.assert_array_equal(cell.indices("calibration"), [0, 1])
    np.testing.assert_array_equal(cell.indices("verification"), [2])
    np.testing.assert_array_equal(cell.indices("candidate"), [3])
    with pytest.raises(CellError, match="split must be one of"):
        cell.indices("training")  # type: ignore[arg-type]
    np.testing.assert_array_equal(cell.weights, np.ones(4))
    assert np.isnan(cell.positions[3]).all()
    assert cell.quaternions is not None and np.isnan(cell.quaternions[3]).all()
    np.testing.assert_array_equal(cell.measured, [True, True, True, False])

    Ts = cell.Ts_world_measured()
    assert Ts.shape == (4, 4, 4)
    np.testing.assert_allclose(Ts[1], se3.transform_from_pq([0.4, 0.2, 0.3], [2**-0.5, 2**-0.5, 0, 0]), atol=1e-15)
    assert np.isnan(Ts[3]).all()

    model = cell.robot_model()
    assert model.joint_names == cell.joint_names
    np.testing.assert_array_equal(model.joint_limits, cell.joint_limits)
    T = model.fk(None, np.zeros(2))
    # The tool offset (0.1, 0, 0.05) is turned by the rx(pi/2) of j2's origin: its z becomes -y.
    np.testing.assert_allclose(T[:3, 3], [0.5, -0.05, 0.3], atol=1e-12)

    sub = cell.with_rows([2, 0])
    assert sub.ids == ("c", "a")
    np.testing.assert_array_equal(sub.q, cell.q[[2, 0]])
    assert sub.robot_model() is model  # the parsed robot is shared, not re-read
    assert cell.with_rows(cell.splits_array != "candidate").ids == ("a", "b", "c")
    replaced = dataclasses.replace(cell, name="renamed")
    assert replaced.name == "renamed" and replaced.ids == cell.ids
    # Cell.replace keeps the parsed robot while the robot is the same (also under a new file name), not
    # once the robot changes.
    assert cell.replace(name="renamed").robot_model() is model
    assert cell.replace(robot={**cell.robot, "urdf": "other.urdf"}).robot_model() is model
    other = cell.replace(robot_text=cell.robot_text.replace("0.05", "0.06"))  # type: ignore[union-attr]
    assert other.robot_model() is not model
    assert "_model" not in cell.replace(robot={**cell.robot, "tool_link": "x"}).__dict__  # parsed anew when asked

    with pytest.raises(ValueError, match="read-only"):
        cell.q[0, 0] = 1.0
    with pytest.raises(CellError, match="measures positions, not poses"):
        dataclasses.replace(cell, kind="position", quaternions=None).Ts_world_measured()


def test_joints_outside_limits_load_and_are_listed(tmp_path: Path) -> None:
    csv_text = "id,split,j1,j2,x,y,z,qw,qx,qy,qz\nok,,0,0,1,2,3,1,0,0,0\nfar,,3.0,-2.0,1,2,3,1,0,0,0\n"
    cell = load_cell(write_cell(tmp_path, csv_text))  # outside limits is not a load error
    assert joints_outside_limits(cell) == [("far", "j1", 3.0), ("far", "j2", -2.0)]
    assert joints_outside_limits(cell, tol=0.6) == []


def test_note_weight_and_other_joint_columns_are_kept(tmp_path: Path) -> None:
    # A gripper joint hangs off the flange: a joint of the robot, but not of the base-to-tool chain.
    urdf = URDF_2R.replace("</robot>", '  <link name="finger"/>\n  <joint name="gripper" type="prismatic">'
                           '<parent link="flange"/><child link="finger"/><axis xyz="0 1 0"/>'
                           '<limit lower="0" upper="0.04" effort="1" velocity="1"/></joint>\n</robot>')
    csv_text = ("id,note,split,j1,j2,x,y,z,qw,qx,qy,qz,weight,gripper,notes_2\n"
                'a,"first, with comma",,0.1,0.2,1,2,3,1,0,0,0,2.5,0.01,x\n'
                "b,,verification,0.3,0.4,1,2,3,1,0,0,0,,0.02,\n")
    cell = load_cell(write_cell(tmp_path / "src", csv_text, urdf=urdf))
    np.testing.assert_array_equal(cell.weights, [2.5, 1.0])
    assert cell.extra_columns == {"note": ("first, with comma", ""), "gripper": ("0.01", "0.02"),
                                  "notes_2": ("x", "")}
    saved = save_cell(cell, tmp_path / "dst")
    again = load_cell(tmp_path / "dst")
    assert again.extra_columns == cell.extra_columns
    np.testing.assert_array_equal(again.weights, cell.weights)
    assert (tmp_path / "dst" / "robot.urdf").read_text() == urdf  # copied to the new directory
    assert saved.path == tmp_path / "dst"


def test_model_json_robot(tmp_path: Path) -> None:
    model = robots.planar_2r()
    (tmp_path / "model.json").write_text(json.dumps(model_to_dict(model)))
    csv_text = "id,split,q1,q2,x,y,z\nr1,,60,90,0.3,0.4,0\nr2,verification,100,80,0.1,0.5,0\nr3,candidate,70,70,,,\n"
    write_cell(tmp_path, csv_text, urdf=None,
               config=with_config(robot={"model": "model.json"}, measurement={"kind": "position"},
                                  units={"length": "m", "angle": "deg"}))
    cell = load_cell(tmp_path)
    assert cell.joint_names == ("q1", "q2")
    np.testing.assert_allclose(cell.joint_limits, np.deg2rad([[45, 135], [45, 135]]), rtol=1e-15)
    np.testing.assert_allclose(cell.q[0], np.deg2rad([60, 90]), rtol=1e-15)
    assert cell.robot_model().convention == "dh"
    np.testing.assert_array_equal(cell.robot_model().nominal, model.nominal)
    save_cell(cell, tmp_path / "copy")
    assert load_cell(tmp_path / "copy").robot_model().params_dict() == model.params_dict()

    built = new_cell(name="from model", kind="position", q=cell.q, positions=cell.positions, splits=cell.splits,
                     model=model)
    assert built.robot == {"model": "model.json"}
    assert_cells_equal(built, load_cell(save_cell(built, tmp_path / "built").path or tmp_path), exact=True)


def test_image_cell(tmp_path: Path) -> None:
    (tmp_path / "images").mkdir(parents=True)
    (tmp_path / "images" / "0001.png").write_bytes(b"\x89PNG fake")
    csv_text = "id,split,j1,j2,image\n1,,0.1,0.2,images/0001.png\n2,candidate,0.3,0.4,\n"
    write_cell(tmp_path, csv_text, config=with_config(measurement={"kind": "image"}))
    cell = load_cell(tmp_path)
    assert cell.images == ("images/0001.png", "")
    assert cell.quaternions is None
    save_cell(cell, tmp_path / "copy")
    assert (tmp_path / "copy" / "images" / "0001.png").read_bytes() == b"\x89PNG fake"
    assert load_cell(tmp_path / "copy").images == cell.images
    (tmp_path / "measurements.csv").write_text(csv_text.replace("0001.png", "0002.png"))
    with pytest.raises(CellError, match=where("measurements.csv", 1, "image") + ".*not found"):
        load_cell(tmp_path)


def test_contract_check_on_saved_cell(tmp_path: Path) -> None:
    if not CHECK_CELL.exists():
        pytest.skip("the shared contract check is not present")
    rng = np.random.default_rng(7)
    N = 9
    splits = ["calibration"] * 5 + ["verification"] * 3 + ["candidate"]
    positions = rng.normal(size=(N, 3))
    quaternions = random_quaternions(rng, N)
    positions[-1] = quaternions[-1] = np.nan
    cell = new_cell(name="contract", kind="pose", q=rng.uniform(-1, 1, (N, 3)), positions=positions,
                    quaternions=quaternions, splits=splits, urdf=URDF_RRP, length_unit="mm", angle_unit="deg",
                    truth={"model": "urdf", "parameters": {"j1.offset": 0.001}})
    save_cell(cell, tmp_path)
    done = subprocess.run([sys.executable, str(CHECK_CELL), str(tmp_path), "5", "3", "1"],
                          capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "cell ok" in done.stdout


def test_saved_files_are_written_atomically_without_leftovers(tmp_path: Path) -> None:
    cell = load_cell(write_cell(tmp_path / "src"))
    save_cell(cell, tmp_path / "src")  # in place
    assert sorted(p.name for p in (tmp_path / "src").iterdir()) == ["cell.json", "measurements.csv", "robot.urdf"]
    save_json_atomic(tmp_path / "result.json", {"rms": np.float64(0.5), "v": np.arange(3), "bad": float("nan"),
                                                "p": tmp_path})
    assert json.loads((tmp_path / "result.json").read_text()) == {"rms": 0.5, "v": [0, 1, 2], "bad": None,
                                                                  "p": str(tmp_path)}
    write_text_atomic(tmp_path / "result.json", "replaced\n")
    assert (tmp_path / "result.json").read_text() == "replaced\n"
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    with pytest.raises(CellError, match="cannot write"):
        write_text_atomic(tmp_path / "no" / "such" / "dir.txt", "x")


def test_saving_over_a_file_fails_cleanly(tmp_path: Path) -> None:
    cell = load_cell(write_cell(tmp_path / "src"))
    (tmp_path / "file").write_text("keep me")
    with pytest.raises(CellError, match="not a directory"):
        save_cell(cell, tmp_path / "file")
    with pytest.raises(CellError, match="no rows"):
        save_cell(cell.with_rows([]), tmp_path / "empty")
    assert not (tmp_path / "empty").exists()
    assert (tmp_path / "file").read_text() == "keep me"


def test_read_measurements_csv_alone(tmp_path: Path) -> None:
    write_cell(tmp_path)
    model = load_cell(tmp_path).robot_model()
    m = read_measurements_csv(tmp_path / "measurements.csv", joints=model.joints, kind="pose")
    assert m.ids == ("a", "b", "c", "d")
    assert m.q.shape == (4, 2)


# --------------------------------------------------------------------------------------------------
# Validation: every error names the file (and the row and column where there is one) and what to do.


def test_missing_directory(tmp_path: Path) -> None:
    with pytest.raises(CellError, match=re.escape(str(tmp_path / "nope")) + ".*directory not found"):
        load_cell(tmp_path / "nope")


@pytest.mark.parametrize("missing", ["cell.json", "measurements.csv", "robot.urdf"])
def test_missing_file(tmp_path: Path, missing: str) -> None:
    write_cell(tmp_path)
    (tmp_path / missing).unlink()
    with pytest.raises(CellError, match=where(missing) + "file not found"):
        load_cell(tmp_path)


@pytest.mark.parametrize(("cell_json", "message"), [
    ("{not json", "not valid JSON.*line 1 column 2"),
    ("[1, 2]", "must hold a JSON object"),
    (json.dumps(with_config(format="robocal-cell/2")), '"format" must be "robocal-cell/1"'),
    (json.dumps({k: v for k, v in CELL_JSON.items() if k != "format"}), '"format" must be'),
    (json.dumps(with_config(measurement={"kind": "laser"})), "unknown measurement kind 'laser'"),
    (json.dumps(with_config(measurement={})), "unknown measurement kind None"),
    (json.dumps(with_config(units={"length": "cm", "angle": "rad"})), "units.length must be \"m\" or \"mm\""),
    (json.dumps(with_config(units={"length": "m", "angle": "grad"})), "units.angle must be \"rad\" or \"deg\""),
    (json.dumps(with_config(robot={"urdf": "robot.urdf"})), "robot.base_link must be a non-empty string"),
    (json.dumps(with_config(robot={"urdf": "robot.urdf", "model": "m.json"})), '"robot" must be'),
])
def test_bad_cell_json(tmp_path: Path, cell_json: str, message: str) -> None:
    write_cell(tmp_path)
    (tmp_path / "cell.json").write_text(cell_json)
    with pytest.raises(CellError, match=where("cell.json") + message):
        load_cell(tmp_path)


@pytest.mark.parametrize(("urdf", "message"), [
    ("<robot name='x'><link name='a'", "not well-formed XML"),
    ("this is not xml", "not well-formed XML"),
    ("<sdf version='1.6'/>", "not a URDF"),
    ("<robot><link name='a'/></robot>", "cannot be read as a URDF"),
    (URDF_2R.replace('"base_link"', '"base"'), "has no link 'base_link'.*its links are: base, flange, link1, tool0"),
    (URDF_2R.replace('"tool0"', '"tcp"'), "has no link 'tool0'.*its links are: base_link, flange, link1, tcp"),
])
def test_bad_urdf(tmp_path: Path, urdf: str, message: str) -> None:
    write_cell(tmp_path, urdf=urdf)
    with pytest.raises(CellError, match=where("robot.urdf") + message):
        load_cell(tmp_path)


def test_tool_link_not_below_base_link(tmp_path: Path) -> None:
    config = with_config(robot={"urdf": "robot.urdf", "base_link": "tool0", "tool_link": "base_link"})
    write_cell(tmp_path, config=config)
    with pytest.raises(CellError, match=where("robot.urdf") + ".*does not descend"):
        load_cell(tmp_path)


def test_unreadable_urdf(tmp_path: Path) -> None:
    write_cell(tmp_path, urdf=None)
    (tmp_path / "robot.urdf").write_bytes(b"\xff\xfe<robot/>")
    with pytest.raises(CellError, match=where("robot.urdf") + "is not UTF-8"):
        load_cell(tmp_path)


def test_bad_model_json(tmp_path: Path) -> None:
    write_cell(tmp_path, "id,q1,q2,x,y,z\n1,1,1,0,0,0\n", urdf=None,
               config=with_config(robot={"model": "model.json"}, measurement={"kind": "position"}))
    (tmp_path / "model.json").write_text(json.dumps({"format": "robocal-model/1", "convention": "nope"}))
    with pytest.raises(CellError, match=where("model.json") + "is not a usable kinematic model"):
        load_cell(tmp_path)


HEADER = "id,split,j1,j2,x,y,z,qw,qx,qy,qz"


@pytest.mark.parametrize(("header", "column", "message"), [
    ("split,j1,j2,x,y,z,qw,qx,qy,qz", "id", "missing column"),
    ("id,split,j1,x,y,z,qw,qx,qy,qz", "j2", "missing column.*header should read id,split,j1,j2,x,y,z,qw,qx,qy,qz"),
    ("id,split,j1,j2,y,z,qw,qx,qy,qz", "x", "missing column"),
    ("id,split,j1,j2,x,y,z,qx,qy,qz", "qw", "missing column"),
    (HEADER + ",j7", "j7", "unknown joint 'j7': the robot's joints are j1, j2.*start its name with 'note'"),
    (HEADER + ",j1", "j1", "appears twice"),
    (HEADER + ",", "", "header field is empty"),
])
def test_bad_header(tmp_path: Path, header: str, column: str, message: str) -> None:
    n_fields = len(header.split(","))
    row = ",".join(["r1", "", "0.1", "0.2", "0.1", "0.2", "0.3", "1"] + ["0"] * (n_fields - 8))
    write_cell(tmp_path, f"{header}\n{row}\n")
    with pytest.raises(CellError, match=where("measurements.csv", 0, column) + message):
        load_cell(tmp_path)


def test_quaternion_columns_in_a_position_cell(tmp_path: Path) -> None:
    write_cell(tmp_path, config=with_config(measurement={"kind": "position"}))
    with pytest.raises(CellError, match=where("measurements.csv", 0, "qw") + ".*kind is 'position'"):
        load_cell(tmp_path)


@pytest.mark.parametrize(("bad_row", "column", "message"), [
    ("b,,0.3,abc,0.4,0.2,0.3,1,0,0,0", "j2", "value 'abc' is not a number"),
    ("b,,0.3,0.2,0.4,nan,0.3,1,0,0,0", "y", "value 'nan' is NaN or infinite"),
    ("b,,0.3,0.2,0.4,0.2,-inf,1,0,0,0", "z", "NaN or infinite"),
    ("b,,0.3,0.2,0.4,0.2,0.3,1,0,0,Infinity", "qz", "NaN or infinite"),
    ("b,,0.3,0.2,1e999,0.2,0.3,1,0,0,0", "x", "overflows"),
    ("b,,0.3,0.2,0.4,0.2,0.3,1,0,0,1_0", "qz", "not a number"),
    ("b,,0.3,0.2,0.4,,0.3,1,0,0,0", "y", "empty in a calibration row.*set split to candidate"),
    ("b,verification,,0.2,0.4,0.2,0.3,1,0,0,0", "j1", "joint reading is empty"),
    ("b,candidate,0.3,0.2,0.4,,,,,,", "y", "empty in a candidate row; fill all of them or leave them all empty"),
    ("b,,0.3,0.2,0.4,0.2,0.3,1,0.05,0,0", "qw", "norm 1.00124922, not 1 .values off by less than 0.001 are normalised"),
    ("b,,0.3,0.2,0.4,0.2,0.3,0,0,0,0", "qw", "norm 0, not 1"),
    ("a,,0.3,0.2,0.4,0.2,0.3,1,0,0,0", "id", "duplicate id 'a' \\(first used in row 1\\)"),
    (",,0.3,0.2,0.4,0.2,0.3,1,0,0,0", "id", "id is empty"),
    ("b,training,0.3,0.2,0.4,0.2,0.3,1,0,0,0", "split", "split 'training' is not one of calibration"),
    ("b,,0.3,0.2,0.4,0.2,0.3,1,0,0,0,-1", "weight", "weight -1.0 is not between 0 and 1e.06"),
    ("b,,0.3,0.2,0.4,0.2,0.3,1,0,0,0,nan", "weight", "NaN or infinite"),
    ("b,,0.3,0.2,0,4,0.2,0.3,1,0,0,0", None, "has 12 fields but the header has 11.*decimal comma"),
])
def test_bad_row(tmp_path: Path, bad_row: str, column: str | None, message: str) -> None:
    header, first = HEADER, "a,,0.1,0.2,0.5,0.1,0.3,1,0,0,0"
    if column == "weight":
        header, first = header + ",weight", first + ",1"
    write_cell(tmp_path, f"{header}\n{first}\n{bad_row}\n")
    with pytest.raises(CellError, match=where("measurements.csv", 2, column) + message) as info:
        load_cell(tmp_path)
    assert (info.value.file, info.value.row, info.value.column) == ("measurements.csv", 2, column)


def test_quaternion_within_tolerance_is_accepted(tmp_path: Path) -> None:
    write_cell(tmp_path, f"{HEADER}\na,,0,0,0,0,0,1.0000005,0,0,0\n")
    assert load_cell(tmp_path).quaternions is not None


def test_blank_lines_are_skipped_and_rows_keep_their_numbers(tmp_path: Path) -> None:
    write_cell(tmp_path, f"{HEADER}\na,,0,0,0,0,0,1,0,0,0\n\nb,,0,0,0,0,x,1,0,0,0\n\n")
    with pytest.raises(CellError, match=where("measurements.csv", 3, "z")):
        load_cell(tmp_path)


@pytest.mark.parametrize(("csv_text", "row", "message"), [
    ("", None, "is empty; it needs a header line"),
    ("\n\n", None, "is empty"),
    (HEADER + "\n", 1, "has a header but no data rows"),
])
def test_empty_measurements(tmp_path: Path, csv_text: str, row: int | None, message: str) -> None:
    write_cell(tmp_path, csv_text)
    with pytest.raises(CellError, match=where("measurements.csv", row) + message):
        load_cell(tmp_path)


def test_in_memory_cells_are_validated() -> None:
    q = np.zeros((2, 2))
    good: dict[str, Any] = {"name": "m", "kind": "position", "q": q, "positions": np.zeros((2, 3)), "urdf": URDF_2R}
    assert len(new_cell(**good)) == 2
    for change, message in [({"ids": ["a", "a"]}, "ids must be unique"),
                            ({"splits": ["calibration", "train"]}, "splits must be"),
                            ({"weights": [1.0, -1.0]}, "non-negative"),
                            ({"positions": np.full((2, 3), np.nan)}, "needs a finite position"),
                            ({"q": np.zeros((2, 3))}, "expected shape \\(2, 2\\)"),
                            ({"kind": "pose", "quaternions": [[1, 0, 0, 0], [2, 0, 0, 0]]}, "normalise"),
                            ({"model": robots.planar_2r()}, "exactly one"),
                            ({"length_unit": "inch"}, "units.length")]:
        with pytest.raises(CellError, match=message):
            new_cell(**{**good, **change})
