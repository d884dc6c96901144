"""The robot as drawn: a cell's URDF (or one generated from its model.json) loaded for viser.

`robot_drawing(cell)` gives the `yourdfpy.URDF` that `viser.extras.ViserUrdf` draws: the cell's own URDF
(`cell.robot_text`, meshes resolved next to it, then upwards), or for a model.json robot a URDF generated
from the kinematic model by :func:`calib.models.urdf_from_model`, and where the robot model's frame
(the frame `cell.robot_model().fk` is expressed in) sits in the URDF's root link.
"""

from __future__ import annotations

import functools
import io
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from calib.cell import Cell
from calib.errors import CellError

if TYPE_CHECKING:
    import yourdfpy

# The links urdf_from_model writes: world -> base_link -> link1 ... -> flange -> tool0.
MODEL_WORLD_LINK, MODEL_BASE_LINK, MODEL_TOOL_LINK = "world", "base_link", "tool0"


# ----------------------------------------------------------------------------------------------------------
# What is drawn of the robot.


@dataclass(frozen=True)
class RobotDrawing:
    """The URDF drawn for a cell's robot, and where the robot model's frames sit in it.

    Attributes:
        urdf: the loaded URDF (yourdfpy, mutable by design: ViserUrdf moves it).
        source: where it came from, for the GUI: "robot.urdf", or "model.json (drawn from the model)".
        base_link: the chain's first link (cell.json robot.base_link, or base_link for a model.json robot).
        tool_link: the measured link (cell.json robot.tool_link, or tool0).
        T_root_model: (4, 4) pose, in the URDF's root link, of the frame that `cell.robot_model().fk`
            is expressed in (the URDF model's base link; the generated URDF's world link for model.json,
            whose BASE block is the fixed world -> base_link joint). Constant: that frame precedes the chain.
    """

    urdf: yourdfpy.URDF
    source: str
    base_link: str
    tool_link: str
    T_root_model: np.ndarray


def robot_drawing(cell: Cell) -> RobotDrawing:
    """The URDF to draw for `cell`: its robot.urdf, or one generated from its model.json.

    Raises:
        CellError: the robot cannot be drawn (names the robot file).
    """
    if "model" in cell.robot:
        from calib.models import urdf_from_model

        label = str(cell.robot["model"])
        text = urdf_from_model(cell.robot_model(), name=cell.name, base_link=MODEL_BASE_LINK,
                               tool_link=MODEL_TOOL_LINK, world_link=MODEL_WORLD_LINK)
        urdf = load_urdf(text, label, mesh_dir=None)
        return RobotDrawing(urdf, f"{label} (drawn from the model)", MODEL_BASE_LINK, MODEL_TOOL_LINK,
                            _transform(urdf, MODEL_WORLD_LINK))
    label = str(cell.robot["urdf"])
    text = cell.robot_text
    if text is None:  # a cell built in memory always has robot_text; one loaded from disk too
        if cell.path is None:
            raise CellError("the cell has no robot text and no directory to read it from", file=label)
        text = (cell.path / label).read_text(encoding="utf-8")
    mesh_dir = (cell.path / label).parent if cell.path is not None else None
    urdf = load_urdf(text, label, mesh_dir=mesh_dir)
    base_link, tool_link = str(cell.robot["base_link"]), str(cell.robot["tool_link"])
    return RobotDrawing(urdf, label, base_link, tool_link, _transform(urdf, base_link))


def load_urdf(text: str, label: str, mesh_dir: Path | None) -> yourdfpy.URDF:
    import yourdfpy

    kwargs = {}
    if mesh_dir is not None:  # package:// and relative meshes are looked up next to the URDF, then upwards
        kwargs = {"mesh_dir": str(mesh_dir),
                  "filename_handler": functools.partial(yourdfpy.filename_handler_magic, dir=str(mesh_dir))}
    try:
        return yourdfpy.URDF.load(io.StringIO(text), **kwargs)
    except Exception as exc:  # yourdfpy raises KeyError, TypeError, ValueError... for what it cannot draw
        raise CellError(f"cannot be drawn ({type(exc).__name__}: {exc})", file=label) from exc


def _transform(urdf: yourdfpy.URDF, link: str) -> np.ndarray:
    """Pose of `link` in the URDF's root link at the URDF's current configuration."""
    return np.asarray(urdf.get_transform(frame_to=link, frame_from=urdf.base_link), dtype=float)
