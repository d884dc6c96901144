"""The planner and the measure step agree on the joint-limit margin (issue 10).

Step 3 leaves out configurations closer than the margin to a joint limit and step 4 flags rows closer than
the same margin, in each joint's own unit: degrees for a revolute joint, mm for a prismatic one. A row the
planner keeps is never flagged "near its limit"; a row it drops is.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from app.analysis import LIMIT_MARGIN, limit_margins, pool_rows, quality_flags
from app.state import default_settings
from calib.cell import Cell
from calib.sim import noise_preset, simulate, write_simulated_cell


def _cell(robot: str, tmp_path: Path) -> Cell:
    sim = simulate(robot, n_calibration=0, n_verification=0, n_candidates=400, noise=noise_preset("II"),
                   rng=np.random.default_rng(3))
    return write_simulated_cell(sim, tmp_path / robot)


def test_the_default_margin_is_the_one_the_flags_use() -> None:
    assert default_settings()["plan"]["margin_deg"] == LIMIT_MARGIN


@pytest.mark.parametrize("robot", ["puma560", "scara"])
def test_a_pose_the_planner_keeps_is_never_flagged_near_a_limit(robot: str, tmp_path: Path) -> None:
    cell = _cell(robot, tmp_path)
    lim = cell.joint_limits
    # push some candidates to just inside and just outside the margin of each joint
    q = np.array(cell.q)
    margins = limit_margins(cell, LIMIT_MARGIN)
    for j in range(q.shape[1]):
        q[2 * j, j] = lim[j, 0] + 0.5 * margins[j]
        q[2 * j + 1, j] = lim[j, 1] - 1.5 * margins[j]
    cell = cell.replace(q=q)
    kept = set(pool_rows(cell, "candidate", LIMIT_MARGIN).tolist())
    flags = quality_flags(cell, list(cell.ids))
    for r, rid in enumerate(cell.ids):
        near = any("near its limit" in f for f in flags[rid])
        assert near == (r not in kept), (rid, flags[rid])
    assert len(kept) < len(cell)


def test_a_prismatic_margin_is_in_millimetres(tmp_path: Path) -> None:
    cell = _cell("scara", tmp_path)
    kinds = cell.resolved_joint_kinds()
    assert "prismatic" in kinds
    margins = limit_margins(cell, 2.0)
    for kind, m in zip(kinds, margins, strict=True):
        assert m == pytest.approx(2e-3 if kind == "prismatic" else np.deg2rad(2.0))
    # 10 mm from the prismatic joint's limit is not "near" it with a 2 mm margin (it was with 2 "degrees" read
    # as 0.035 m)
    j = kinds.index("prismatic")
    q = np.array(cell.q)
    q[0, j] = cell.joint_limits[j, 0] + 0.010
    cell = cell.replace(q=q)
    assert not any("near its limit" in f for f in quality_flags(cell, [cell.ids[0]])[cell.ids[0]])
