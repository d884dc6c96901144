"""The ViSP hand/eye recordings (../shared/datasets/visp-eye-in-hand, visp-eye-to-hand-apriltag) as hand/eye
data: flange poses from ViSP's vpPoseVector files, camera poses from the images (chessboard or AprilTag) by
calib.camera.board_pose with their covariances. Used by tests/test_handeye_realdata.py and the bench."""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np

from calib import se3
from calib.camera import Camera, _pose
from calib.handeye import HandEyeData
from calib.handeye._images import chessboard_points, detect_chessboard, detect_marker, marker_points

DATASETS = Path(__file__).resolve().parents[2] / "shared" / "datasets"
EYE_IN_HAND = DATASETS / "visp-eye-in-hand"
EYE_TO_HAND = DATASETS / "visp-eye-to-hand-apriltag"
#: ViSP's published answers (datasets README): camera in flange (eye-in-hand) and camera in base (eye-to-hand),
#: translation (m) and theta-u (deg).
VISP = {"eye-in-hand": ((0.0577, -0.0339, -0.0423), (0.10, 0.53, 90.63)),
        "eye-to-hand": ((0.954, -0.051, 0.476), (-63.26, -63.76, 73.89))}


def _camera(folder: Path) -> np.ndarray:
    text = (folder / "franka_camera.xml").read_text()
    v = {k: float(re.search(f"<{k}>([^<]+)</{k}>", text).group(1)) for k in ("px", "py", "u0", "v0")}  # type: ignore[union-attr]
    return np.array([[v["px"], 0.0, v["u0"]], [0.0, v["py"], v["v0"]], [0.0, 0.0, 1.0]])


def _flange(path: Path) -> np.ndarray:
    values = [float(x) for x in re.findall(r"\[\s*([-+0-9.eE]+)\s*\]", path.read_text())]
    assert len(values) == 6, path
    R = se3.axis_angle_rotation(np.array(values[3:]) / np.linalg.norm(values[3:]), np.linalg.norm(values[3:]))
    return se3.make_transform(R[:3, :3], values[:3])


def load(folder: Path) -> HandEyeData:
    """The recording's 8 poses: T_base_flange, T_camera_target (the target frame per DESIGN.md 4a) and each
    camera pose's covariance."""
    K = _camera(folder)
    chessboard = folder == EYE_IN_HAND
    ids, flange, camera, covs = [], [], [], []
    for image in sorted(folder.glob("franka_image-*.png"), key=lambda p: int(p.stem.split("-")[1])):
        n = image.stem.split("-")[1]
        gray = np.asarray(cv2.imread(str(image), cv2.IMREAD_GRAYSCALE), dtype=np.uint8)
        if chessboard:
            uv, X = detect_chessboard(gray, 9, 6), chessboard_points(9, 6, 0.0236)
        else:
            uv, X = detect_marker(gray, "DICT_APRILTAG_36h11", 10), marker_points(0.048)
        assert uv is not None, image
        # Unit pixel noise: the refinement estimates the common scale (a 4-corner tag leaves 2 residual degrees
        # of freedom per image, too few for each image's own noise estimate).
        est = _pose.board_pose(X, uv, Camera(K, np.zeros(5), (640, 480)), sigma_px=1.0)
        ids.append(n)
        flange.append(_flange(folder / f"franka_pose_rPe_{n}.yaml"))
        camera.append(est.T)
        covs.append(est.covariance)
    return HandEyeData(tuple(ids), np.array(flange), np.array(camera), np.array(covs))
