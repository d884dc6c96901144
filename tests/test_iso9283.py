"""ISO 9283 pose and distance characteristics (issue 14): hand-computed reference cases, the five-pose test
cube and the extended grid, and a test run on a simulated cell's twin through `robocal iso9283`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from calib import se3
from calib.cli import main
from calib.compensate._iso9283 import (
    cube_poses,
    distance_characteristics,
    grid_poses,
    iso9283,
    pose_characteristics,
    simulate_repeats,
)
from calib.errors import CalibrationError
from calib.sim import noise_preset, simulate, write_simulated_cell


def test_pose_accuracy_and_repeatability_by_hand() -> None:
    """Three cycles at (1, 0, 0), (-1, 0, 0), (0, 0, 3) mm, rotated about x by 2, -2, 3 mrad, commanded at
    the origin without rotation. By hand: barycentre (0, 0, 1) mm, AP_p = 1 mm; l = sqrt 2, sqrt 2, 2 mm,
    l_bar = 1.60947571 mm, S_l = 0.33820396 mm, RP_l = l_bar + 3 S_l = 2.62408758 mm; a_bar = 1 mrad,
    S_a = sqrt(((1)^2 + (-3)^2 + (2)^2) / 2) = sqrt 7 mrad, RP_a = 3 sqrt 7 = 7.93725393 mrad; b and c 0."""
    mm, mrad = 1e-3, 1e-3
    Ts = np.stack([se3.rot_x(a * mrad) for a in (2.0, -2.0, 3.0)])
    Ts[:, :3, 3] = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 0, 3.0]]) * mm
    r = pose_characteristics("P1", np.eye(4), Ts)
    assert r.AP_p == pytest.approx(1.0 * mm, abs=1e-15)
    np.testing.assert_allclose(r.AP_xyz, [0.0, 0.0, 1.0 * mm], atol=1e-15)
    assert r.RP_l == pytest.approx(2.62408758 * mm, abs=1e-11)
    np.testing.assert_allclose(r.AP_abc, [1.0 * mrad, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(r.RP_abc, [7.93725393 * mrad, 0.0, 0.0], atol=1e-11)
    with pytest.raises(CalibrationError, match="at least 2 cycles"):
        pose_characteristics("P1", np.eye(4), Ts[:1])


def test_distance_accuracy_by_hand() -> None:
    """Two poses commanded 100 mm apart along x, measured 100.1, 99.9, 100.3 mm apart: AD_p = D_bar - D_c =
    0.1 mm, S_D = sqrt((0 + 0.04 + 0.04) / 2) = 0.2 mm, RD_p = 0.6 mm; AD_x the same 0.1 mm."""
    Tc = np.stack([np.eye(4), se3.translation([0.1, 0.0, 0.0])])
    Ts = np.zeros((2, 3, 4, 4))
    Ts[:] = np.eye(4)
    Ts[1, :, 0, 3] = np.array([100.1, 99.9, 100.3]) * 1e-3
    d = distance_characteristics(("P2", "P4"), Tc, Ts)
    assert d.AD_p == pytest.approx(0.1e-3, abs=1e-15) and d.RD_p == pytest.approx(0.6e-3, abs=1e-15)
    np.testing.assert_allclose(d.AD_xyz, [0.1e-3, 0.0, 0.0], atol=1e-15)
    report = iso9283(("P2", "P4"), Tc, list(Ts))
    assert report["summary"]["AD_p_max_m"] == pytest.approx(0.1e-3) and report["distances"][0]["poses"] == ["P2", "P4"]


def test_cube_and_grid_poses() -> None:
    """P1 at the centre; P2-P5 on one diagonal plane of the cube, each a tenth of that plane's diagonal
    (side sqrt 3) from its corner; the extended grid has k^3 >= n poses inside the cube."""
    centre, side, R = np.array([0.5, 0.1, 0.3]), 0.4, se3.rot_z(0.3)[:3, :3]
    ids, Ts = cube_poses(centre, side, R)
    assert ids == ("P1", "P2", "P3", "P4", "P5")
    p = Ts[:, :3, 3]
    np.testing.assert_allclose(p[0], centre, atol=1e-15)
    corners = centre + side / 2 * np.array([[-1, -1, -1], [1, -1, -1], [1, 1, 1], [-1, 1, 1]])
    np.testing.assert_allclose(np.linalg.norm(p[1:] - corners, axis=1), 0.1 * side * np.sqrt(3), rtol=1e-12)
    normal = np.cross(p[2] - p[1], p[4] - p[1])
    np.testing.assert_allclose((p[1:] - p[1]) @ normal, 0.0, atol=1e-15)  # coplanar with the centre too
    assert abs((p[0] - p[1]) @ normal) < 1e-15
    np.testing.assert_allclose(Ts[:, :3, :3], np.broadcast_to(R, (5, 3, 3)))
    gids, G = grid_poses(centre, side, R, 100)
    assert len(gids) == 125 and np.all(np.abs(G[:, :3, 3] - centre) <= 0.4 * side + 1e-12)


def test_twin_repeatability_follows_joint_noise_and_backlash() -> None:
    """A noise-free robot repeats exactly (RP 0) and lands on target (AP 0); joint noise gives RP, backlash
    a systematic AP that the cycles repeat (RP unchanged by it)."""
    from calib.models import robots

    model = robots.puma560_cpc_nominal()
    q = np.array([[0.2, -0.8, 1.0, 0.3, 0.7, 0.1], [0.4, -0.6, 0.8, 0.1, 0.9, -0.2]])
    T = model.fk(None, q)

    def fk(qs: np.ndarray) -> np.ndarray:
        return model.fk(None, qs)

    rng = np.random.default_rng(0)
    exact = iso9283(("A", "B"), T, list(simulate_repeats(fk, q, 5, rng)))
    assert exact["summary"]["AP_p_max_m"] < 1e-15 and exact["summary"]["RP_l_max_m"] < 1e-15
    lash = iso9283(("A", "B"), T, list(simulate_repeats(fk, q, 5, rng, backlash_rad=1e-3)))
    assert lash["summary"]["AP_p_max_m"] > 1e-4 and lash["summary"]["RP_l_max_m"] < 1e-12
    noisy = iso9283(("A", "B"), T, list(simulate_repeats(fk, q, 30, rng, joint_noise_rad=1e-4)))
    assert 1e-5 < noisy["summary"]["RP_l_max_m"] < 1e-3


def test_iso9283_cli_on_a_twin(tmp_path: Path) -> None:
    """`robocal iso9283 --simulate` on a simulated PUMA cell: the plan and the measurements written, the
    report with every pose's AP/RP and the P2-P4 distance; without backlash the calibrated robot's AP is
    within 1.5 times the verification RMS; an extended plan of at least 100 poses is written."""
    sim = simulate("puma560", n_calibration=40, n_verification=20, n_candidates=0, noise=noise_preset("II"),
                   rng=np.random.default_rng(4), camera="none")
    write_simulated_cell(sim, tmp_path / "cell")
    cell = str(tmp_path / "cell")
    assert main(["identify", cell, "--out", str(tmp_path / "r.json"), "--cross-validation", "never"]) == 0
    assert main(["iso9283", cell, "--plan", str(tmp_path / "plan.csv"), "--measurements", str(tmp_path / "rep.csv"),
                 "--out", str(tmp_path / "iso.json"), "--simulate", "--cycles", "10", "--backlash-mrad", "0"]) == 0
    report = json.loads((tmp_path / "iso.json").read_text())
    assert [p["pose"] for p in report["poses"]] == ["P1", "P2", "P3", "P4", "P5"]
    assert all(p["n"] == 10 for p in report["poses"]) and report["distances"][0]["poses"] == ["P2", "P4"]
    ver = json.loads((tmp_path / "r.json").read_text())["verification"]["after"]
    # Measured with the twin's sensor noise (uniform 0.1 mm): the barycentre of 10 cycles carries a tenth of it.
    assert report["summary"]["AP_p_max_m"] < 1.5 * ver["position_rms_m"]
    assert len((tmp_path / "rep.csv").read_text().splitlines()) == 1 + 5 * 10
    assert main(["iso9283", cell, "--plan", str(tmp_path / "grid.csv"), "--extended", "100"]) == 0
    assert len((tmp_path / "grid.csv").read_text().splitlines()) == 1 + 125
    with pytest.raises(SystemExit):  # argparse refuses a single cycle
        main(["iso9283", cell, "--measurements", str(tmp_path / "rep.csv"), "--cycles", "1"])
    assert main(["iso9283", cell, "--measurements", str(tmp_path / "rep.csv")]) == 2  # no --out
