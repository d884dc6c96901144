"""model.json: a kinematic table on disk (format robocal-model/1), for cells whose robot has no URDF."""

from __future__ import annotations

from typing import Any

import numpy as np

from calib.errors import ModelError
from calib.models._base import FramePlacement, Joint, KinematicModel
from calib.models._cpc import CPCModel, MCPCModel
from calib.models._dh import DHModel, HayatiModel
from calib.models._urdf import URDFModel

MODEL_FORMAT = "robocal-model/1"
_CLASSES: dict[str, type[KinematicModel]] = {
    "dh": DHModel, "hayati": HayatiModel, "cpc": CPCModel, "mcpc": MCPCModel, "urdf": URDFModel}


def model_to_dict(model: KinematicModel, params: Any = None, *, name: str = "") -> dict[str, Any]:
    """A JSON-ready description: convention, joints with limits, parameters by name (SI units)."""
    return {
        "format": MODEL_FORMAT,
        "name": name,
        "convention": model.convention,
        "joints": [{"name": j.name, "type": j.kind, "lower": j.lower, "upper": j.upper} for j in model.joints],
        **model.structure(),
        **({} if model.placement.is_default() else {"placement": model.placement.as_dict()}),
        "parameters": model.params_dict(params),
        "units": dict(zip(model.param_names, model.param_units, strict=True)),
    }


def model_from_dict(data: dict[str, Any], *, where: str = "model.json") -> KinematicModel:
    """Inverse of `model_to_dict`.

    Raises:
        ModelError: naming the missing or unknown key, or the missing parameters.
    """
    if data.get("format") != MODEL_FORMAT:
        raise ModelError(f"{where}: expected format {MODEL_FORMAT!r}, got {data.get('format')!r}")
    conv = data.get("convention")
    if conv not in _CLASSES:
        raise ModelError(f"{where}: convention must be one of {', '.join(_CLASSES)}, got {conv!r}")
    try:
        joints = tuple(Joint(str(j["name"]), j.get("type", "revolute"), float(j.get("lower", -np.pi)),
                             float(j.get("upper", np.pi))) for j in data["joints"])
        values = {str(k): float(v) for k, v in data["parameters"].items()}
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelError(f"{where}: malformed joints or parameters ({exc})") from exc
    cls = _CLASSES[conv]
    extra: dict[str, Any] = {}
    if data.get("placement"):
        try:
            extra["placement"] = FramePlacement.from_dict(data["placement"])
        except (TypeError, ValueError, AttributeError) as exc:
            raise ModelError(f"{where}: malformed 'placement' ({exc})") from exc
    if cls in (DHModel, HayatiModel):
        extra["forms"] = tuple(data.get("forms", ()))
    if cls is URDFModel:
        if "axes" not in data:
            raise ModelError(f"{where}: a urdf-convention model needs 'axes'")
        extra["axes"] = np.asarray(data["axes"], dtype=np.float64)
    skeleton = cls(joints=joints, **extra)
    missing = [nm for nm in skeleton.param_names if nm not in values]
    unknown = [nm for nm in values if nm not in skeleton.param_names]
    if missing or unknown:
        raise ModelError(f"{where}: parameters missing: {missing or 'none'}; unknown: {unknown or 'none'}")
    nominal = np.array([values[nm] for nm in skeleton.param_names])
    return skeleton.with_nominal(nominal)

