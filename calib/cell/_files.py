"""Reading a cell's files: bytes, UTF-8 text and JSON with errors that name the file, and the robot file
(URDF or model.json) as the nominal kinematic model."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from calib.cell._format import CELL_JSON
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


def read_json(path: Path, label: str) -> Any:
    text = read_text(path, label)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise CellError(f"is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}; fix the syntax",
                        file=label) from exc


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
    return robot


def robot_chain(robot: dict[str, Any]) -> dict[str, Any]:
    """What of cell.json "robot" the model depends on: the kind of file and the chain's links, not its name."""
    return {k: ("urdf" if k == "urdf" else "model") if k in ("urdf", "model") else v for k, v in robot.items()}


def model_from_text(robot: dict[str, Any], text: str, label: str) -> tuple[KinematicModel, tuple[str, ...]]:
    """The nominal model and the robot's other actuated joints (URDF joints outside the chain)."""
    if "urdf" not in robot:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise CellError(f"is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}",
                            file=label) from exc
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
