"""Every convention on the industrial URDFs against the noise floor (issue 9), over several seeds.

For each robot of tests/test_industrial_urdfs.py and seeds 1-6: the held-out position RMS of the
identified robot divided by the floor (the true robot's RMS on the same noisy verification rows),
per convention. CPC, MCPC, Hayati and the URDF model must stay within 1.15x; D-H is printed for
comparison (far above the floor on robots with parallel consecutive axes, which D-H cannot follow).
"""

from __future__ import annotations

import sys
import warnings

import numpy as np

from calib.identify import calibrate_cell
from tests.test_industrial_urdfs import ROBOTS, _simulated_cell

CONVENTIONS = ("cpc", "mcpc", "hayati", "urdf", "dh")
BOUND = 1.15


def run() -> bool:
    import pytest

    ok = True
    for label, *_ in ROBOTS:
        ratios: dict[str, list[float]] = {c: [] for c in CONVENTIONS}
        try:
            for seed in range(1, 7):
                cell, floor = _simulated_cell(label, seed=seed)
                for convention in CONVENTIONS:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        run_ = calibrate_cell(cell, convention=convention, cross_validation="never")
                    ratios[convention].append(run_.verification_after.summary()["position_rms_m"] / floor)
        except pytest.skip.Exception as exc:
            print(f"{label:17s} skipped: {exc}")
            continue
        worst = max(max(ratios[c]) for c in CONVENTIONS if c != "dh")
        ok &= worst <= BOUND
        print(f"{label:17s} " + "  ".join(f"{c} {np.mean(r):.3f} (max {max(r):.3f})" for c, r in ratios.items()))
    print(f"held-out RMS / noise floor, mean (max) over seeds 1-6; bound {BOUND} for all but dh: "
          f"{'ok' if ok else 'EXCEEDED'}")
    return ok


if __name__ == "__main__":
    sys.exit(0 if run() else 1)
