"""Tests of the FIGAROH importer (calib/importers/figaroh.py) and `robocal import figaroh`."""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from calib import se3
from calib.cell import load_cell
from calib.cli import main
from calib.errors import CellError
from calib.importers.figaroh import bundle_meshes, import_figaroh, read_figaroh_csv, verification_rows
from calib.models import robots, urdf_from_model

SHARED = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "ur10-figaroh"
JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
          "wrist_3_joint")
POSE_COLUMNS = ["x1", "y1", "z1", "phix1", "phiy1", "phiz1"]


# --------------------------------------------------------------------------------------------------
# Synthetic data: the UR10 D-H model exported as a URDF (world -> base_link -> ... -> flange -> tool0).


def _write_urdf(directory: Path, extra_link1: str = "") -> Path:
    text = urdf_from_model(robots.ur10(), name="ur10")
    if extra_link1:
        text = text.replace('<link name="link1">\n', f'<link name="link1">\n{extra_link1}', 1)
    path = directory / "urdf" / "ur10.urdf"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def _qs(n: int, seed: int = 1) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-np.pi, np.pi, size=(n, 6))


def _write_csv(path: Path, header: Sequence[str], rows: Any) -> Path:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for r in rows:
            w.writerow([repr(float(v)) if isinstance(v, float | np.floating) else v for v in r])
    return path


