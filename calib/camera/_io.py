"""camera.json (`robocal-camera/1`, DESIGN.md 4a): read and write a camera, OpenCV-compatible.

    {"format": "robocal-camera/1", "image_size_px": [w, h], "K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],
     "dist": [k1, k2, p1, p2, k3], "rms_px": 0.11, "method": "nonlinear", "std": {"fx": ..., "k1": ...}}

- `dist` is in OpenCV's order: 5 coefficients ("opencv5"), 8 ("opencv8", the rational model), 4 (k1, k2, p1,
  p2; read as k3 = 0) or empty (no distortion).
- `model` (optional): "opencv5", "opencv8" or "book". A book camera (Tsai's radial k, not an OpenCV model)
  keeps `K` and `dist` OpenCV-compatible (its conversion to "opencv5", so that any OpenCV reader projects
  correctly) and its exact parameters under `"book": {"K": ..., "k_per_px2": k, "conversion_max_px": e}`;
  robocal reads the book camera back from there.
- A stereo rig adds `"T_camera_camera2"` (4x4, metres: the pose of the second camera in the first camera's
  frame) and `"camera2"`: an object with the second camera's own `image_size_px`, `K`, `dist` (and optionally
  `model`, `book`, `rms_px`, `std`), in the same form as the top level.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from calib.camera._bundle import CameraCalibration
from calib.camera._model import MODELS, Camera, CameraError, convert
from calib.camera._stereo import StereoCalibration
from calib.errors import CellError
from calib.io import finite_or_none, save_json_atomic

Array = npt.NDArray[np.float64]
CAMERA_FORMAT = "robocal-camera/1"


@dataclass(frozen=True, eq=False)
class CameraFile:
    """The contents of a camera.json.

    Attributes:
        camera: the (first) camera.
        rms_px: calibration RMS reprojection error, px, or None.
        method: calibration method, or None.
        std: parameter name -> 1-sigma (px for K, the coefficient's unit for dist).
        camera2: the second camera of a stereo rig, or None.
        T_camera_camera2: (4, 4) pose of camera2 in the camera frame, metres, or None.
        rms2_px, std2: the second camera's figures.
    """

    camera: Camera
    rms_px: float | None = None
    method: str | None = None
    std: dict[str, float] = field(default_factory=dict)
    camera2: Camera | None = None
    T_camera_camera2: Array | None = None
    rms2_px: float | None = None
    std2: dict[str, float] = field(default_factory=dict)

    @classmethod
    def from_calibration(cls, calibration: CameraCalibration) -> CameraFile:
        """The camera.json of a single-camera calibration (fixed parameters' std of 0 left out)."""
        return cls(calibration.camera, calibration.rms_px, calibration.method, _free_std(calibration))

    @classmethod
    def from_stereo(cls, rig: StereoCalibration) -> CameraFile:
        """The camera.json of a stereo calibration: both cameras and T_camera_camera2."""
        return cls(rig.camera.camera, rig.camera.rms_px, rig.method, _free_std(rig.camera), rig.camera2.camera,
                   rig.T_camera_camera2, rig.camera2.rms_px, _free_std(rig.camera2))


def _free_std(calibration: CameraCalibration) -> dict[str, float]:
    # Held parameters have std 0 by construction; camera.json lists the estimated ones.
    return {k: v for k, v in calibration.std.items() if k not in calibration.fixed}


def camera_json(cf: CameraFile) -> dict[str, Any]:
    """The JSON object of a camera.json (see the module docstring)."""
    out: dict[str, Any] = {"format": CAMERA_FORMAT, **_camera_obj(cf.camera, cf.rms_px, cf.std)}
    if cf.method is not None:
        out["method"] = cf.method
    if cf.camera2 is not None:
        if cf.T_camera_camera2 is None:
            raise CameraError("a stereo camera.json needs T_camera_camera2 with camera2")
        out["T_camera_camera2"] = np.asarray(cf.T_camera_camera2, dtype=float).tolist()
        out["camera2"] = _camera_obj(cf.camera2, cf.rms2_px, cf.std2)
    return out


def _camera_obj(camera: Camera, rms_px: float | None, std: dict[str, float]) -> dict[str, Any]:
    obj: dict[str, Any] = {"image_size_px": list(camera.image_size_px), "model": camera.model}
    if camera.model == "book":
        conv = convert(camera, model="opencv5")
        obj.update(K=conv.camera.K.tolist(), dist=conv.camera.dist.tolist(),
                   book={"K": camera.K.tolist(), "k_per_px2": float(camera.dist[0]),
                         "conversion_max_px": conv.max_px})
    else:
        obj.update(K=camera.K.tolist(), dist=camera.dist.tolist())
    if rms_px is not None:
        obj["rms_px"] = finite_or_none(rms_px)
    if std:
        obj["std"] = {k: finite_or_none(v) for k, v in std.items()}
    return obj


def write_camera_json(path: str | os.PathLike[str], cf: CameraFile) -> None:
    """Write `cf` to `path` atomically as camera.json.

    Raises:
        CellError: the file cannot be written.
    """
    save_json_atomic(path, camera_json(cf))


def read_camera_json(path: str | os.PathLike[str]) -> CameraFile:
    """Read and check a camera.json.

    Raises:
        CellError: the file is missing, not JSON, or a key holds a bad value (the message names the key).
    """
    p = Path(path)
    label = p.name
    try:
        obj = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CellError("not found; calibrate the camera first (robocal camera calibrate) or give the right path",
                        file=label) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CellError(f"cannot be read as JSON ({exc}); write it again or fix the syntax", file=label) from exc
    return camera_file_from_json(obj, label)


def camera_file_from_json(obj: Any, label: str = "camera.json") -> CameraFile:
    """A CameraFile from a parsed camera.json object; `label` names the file in messages.

    Raises:
        CellError: a missing or bad key.
    """
    if not isinstance(obj, dict):
        raise CellError("must hold a JSON object {...}", file=label)
    if obj.get("format") != CAMERA_FORMAT:
        raise CellError(f'"format" must be "{CAMERA_FORMAT}", got {obj.get("format")!r}; this is not a robocal '
                        "camera file", file=label)
    camera, rms, std = _read_camera(obj, label, "")
    method = obj.get("method")
    if method is not None and not isinstance(method, str):
        raise CellError(f'"method" must be a string, got {method!r}', file=label)
    camera2 = T = None
    rms2, std2 = None, {}
    if "camera2" in obj or "T_camera_camera2" in obj:
        if not isinstance(obj.get("camera2"), dict) or "T_camera_camera2" not in obj:
            raise CellError('a stereo camera.json needs both "camera2" (an object with image_size_px, K, dist) and '
                            '"T_camera_camera2" (4x4)', file=label)
        camera2, rms2, std2 = _read_camera(obj["camera2"], label, "camera2.")
        T = _matrix(obj["T_camera_camera2"], (4, 4), label, "T_camera_camera2")
        R = T[:3, :3]
        if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0 or np.abs(T[3] - [0, 0, 0, 1]).max() > 0:
            raise CellError('"T_camera_camera2" must be a rigid transform (orthonormal rotation, last row 0 0 0 1)',
                            file=label)
    return CameraFile(camera, rms, method, std, camera2, T, rms2, std2)


def _read_camera(obj: dict[str, Any], label: str, prefix: str) -> tuple[Camera, float | None, dict[str, float]]:
    for key in ("image_size_px", "K", "dist"):
        if key not in obj:
            raise CellError(f'"{prefix}{key}" is missing; a camera needs image_size_px, K and dist', file=label)
    size = obj["image_size_px"]
    if (not isinstance(size, list) or len(size) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in size)):
        raise CellError(f'"{prefix}image_size_px" must be [width, height] in whole pixels, got {size!r}', file=label)
    model = obj.get("model")
    if model is not None and model not in MODELS:
        raise CellError(f'"{prefix}model" must be one of {", ".join(MODELS)}, got {model!r}', file=label)
    if model == "book":
        book = obj.get("book")
        if not isinstance(book, dict) or "K" not in book or "k_per_px2" not in book:
            raise CellError(f'"{prefix}book" must hold the book model\'s "K" and "k_per_px2"', file=label)
        K = _matrix(book["K"], (3, 3), label, f"{prefix}book.K")
        dist = np.array([_number(book["k_per_px2"], label, f"{prefix}book.k_per_px2")])
    else:
        K = _matrix(obj["K"], (3, 3), label, f"{prefix}K")
        dist = _vector(obj["dist"], label, f"{prefix}dist")
        if len(dist) == 4:
            dist = np.append(dist, 0.0)
        if len(dist) not in (0, 5, 8):
            raise CellError(f'"{prefix}dist" must hold 0, 4, 5 or 8 coefficients in OpenCV\'s order (k1, k2, p1, p2, '
                            f"k3[, k4, k5, k6]); got {len(dist)} (thin-prism and tilt terms are not supported)",
                            file=label)
        implied = "opencv8" if len(dist) == 8 else "opencv5"
        if model is not None and model != implied:
            raise CellError(f'"{prefix}model" is {model!r} but "{prefix}dist" has {len(dist)} coefficients; '
                            f"{model} takes {8 if model == 'opencv8' else 5}", file=label)
        model = implied
    try:
        camera = Camera(K, dist, (size[0], size[1]), model)
    except CameraError as exc:
        raise CellError(f'"{prefix}K": {exc}', file=label) from None
    rms = obj.get("rms_px")
    if rms is not None:
        rms = _number(rms, label, f"{prefix}rms_px")
        if rms < 0:
            raise CellError(f'"{prefix}rms_px" must not be negative, got {rms:g}', file=label)
    std_obj = obj.get("std", {})
    if not isinstance(std_obj, dict):
        raise CellError(f'"{prefix}std" must be an object such as {{"fx": 0.3}}, got {std_obj!r}', file=label)
    std: dict[str, float] = {}
    for k, v in std_obj.items():
        if v is None:
            continue
        std[k] = _number(v, label, f"{prefix}std.{k}")
        if std[k] < 0:
            raise CellError(f'"{prefix}std.{k}" must not be negative, got {std[k]:g}', file=label)
    return camera, rms, std


def _number(v: Any, label: str, key: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
        raise CellError(f'"{key}" must be a finite number, got {v!r}', file=label)
    return float(v)


def _vector(v: Any, label: str, key: str) -> Array:
    if not isinstance(v, list):
        raise CellError(f'"{key}" must be a list of numbers, got {v!r}', file=label)
    return np.array([_number(x, label, key) for x in v], dtype=np.float64)


def _matrix(v: Any, shape: tuple[int, int], label: str, key: str) -> Array:
    if not isinstance(v, list) or len(v) != shape[0] or not all(isinstance(r, list) and len(r) == shape[1] for r in v):
        raise CellError(f'"{key}" must be a {shape[0]}x{shape[1]} list of rows, got {v!r}', file=label)
    return np.array([[_number(x, label, key) for x in r] for r in v], dtype=np.float64)
