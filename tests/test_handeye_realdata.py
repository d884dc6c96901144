"""The ViSP recordings (Franka, 8 poses each): from the images and flange poses to X and Y with uncertainty,
every method beside ViSP's published answer (skips when ../shared/datasets is absent)."""

from __future__ import annotations

import numpy as np
import pytest

from calib import se3
from calib.handeye import calibrate_hand_eye, check_poses, result_to_json
from tests.handeye_visp import EYE_IN_HAND, EYE_TO_HAND, VISP, load

CASES = [("eye-in-hand", EYE_IN_HAND), ("eye-to-hand", EYE_TO_HAND)]


@pytest.mark.parametrize(("setup", "folder"), CASES)
def test_visp_recording(setup: str, folder) -> None:  # noqa: ANN001
    if not (folder / "franka_image-1.png").exists():
        pytest.skip(f"{folder} not present")
    data = load(folder)
    assert data.n == 8 and check_poses(data, setup).ok
    result = calibrate_hand_eye(data, setup, compare_all=True)
    t_visp, tu_visp = VISP[setup]
    camera = result.X if setup == "eye-in-hand" else result.Y  # T_flange_camera or T_base_camera
    std = result.std[:6] if setup == "eye-in-hand" else result.std[6:]
    # ViSP's answer is another estimate from the same 8 poses, not the truth. Eye-in-hand the default lies
    # within 3 of its predicted std of it, per axis. Eye-to-hand two of the small, far tag's poses keep 1.6-2.2
    # deg of rotation residual (the planar pose ambiguity of a 48 mm tag at 1 m) and the weighted answer
    # differs from ViSP's by 0.8 deg (4.4 std about one axis; stable when any one pose is left out): there,
    # within 1 deg and 3 mm. The std must be honest about 8 poses (the camera's PnP noise alone would claim
    # far less than 0.3 mm).
    d_t = camera[:3, 3] - np.array(t_visp)
    d_r = se3.rotation_log(se3.axis_angle_rotation(np.array(tu_visp) / np.linalg.norm(tu_visp),
                                                   np.deg2rad(np.linalg.norm(tu_visp)))[:3, :3] @ camera[:3, :3].T)
    if setup == "eye-in-hand":
        assert np.all(np.abs(d_t) < 3 * std[:3]), (d_t, std[:3])
        assert np.all(np.abs(d_r) < 3 * std[3:]), (np.rad2deg(d_r), np.rad2deg(std[3:]))
    else:
        assert np.linalg.norm(d_t) < 3e-3 and np.linalg.norm(d_r) < np.deg2rad(1.0), (d_t, np.rad2deg(d_r))
    assert np.linalg.norm(std[:3]) > 3e-4
    # The eye-in-hand set's camera translations are 0.878 of what the flange motions make them (with 26.9 mm
    # squares for the stated 23.6 mm the position residual RMS falls from 5.0 mm to 1.5 mm): said, as a warning
    # on the target size. The eye-to-hand set's scale is 1 within its std.
    scale = result.degeneracy.camera_translation_scale
    warned = any("target size" in w for w in result.degeneracy.warnings)
    if setup == "eye-in-hand":
        assert scale is not None and 0.85 < scale < 0.91 and warned
    else:
        assert scale is not None and abs(scale - 1.0) < 0.02 and not warned
    doc = result_to_json(result, data)
    # The separable closed forms PARK and HORAUD agree with ViSP within 2 mm (datasets README).
    name = result.names[0] if setup == "eye-in-hand" else result.names[1]
    for method in ("park", "horaud"):
        T = np.array(doc["methods"][method][name])
        assert np.linalg.norm(T[:3, 3] - t_visp) < 2e-3, method
    # More poses of a better spread would help, and the product says by how much.
    mp = doc["more_poses"]
    key = f"{result.names[0]}.position_m"
    assert mp["twice_the_poses_wider_spread"][key] < mp["twice_the_poses_same_spread"][key] < mp["now"][key]