def _pose_rows(qs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """FK poses (N, 4, 4) of the UR10 model and the FIGAROH rows (N, 6 + 6) x, y, z, rpy, joints."""
    Ts = robots.ur10().fk(None, qs)
    rows = np.column_stack([Ts[:, :3, 3], se3.rpy_from_matrix(Ts), qs])
    return Ts, rows


@pytest.fixture
def synthetic(tmp_path: Path) -> dict[str, Any]:
    urdf = _write_urdf(tmp_path / "src")
    qs = _qs(20)
    Ts, rows = _pose_rows(qs)
    path = _write_csv(tmp_path / "calib.csv", [*POSE_COLUMNS, *JOINTS], rows)
    return {"csv": path, "urdf": urdf, "qs": qs, "Ts": Ts, "rows": rows, "tmp": tmp_path}


def _import(data: dict[str, Any], out: str = "cell", csv: Path | None = None, **kw: Any) -> Any:
    """import_figaroh on the synthetic URDF, chain world -> tool0, seed 0, unless `kw` says otherwise."""
    args: dict[str, Any] = {"base_link": "world", "tool_link": "tool0", "rng": 0, **kw}
    return import_figaroh(data["csv"] if csv is None else csv, data["urdf"], out_dir=data["tmp"] / out, **args)


# --------------------------------------------------------------------------------------------------
# Round trip.


def test_synthetic_import_reproduces_fk_and_the_cell_format(synthetic: dict[str, Any]) -> None:
    saved = _import(synthetic)
    cell = load_cell(synthetic["tmp"] / "cell")
    assert saved.path == synthetic["tmp"] / "cell" and cell.kind == "pose" and len(cell) == 20
    assert cell.joint_names == JOINTS
    np.testing.assert_array_equal(cell.q, synthetic["qs"])
    np.testing.assert_allclose(cell.Ts_world_measured(), synthetic["Ts"], atol=1e-12, rtol=0)
    assert cell.quaternions is not None
    np.testing.assert_allclose(np.linalg.norm(cell.quaternions, axis=1), 1.0, atol=1e-12)
    # Noise-free, base and tool identity: the cell's own nominal robot reproduces its measurements.
    np.testing.assert_allclose(cell.robot_model().fk(None, cell.q), cell.Ts_world_measured(), atol=1e-12)
    assert cell.ids == tuple(f"row{i:03d}" for i in range(1, 21))
    assert cell.splits.count("verification") == 5 and cell.splits.count("calibration") == 15

    # The basics the outside contract checks, read with plain csv/json.
    d = synthetic["tmp"] / "cell"
    config = json.loads((d / "cell.json").read_text())
    assert config["format"] == "robocal-cell/1"
    assert config["robot"] == {"urdf": "robot.urdf", "base_link": "world", "tool_link": "tool0"}
    assert config["measurement"]["kind"] == "pose" and config["units"] == {"length": "m", "angle": "rad"}
    record = config["import"]
    assert record["format"] == "figaroh" and record["source"] == "calib.csv" and record["rows"] == 20
    assert record["verify_fraction"] == 0.25 and record["seed"] == 0 and record["marker"] == 1
    assert record["warnings"] == []
    with (d / "measurements.csv").open() as f:
        table = list(csv.DictReader(f))
    assert list(table[0]) == ["id", "split", *JOINTS, "x", "y", "z", "qw", "qx", "qy", "qz"]
    assert len({r["id"] for r in table}) == 20
    assert (d / "robot.urdf").read_text() == synthetic["urdf"].read_text()


def test_split_is_reproducible_evenly_spread_and_seeded(synthetic: dict[str, Any]) -> None:
    qs = _qs(18)
    _, rows = _pose_rows(qs)
    path = _write_csv(synthetic["tmp"] / "c18.csv", [*POSE_COLUMNS, *JOINTS], rows)
    splits = {}
    for seed in range(6):
        splits[seed] = _import(synthetic, out=f"s{seed}", csv=path, rng=seed).splits
    again = _import(synthetic, out="again", csv=path, rng=3).splits
    assert again == splits[3]
    assert load_cell(synthetic["tmp"] / "s3").splits == splits[3]
    assert len(set(splits.values())) > 1, "the seed does not change the split"
    for s in splits.values():
        picks = np.flatnonzero(np.array(s) == "verification")
        assert len(picks) == 5  # round(0.25 * 18 = 4.5) half up, not to even
        gaps = np.diff(np.r_[picks, picks[0] + 18])
        assert set(gaps) <= {3, 4}


def test_verification_rows_counts_and_spacing() -> None:
    rng = np.random.default_rng(7)
    for _ in range(300):
        n = int(rng.integers(2, 200))
        f = float(rng.uniform(0, 0.9))
        k = int(np.floor(f * n + 0.5))
        if k == 0 or k >= n:
            continue
        picks = verification_rows(n, f, rng)
        assert len(picks) == k and len(set(picks.tolist())) == k
        assert picks.min() >= 0 and picks.max() < n and np.all(np.diff(picks) > 0)
        gaps = np.diff(np.r_[picks, picks[0] + n])
        assert gaps.min() >= np.floor(n / k) and gaps.max() <= np.ceil(n / k)
    assert len(verification_rows(23, 0.25, np.random.default_rng(0))) == 6
    assert len(verification_rows(5, 0.0, np.random.default_rng(0))) == 0


def test_zero_fraction_keeps_every_row_for_calibration(synthetic: dict[str, Any]) -> None:
    cell = _import(synthetic, verify_fraction=0.0)
    assert set(cell.splits) == {"calibration"}


def test_joint_columns_in_any_order_and_unnamed_in_chain_order(synthetic: dict[str, Any]) -> None:
    rows, tmp = synthetic["rows"], synthetic["tmp"]
    order = [5, 2, 0, 4, 1, 3]
    shuffled = _write_csv(tmp / "shuffled.csv", [*POSE_COLUMNS, *(JOINTS[i] for i in order)],
                          np.column_stack([rows[:, :6], rows[:, 6:][:, order]]))
    cell = _import(synthetic, out="shuffled", csv=shuffled)
    np.testing.assert_array_equal(cell.q, synthetic["qs"])
    assert cell.config["import"]["warnings"] == []

    unnamed = _write_csv(tmp / "unnamed.csv", [*POSE_COLUMNS, *(f"q{i}" for i in range(1, 7))], rows)
    cell = _import(synthetic, out="unnamed", csv=unnamed)
    np.testing.assert_array_equal(cell.q, synthetic["qs"])
    (warning,) = cell.config["import"]["warnings"]
    assert "q1, q2, q3, q4, q5, q6 were taken as shoulder_pan_joint" in warning


def test_position_only_marker_gives_a_position_cell(synthetic: dict[str, Any]) -> None:
    rows = synthetic["rows"]
    path = _write_csv(synthetic["tmp"] / "pos.csv", ["x1", "y1", "z1", *JOINTS], np.column_stack([rows[:, :3],
                                                                                                rows[:, 6:]]))
    _import(synthetic, csv=path)
    cell = load_cell(synthetic["tmp"] / "cell")
    assert cell.kind == "position" and cell.quaternions is None
    np.testing.assert_array_equal(cell.positions, synthetic["Ts"][:, :3, 3])


def test_several_markers_need_a_choice(synthetic: dict[str, Any]) -> None:
    rows = synthetic["rows"]
    offset = rows[:, :6] + [0.5, 0.25, 0.125, 0.0, 0.0, 0.0]
    path = _write_csv(synthetic["tmp"] / "two.csv",
                      [*POSE_COLUMNS, "x2", "y2", "z2", "phix2", "phiy2", "phiz2", *JOINTS],
                      np.column_stack([rows[:, :6], offset, rows[:, 6:]]))
    with pytest.raises(CellError, match=r"has 2 markers \(1, 2\).*only one marker.*--marker K") as exc:
        _import(synthetic, csv=path)
    assert exc.value.row == 0
    assert not (synthetic["tmp"] / "cell").exists()
    with pytest.raises(CellError, match="has no marker 3"):
        _import(synthetic, csv=path, marker=3)
    cell = _import(synthetic, csv=path, marker=2)
    np.testing.assert_array_equal(cell.positions, offset[:, :3])
    assert cell.config["import"]["marker"] == 2
    assert any("marker(s) 1 were ignored" in w for w in cell.config["import"]["warnings"])


def test_joints_outside_the_chain_are_kept_verbatim(synthetic: dict[str, Any]) -> None:
    cell = _import(synthetic, tool_link="link3")
    assert cell.joint_names == JOINTS[:3]
    assert list(cell.extra_columns) == list(JOINTS[3:])
    loaded = load_cell(synthetic["tmp"] / "cell")
    assert loaded.extra_columns == cell.extra_columns
    np.testing.assert_array_equal(np.array(loaded.extra_columns["wrist_3_joint"], dtype=float),
                                  synthetic["qs"][:, 5])


def test_reimport_replaces_an_earlier_import(synthetic: dict[str, Any]) -> None:
    _import(synthetic, name="first")
    cell = _import(synthetic, name="second", verify_fraction=0.5)
    loaded = load_cell(synthetic["tmp"] / "cell")
    assert loaded.name == "second" == cell.name and loaded.splits.count("verification") == 10



def test_reimport_drops_what_was_made_from_the_earlier_data(synthetic: dict[str, Any]) -> None:
    """The earlier import's identification and selection describe data that is gone: they are removed, so
    that `robocal report` and the workbench do not present them as the new cell's results; a re-import that
    fails leaves them in place."""
    _import(synthetic, name="first")
    out = synthetic["tmp"] / "cell"
    (out / "identification.json").write_text("{}")
    (out / "selection.json").write_text("{}")
    broken = synthetic["tmp"] / "broken.csv"
    broken.write_text("not,a,figaroh,table\n1,2\n")
    with pytest.raises(CellError):
        _import(synthetic, csv=broken)
    assert (out / "identification.json").exists() and (out / "selection.json").exists()
    _import(synthetic, name="second")
    assert not (out / "identification.json").exists() and not (out / "selection.json").exists()


# --------------------------------------------------------------------------------------------------
# Meshes.


def test_meshes_are_found_copied_and_rewritten(tmp_path: Path) -> None:
    src = tmp_path / "ws" / "robot_pkg"
    files = {
        src / "meshes" / "visual" / "link1.dae": b"dae",  # package://robot_pkg/meshes/... from a parent
        tmp_path / "ws" / "other_pkg" / "meshes" / "link1.stl": b"other",  # package://other_pkg/... as pkg/rest
        src / "meshes" / "link1.stl": b"mine",  # same destination name as other_pkg's: kept apart
        src / "urdf" / "local" / "tex.png": b"png",  # relative to the URDF
    }
    for path, data in files.items():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    visuals = "".join(
        f'    <visual><geometry><mesh filename="{uri}"/></geometry></visual>\n' for uri in (
            "package://robot_pkg/meshes/visual/link1.dae", "package://robot_pkg/meshes/link1.stl",
            "package://other_pkg/meshes/link1.stl", "package://missing_pkg/meshes/gone.stl",
            "package://robot_pkg/meshes/visual/link1.dae"))
    visuals += '    <visual><geometry><box size="1 1 1"/></geometry>' \
               '<material name="t"><texture filename="local/tex.png"/></material></visual>\n'
    visuals += '    <gazebo><plugin filename="libplugin.so" name="p"/></gazebo>\n'
    urdf = _write_urdf(src, extra_link1=visuals)
    _, rows = _pose_rows(_qs(8))
    path = _write_csv(tmp_path / "c.csv", [*POSE_COLUMNS, *JOINTS], rows)

    bundle = bundle_meshes(urdf.read_text(), urdf.parent)
    assert bundle.missing == ("package://missing_pkg/meshes/gone.stl",)
    assert [d for d, _ in bundle.files] == ["meshes/visual/link1.dae", "meshes/link1.stl", "meshes/other_pkg/link1.stl",
                                            "meshes/local/tex.png"]

    cell = import_figaroh(path, urdf, base_link="world", tool_link="tool0", out_dir=tmp_path / "cell", rng=0)
    d = tmp_path / "cell"
    text = (d / "robot.urdf").read_text()
    assert "package://robot_pkg" not in text and "package://other_pkg" not in text
    assert 'filename="package://missing_pkg/meshes/gone.stl"' in text  # kept, with a warning
    assert 'filename="libplugin.so"' in text
    assert (d / "meshes" / "visual" / "link1.dae").read_bytes() == b"dae"
    assert (d / "meshes" / "link1.stl").read_bytes() == b"mine"
    assert (d / "meshes" / "other_pkg" / "link1.stl").read_bytes() == b"other"
    assert (d / "meshes" / "local" / "tex.png").read_bytes() == b"png"
    for uri in ("meshes/visual/link1.dae", "meshes/link1.stl", "meshes/other_pkg/link1.stl", "meshes/local/tex.png"):
        assert f'filename="{uri}"' in text
    record = cell.config["import"]
    assert record["meshes_copied"] == 4
    (warning,) = record["warnings"]
    assert "package://missing_pkg/meshes/gone.stl not found" in warning
    assert load_cell(d).robot_model().joint_names == JOINTS


# --------------------------------------------------------------------------------------------------
# Bad input.


def _bad_csv(synthetic: dict[str, Any], header: Sequence[str], rows: Any) -> Path:
    """A CSV written field by field, without quoting, so that a value such as "1,5" splits as a user's would."""
    path = synthetic["tmp"] / "bad.csv"
    lines = [",".join(header)]
    lines += [",".join(v if isinstance(v, str) else repr(float(v)) for v in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def _edit(rows: np.ndarray, r: int, c: int, value: str) -> list[list[Any]]:
    out: list[list[Any]] = [[repr(float(v)) for v in row] for row in rows]
    out[r][c] = value
    return out


@pytest.mark.parametrize(("value", "message"), [
    ("abc", "value 'abc' is not a number"),
    ("nan", "value 'nan' is NaN or infinite.*remove that row"),
    ("", "value is empty"),
    ("1,5", "fields but the header has 12"),
])
def test_bad_values_name_file_row_and_column(synthetic: dict[str, Any], value: str, message: str) -> None:
    path = _bad_csv(synthetic, [*POSE_COLUMNS, *JOINTS], _edit(synthetic["rows"], 2, 8, value))
    with pytest.raises(CellError, match=message) as exc:
        _import(synthetic, csv=path)
    assert exc.value.file == str(path) and exc.value.row == 3
    if value != "1,5":
        assert exc.value.column == "elbow_joint"
    assert not (synthetic["tmp"] / "cell").exists(), "nothing may be written for bad input"


@pytest.mark.parametrize(("header", "message", "column"), [
    ([*POSE_COLUMNS, *JOINTS[:5], "foo"], "neither a marker column.*nor a joint of the URDF chain", "foo"),
    ([*POSE_COLUMNS, *JOINTS[:5], "q6"], "neither a marker column", "q6"),
    (["x1", "y1", "z1", "phix1", "phiy1", "roll", *JOINTS], "missing column phiz1", "phiz1"),
    (["x1", "y1", "phix1", "phiy1", "phiz1", "zz", *JOINTS], "missing column z1", "z1"),
    ([*POSE_COLUMNS, *JOINTS[:5], *JOINTS[:1]], "appears twice", "shoulder_pan_joint"),
    (["a", "b", "c", "d", "e", "f", *JOINTS], "has no marker columns", None),
    (["", *POSE_COLUMNS[1:], *JOINTS], "index=False", None),
])
def test_bad_headers(synthetic: dict[str, Any], header: list[str], message: str, column: str | None) -> None:
    path = _bad_csv(synthetic, header, synthetic["rows"])
    with pytest.raises(CellError, match=message) as exc:
        _import(synthetic, csv=path)
    assert exc.value.row == 0 and exc.value.column == column


def test_missing_joint_columns(synthetic: dict[str, Any]) -> None:
    rows = synthetic["rows"]
    path = _bad_csv(synthetic, [*POSE_COLUMNS, *JOINTS[:5]], rows[:, :11])
    with pytest.raises(CellError, match="missing joint column 'wrist_3_joint'.*--base-link") as exc:
        _import(synthetic, csv=path)
    assert exc.value.column == "wrist_3_joint"
    path = _bad_csv(synthetic, [*POSE_COLUMNS, "j1", "j2", "j3", "j4", "j5"], rows[:, :11])
    with pytest.raises(CellError, match="neither a marker column"):
        _import(synthetic, csv=path)


def test_bad_files(synthetic: dict[str, Any]) -> None:
    tmp = synthetic["tmp"]
    with pytest.raises(CellError, match="FIGAROH CSV file not found"):
        _import(synthetic, csv=tmp / "nope.csv")
    with pytest.raises(CellError, match="URDF file not found"):
        import_figaroh(synthetic["csv"], tmp / "nope.urdf", base_link="world", tool_link="tool0",
                       out_dir=tmp / "cell", rng=0)
    (tmp / "empty.csv").write_text("")
    with pytest.raises(CellError, match="is empty"):
        _import(synthetic, csv=tmp / "empty.csv")
    (tmp / "header.csv").write_text(",".join([*POSE_COLUMNS, *JOINTS]) + "\n\n")
    with pytest.raises(CellError, match="no data rows"):
        _import(synthetic, csv=tmp / "header.csv")
    (tmp / "numbers.csv").write_text("\n".join(",".join(repr(float(v)) for v in r) for r in synthetic["rows"]))
    with pytest.raises(CellError, match="has no header line"):
        _import(synthetic, csv=tmp / "numbers.csv")
    (tmp / "semicolon.csv").write_text(";".join([*POSE_COLUMNS, *JOINTS]) + "\n")
    with pytest.raises(CellError, match="row 0: is separated by semicolons, not commas"):
        _import(synthetic, csv=tmp / "semicolon.csv")
    (tmp / "broken.urdf").write_text("<robot><link name='a'>")
    with pytest.raises(CellError, match="not well-formed XML"):
        import_figaroh(synthetic["csv"], tmp / "broken.urdf", base_link="a", tool_link="a", out_dir=tmp / "cell",
                       rng=0)
    with pytest.raises(CellError, match="base link 'base' is not in the URDF.*check --base-link"):
        _import(synthetic, base_link="base")
    with pytest.raises(CellError, match="does not descend from"):
        _import(synthetic, base_link="tool0", tool_link="world")


@pytest.mark.parametrize(("fraction", "message"), [
    (0.95, "between 0 and 0.9"), (-0.1, "between 0 and 0.9"), (float("nan"), "between 0 and 0.9"),
    (0.02, "rounds to no row"),
])
def test_bad_verify_fraction(synthetic: dict[str, Any], fraction: float, message: str) -> None:
    with pytest.raises(CellError, match=message):
        _import(synthetic, verify_fraction=fraction)
    assert not (synthetic["tmp"] / "cell").exists()


def test_fraction_leaving_no_calibration_row(synthetic: dict[str, Any]) -> None:
    path = _write_csv(synthetic["tmp"] / "one.csv", [*POSE_COLUMNS, *JOINTS], synthetic["rows"][:1])
    with pytest.raises(CellError, match="leaves no calibration row"):
        _import(synthetic, csv=path, verify_fraction=0.9)


def test_output_directory_holding_something_else_is_refused(synthetic: dict[str, Any]) -> None:
    out = synthetic["tmp"] / "cell"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    with pytest.raises(CellError, match="exists and is not empty"):
        _import(synthetic)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    (synthetic["tmp"] / "file").write_text("x")
    with pytest.raises(CellError, match="is not a directory"):
        _import(synthetic, out="file")


def test_read_figaroh_csv_directly(synthetic: dict[str, Any]) -> None:
    table = read_figaroh_csv(synthetic["csv"], joint_names=JOINTS)
    assert len(table) == 20 and table.kind == "pose" and table.marker == 1
    np.testing.assert_allclose(table.Ts_world_marker(), synthetic["Ts"], atol=1e-12)


# --------------------------------------------------------------------------------------------------
# The command line.


def test_cli_import_end_to_end(synthetic: dict[str, Any], capsys: pytest.CaptureFixture[str]) -> None:
    out = synthetic["tmp"] / "cli"
    argv = ["import", "figaroh", str(synthetic["csv"]), "--urdf", str(synthetic["urdf"]), "--base-link", "world",
            "--tool-link", "tool0", "--out", str(out), "--verify-fraction", "0.2", "--seed", "5", "--name", "UR10 sim"]
    assert main(argv) == 0
    assert "wrote" in capsys.readouterr().out
    cell = load_cell(out)
    assert cell.name == "UR10 sim" and cell.splits.count("verification") == 4
    assert cell.config["import"]["seed"] == 5 and cell.config["import"]["verify_fraction"] == 0.2
    expected = import_figaroh(synthetic["csv"], synthetic["urdf"], base_link="world", tool_link="tool0",
                              out_dir=synthetic["tmp"] / "lib", verify_fraction=0.2, rng=5)
    assert cell.splits == expected.splits

    bad = _bad_csv(synthetic, [*POSE_COLUMNS, *JOINTS], _edit(synthetic["rows"], 0, 0, "x"))
    assert main([*argv[:2], str(bad), *argv[3:]]) == 2
    err = capsys.readouterr().err
    assert "robocal import: error:" in err and "row 1" in err and "'x1'" in err
    with pytest.raises(SystemExit):
        main(["import", "other", str(synthetic["csv"]), *argv[3:]])


# --------------------------------------------------------------------------------------------------
# The real data set (../shared/datasets/ur10-figaroh), skipped when absent.


@pytest.mark.realdata
@pytest.mark.skipif(not (SHARED / "calibration.csv").exists(), reason="shared UR10 FIGAROH data set not present")
def test_real_ur10_figaroh_data(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ur10"
    assert main(["import", "figaroh", str(SHARED / "calibration.csv"), "--urdf", str(SHARED / "urdf" /
                 "ur10_robot.urdf"), "--base-link", "base_link", "--tool-link", "wrist_3_link", "--out", str(out)]) == 0
    capsys.readouterr()
    cell = load_cell(out)
    assert cell.kind == "pose" and len(cell) == 23 and cell.joint_names == JOINTS
    assert cell.splits.count("verification") == 6 and cell.splits.count("calibration") == 17  # round(5.75)
    with (SHARED / "calibration.csv").open() as f:
        table = list(csv.DictReader(f))
    np.testing.assert_array_equal(cell.q, [[float(r[j]) for j in JOINTS] for r in table])
    np.testing.assert_array_equal(cell.positions, [[float(r[c]) for c in POSE_COLUMNS[:3]] for r in table])
    R = se3.matrix_from_rpy(np.array([[float(r[c]) for c in POSE_COLUMNS[3:]] for r in table]))
    np.testing.assert_allclose(cell.Ts_world_measured()[:, :3, :3], R[:, :3, :3], atol=1e-12)

    text = (out / "robot.urdf").read_text()
    assert "package://ur_description" not in text
    meshes = sorted(p.relative_to(out).as_posix() for p in (out / "meshes").rglob("*") if p.is_file())
    assert "meshes/ur10e/visual/base.dae" in meshes and "meshes/ur10e/collision/base.stl" in meshes
    assert len(meshes) == 14
    for m in meshes:
        assert f'filename="{m}"' in text
    record = json.loads((out / "cell.json").read_text())["import"]
    assert record["rows"] == 23 and record["source"] == "calibration.csv" and record["seed"] == 0
    # The camera mount, tool tip and D435 meshes are not shipped with the data set: kept, and reported.
    missing = sorted(w.split()[1] for w in record["warnings"])
    assert missing == ["package://agimus-demos/meshes/ur10e_d435_mount.stl",
                       "package://agimus-demos/meshes/ur10e_tip.stl",
                       "package://realsense2_description/meshes/d435.dae"]
