"""Reading a cell's files: bytes, UTF-8 text and JSON with errors that name the file, and the robot file
(URDF or model.json) as the nominal kinematic model."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from calib.cell._format import CELL_JSON, is_inside
from calib.errors import CalibrationError, CellError
from calib.io import load_urdf_checked
from calib.models import KinematicModel, model_from_dict, urdf_model_from_urdf


def read_bytes(path: Path, label: str) -> bytes:
    if not path.is_file():
        raise CellError(f"file not found at {path}; a cell directory must contain it", file=label)
    try:
        return path.read_bytes()
    except OSError as exc:
        raise CellError(f"cannot read the file ({exc.strerror or exc}); check its permissions", file=label) from exc


def read_text(path: Path, label: str) -> str:
    data = read_bytes(path, label)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise CellError(f"is not UTF-8 text (byte {exc.start}); save it as UTF-8", file=label) from exc


def parse_json(text: str, label: str) -> Any:
    """JSON text as Python objects, or a CellError naming `label`."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise CellError(f"is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}; fix the syntax",
                        file=label) from exc
    except (ValueError, RecursionError) as exc:  # an integer of thousands of digits, arrays nested too deep
        raise CellError(f"is not usable JSON ({exc}); fix the file", file=label) from exc


def read_json(path: Path, label: str) -> Any:
    return parse_json(read_text(path, label), label)


def cell_file(directory: Path, rel: str, label: str) -> Path:
    """The path of file `rel` of the cell at `directory`, refused when it leads outside the cell.

    `rel` must be relative without "..", and once symbolic links are followed the file must still lie
    in the cell directory: a cell never reads (and a saved or zipped cell never copies) a file of the
    machine it happens to be opened on.

    Raises:
        CellError: naming `label`.
    """
    if not is_inside(rel):
        raise CellError(f"the path {rel!r} must be relative to the cell directory and inside it (no absolute path, "
                        "no '..'); copy the file into the cell and give its name", file=label)
    path = directory / rel
    try:
        path.resolve().relative_to(directory.resolve())
    except ValueError:
        raise CellError("is a symbolic link that leads outside the cell directory; copy the file itself into the "
                        "cell", file=label) from None
    except (OSError, RuntimeError) as exc:  # a link loop
        raise CellError(f"cannot be resolved ({exc}); replace the link by the file itself", file=label) from exc
    return path


def read_json_object(path: Path, label: str) -> dict[str, Any]:
    data = read_json(path, label)
    if not isinstance(data, dict):
        raise CellError(f"must hold a JSON object, got a {type(data).__name__}", file=label)
    return data


def robot_file(robot: dict[str, Any]) -> str:
    return str(robot["urdf"] if "urdf" in robot else robot["model"])


def check_robot(robot: Any) -> dict[str, Any]:
    example = ('{"urdf": "robot.urdf", "base_link": "base_link", "tool_link": "tool0"} or '
               '{"model": "model.json"}')
    if not isinstance(robot, dict) or ("urdf" in robot) == ("model" in robot):
        raise CellError(f'"robot" must be {example}, got {robot!r}', file=CELL_JSON)
    keys = ("urdf", "base_link", "tool_link") if "urdf" in robot else ("model",)
    for key in keys:
        if not isinstance(robot.get(key), str) or not robot[key]:
            raise CellError(f'robot.{key} must be a non-empty string; "robot" must be {example}', file=CELL_JSON)
    name = robot_file(robot)
    if not is_inside(name) or not name.isprintable():
        raise CellError(f"robot.{'urdf' if 'urdf' in robot else 'model'} is {name!r}: the robot file must be "
                        "named relative to the cell directory and lie inside it (no absolute path, no '..'); copy "
                        "it into the cell", file=CELL_JSON)
    return robot


def robot_chain(robot: dict[str, Any]) -> dict[str, Any]:
    """What of cell.json "robot" the model depends on: the kind of file and the chain's links, not its name."""
    return {k: ("urdf" if k == "urdf" else "model") if k in ("urdf", "model") else v for k, v in robot.items()}


def model_from_text(robot: dict[str, Any], text: str, label: str) -> tuple[KinematicModel, tuple[str, ...]]:
    """The nominal model and the robot's other actuated joints (URDF joints outside the chain)."""
    if "urdf" not in robot:
        data = parse_json(text, label)
        if not isinstance(data, dict):
            raise CellError("must hold a JSON object written by calib.models.model_to_dict", file=label)
        try:
            return model_from_dict(data, where=label), ()
        except CalibrationError as exc:
            raise CellError(f"is not a usable kinematic model: {exc}", file=label) from exc
    urdf = load_urdf_checked(text.encode("utf-8"), label)
    links = sorted(urdf.link_map)
    for role in ("base_link", "tool_link"):
        if robot[role] not in urdf.link_map:
            raise CellError(f"has no link {robot[role]!r} (cell.json robot.{role}); its links are: "
                            f"{', '.join(links)}; set robot.{role} to one of them", file=label)
    try:
        model = urdf_model_from_urdf(urdf, robot["base_link"], robot["tool_link"])
    except CalibrationError as exc:
        raise CellError(f"{exc}; fix the URDF or robot.base_link/robot.tool_link in cell.json", file=label) from exc
    others = tuple(j for j in urdf.actuated_joint_names if j not in model.joint_names)
    return model, others
