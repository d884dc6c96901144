"""Which convention identification uses for a robot, and why (`auto`, or the user's choice)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy.typing as npt

from calib.errors import CalibrationError, ConversionError
from calib.models._base import KinematicModel
from calib.models._convert import convert
from calib.models._dh import parallel_links

#: The conventions' names as the messages use them.
CONVENTION_NAMES = {"cpc": "CPC", "mcpc": "MCPC", "dh": "D-H", "hayati": "Hayati (modified D-H)",
                    "urdf": "URDF joint origins"}


@dataclass(frozen=True, eq=False)
class ModelChoice:
    """The nominal model identification uses, which convention it is in and why.

    Attributes:
        model: the nominal model.
        requested: the convention asked for ("auto", "cpc", ...).
        reason: why this convention, in plain words.
        frame_choices: the frames the converter placed to keep the model regular (`FramePlacement.choices`).
        warnings: what this convention cannot do for this robot, most important first.
    """

    model: KinematicModel
    requested: str
    reason: str
    frame_choices: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()

    def as_dict(self) -> dict[str, Any]:
        """The result JSON's `model_choice`; `placement` holds the placed frames exactly (model.json's form),
        so a reader can rebuild the very model the parameters belong to."""
        return {"convention": self.model.convention, "requested": self.requested, "reason": self.reason,
                "frame_choices": list(self.frame_choices), "warnings": list(self.warnings),
                "placement": self.model.placement.as_dict()}


def dh_parallel_warning(model: KinematicModel) -> str | None:
    """The plain statement that a D-H model cannot follow a tilt between the robot's parallel axes, or None."""
    if model.convention != "dh":
        return None
    links = [i for i, parallel in enumerate(parallel_links(model), start=1) if parallel]
    if not links:
        return None
    pairs = ", ".join(f"{i} and {i + 1}" for i in links)
    return (f"D-H cannot represent a tilt between parallel joint axes (joints {pairs} here): their common normal "
            "is undefined, so a small real tilt needs a huge jump of link d, and this fit stays well above the "
            "noise floor, flagging many rows as outliers (the model is at fault, not the data). Use Hayati, CPC "
            "or MCPC instead (--model hayati, cpc or mcpc), or auto (CPC)")


def choose_model(base: KinematicModel, convention: str, *,
                 T_tool_measured: npt.ArrayLike | None = None) -> ModelChoice:
    """`base` (a cell's nominal robot) in `convention`, with why and the frames the converter placed.

    "auto" picks CPC, which converts for every serial geometry now that its frames are placed (joint
    senses, a fixed TOOL rotation), and falls back to the URDF joint-origin model should it not.

    Args:
        base: the nominal robot.
        convention: "auto" or one of CONVENTIONS.
        T_tool_measured: (4, 4) the measured frame in the robot's tool frame where the data give it, so
            that the TOOL frame is placed regular for it too (see `convert`).

    Raises:
        CalibrationError: the robot cannot be written in the requested convention.
    """
    if convention == "auto":
        try:
            model = convert(base, "cpc", T_tool_measured=T_tool_measured)
            reason = ("auto picked CPC, the book's complete and parametrically continuous model (section 3.5): "
                      "its parameters stay small and continuous under small errors for every robot geometry, "
                      "once its frames are placed clear of its singularity b_z = -1"
                      + (" as listed" if model.placement.choices else " (this robot needed no re-placed frame)"))
        except ConversionError as exc:
            model = convert(base, "urdf")
            reason = f"auto picked the URDF joint-origin model: CPC cannot represent this robot ({exc})"
    else:
        try:
            model = convert(base, convention, T_tool_measured=T_tool_measured)
        except ConversionError as exc:
            raise CalibrationError(f"this robot cannot be written in the {convention} convention: {exc}") from exc
        reason = f"{CONVENTION_NAMES.get(convention, convention)}, as requested"
    warning = dh_parallel_warning(model)
    return ModelChoice(model, convention, reason, model.placement.choices, () if warning is None else (warning,))
