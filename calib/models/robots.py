"""The robot library: the book's robots with their printed tables, and a few arms of our own.

All tables are converted to SI (metres, radians) from the book's units. Sources and the choices made
where the book is inconsistent:

- PUMA 560, CPC: Table 6.6.1 (nominal) and 6.6.2 ("actual", b rows renormalised: they are unit only to
  about 4e-8). Tables 13.3.1 (nominal with a ruler-measured base) and 13.3.2 (identified from 10
  poses): the printed l_0z is -320.146 mm in 13.3.1 and +320.146 mm in 13.3.2 although l_0z is not
  identified (errata ch. 13 no. 9); both use -320.146 here, the nominal table's value.
- PUMA 560, D-H: Table 10.4.1; the BASE is the identity and the FLANGE row (d = 56.25 mm) is the TOOL.
- PUMA 560, MCPC: Table 13.3.3 (the simulation study of section 13.3, lengths in mm, angles in degrees).
- Intelledex SCARA (joints R, R, P; the camera rides on link 3), MCPC: Table 13.4.1. The table says mm,
  but its lengths are centimetres: 30.48 and 45.72 are exactly 12 and 18 inches in cm, and read as mm
  the arm would reach 76 mm, too short to hold a hand camera over a board beside its base. The
  values here are the printed numbers times 0.01 m.
- Planar 2R and RRP arms in the spirit of chapter 12's examples (the book gives no dimensions).
- UR10: Universal Robots' published D-H table (d1 = 0.1273, a2 = -0.612, a3 = -0.5723, d4 = 0.163941,
  d5 = 0.1157, d6 = 0.0922 m), written as our own D-H model.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from calib.errors import ModelError
from calib.models._base import Joint, KinematicModel
from calib.models._cpc import CPCModel, MCPCModel
from calib.models._dh import DHModel

MM = 1e-3
DEG = np.pi / 180.0


def _puma_joints() -> tuple[Joint, ...]:
    # PUMA 560 joint ranges (deg), as commonly published for the arm.
    limits = [(-160, 160), (-225, 45), (-45, 225), (-110, 170), (-100, 100), (-266, 266)]
    return tuple(Joint(f"q{i + 1}", "revolute", lo * DEG, hi * DEG) for i, (lo, hi) in enumerate(limits))


def _cpc_table(rows: list[list[float]]) -> np.ndarray:
    """CPC rows (bx, by, bz, lx_mm, ly_mm, lz_mm, beta) to the flat SI vector (bx, by, bz, beta, l)."""
    out = []
    for bx, by, bz, lx, ly, lz, beta in rows:
        b = np.array([bx, by, bz]) / np.linalg.norm([bx, by, bz])
        out.append([*b, beta, lx * MM, ly * MM, lz * MM])
    return np.array(out).reshape(-1)


def puma560_cpc_nominal() -> CPCModel:
    """PUMA 560, nominal CPC parameters, book Table 6.6.1."""
    rows = [[0, 0, 1, 1000.0, 1000.0, 0, 0],
            [0, 1, 0, 0, -440.0, 0, 0],
            [0, 0, 1, 431.82, 0, 0, 0],
            [0, -1, 0, -20.31, 149.09, 0, 0],
            [0, 1, 0, 0, -433.05, 0, 0],
            [0, -1, 0, 0, 0, 0, 0],
            [0, 0, 1, 0, 0, 94.85, 0]]
    return CPCModel(joints=_puma_joints(), nominal=_cpc_table(rows))


def puma560_cpc_actual() -> CPCModel:
    """PUMA 560, the "actual" CPC parameters of book Table 6.6.2 (b renormalised)."""
    rows = [[-0.0137481, -0.0129580, 0.9998215, 996.79688, 998.35938, 0, 0],
            [-0.0004721, 0.9999568, 0.0092851, 4.76562, -408.51562, 0, 0],
            [0.0159926, -0.0188148, 0.9996951, 432.60124, -3.35938, 0, 0],
            [0.0007844, -0.9999713, -0.0075304, -18.74750, 148.69938, 0, 0],
            [-0.0156100, 0.9998355, -0.0092385, 8.59376, -442.73750, 0, 0],
            [0.0175819, -0.9998366, 0.0042010, -4.60938, -4.60938, 0, 0],
            [0.0102745, 0.0020549, 0.9999451, 0.15624, -4.21876, 96.10000, -0.02325]]
    return CPCModel(joints=_puma_joints(), nominal=_cpc_table(rows))


def puma560_cpc_stereo_nominal() -> CPCModel:
    """PUMA 560 with hand-mounted stereo cameras, nominal CPC parameters, book Table 13.3.1."""
    rows = [[0.02786, 0.99941, -0.01462, -123.973, -962.890, -320.146, 3.08064],
            [0, 1, 0, 0, 0, 149.090, 0],
            [0, 0, 1, 431.820, 0, 0, 0],
            [0, -1, 0, -20.310, 0, 433.050, 0],
            [0, 1, 0, 0, 0, 0, 0],
            [0, -1, 0, 0, 0, 0, 0],
            [-0.19356, 0.16082, 0.96782, -64.403, -93.906, 323.364, 3.06106]]
    return CPCModel(joints=_puma_joints(), nominal=_cpc_table(rows))


def puma560_cpc_stereo_identified() -> CPCModel:
    """PUMA 560, CPC parameters identified from 10 poses, book Table 13.3.2 (l_0z = -320.146 mm, see above)."""
    rows = [[0.00606, 0.99995, -0.00721, -102.155, -963.104, -320.146, 3.08064],
            [-0.11893, 0.99290, -0.00105, -7.226, 61.237, 149.090, 0],
            [-0.00100, 0.00023, 1.00000, 430.434, 37.921, 0, 0],
            [0.09892, -0.99509, -0.00417, -21.388, -1.752, 433.050, 0],
            [-0.12340, 0.99235, 0.00224, -0.337, 1.280, 0, 0],
            [0.04659, -0.99891, 0.00266, 0.545, -0.078, 0, 0],
            [-0.09844, 0.07576, 0.99226, 35.083, 43.213, 304.240, 2.94444]]
    return CPCModel(joints=_puma_joints(), nominal=_cpc_table(rows))


def puma560_dh() -> DHModel:
    """PUMA 560, nominal D-H parameters, book Table 10.4.1 (theta are the joint offsets at home)."""
    links = [(90.0, 0.0, -90.0, 0.0), (0.0, 149.09, 0.0, 431.8), (90.0, 0.0, 90.0, -20.32),
             (0.0, 433.07, -90.0, 0.0), (0.0, 0.0, 90.0, 0.0)]
    flat = [0.0] * 6  # BASE: the identity
    for theta, d, alpha, a in links:
        flat += [theta * DEG, d * MM, a * MM, alpha * DEG]
    flat += [0.0, 56.25 * MM, 0.0, 0.0, 0.0, 0.0]  # FLANGE row as the TOOL (eq. 3.3.5)
    return DHModel(joints=_puma_joints(), nominal=np.array(flat))


def puma560_mcpc() -> MCPCModel:
    """PUMA 560, nominal MCPC parameters, book Table 13.3.3 (the simulation study of section 13.3)."""
    rows = [(-100, 90, -1000, 180), (0, -90, -260, 0), (431.8, 0, 0, 0), (-20.3, 90, 149.09, 0),
            (0, -90, -433.07, 0), (0, 90, 0, 0)]
    flat = []
    for x, alpha, y, beta in rows:
        flat += [alpha * DEG, beta * DEG, 0.0, x * MM, y * MM, 0.0]
    flat += [0.0, 0.0, 0.0, 0.0, 0.0, 300 * MM]
    return MCPCModel(joints=_puma_joints(), nominal=np.array(flat))


def intelledex_scara() -> MCPCModel:
    """Intelledex SCARA, joints 1 to 3 (R, R, P), nominal MCPC parameters, book Table 13.4.1 in cm."""
    cm = 1e-2
    rows = [(np.pi, 0, 0, -29.5, 58.2, 17), (0, 0, 0, 30.48, 0, 0), (np.pi, 0, 0, 45.72, 0, 0),
            (0, 0, np.pi / 2, 0, 0, 0)]
    flat = [v for a, b, g, x, y, z in rows for v in (a, b, g, x * cm, y * cm, z * cm)]
    joints = (Joint("q1", "revolute", -150 * DEG, 150 * DEG), Joint("q2", "revolute", -145 * DEG, 145 * DEG),
              Joint("q3", "prismatic", -0.10, 0.10))
    return MCPCModel(joints=joints, nominal=np.array(flat))


def planar_2r() -> DHModel:
    """A planar 2R arm, links 0.4 m and 0.3 m, joints over the book's 45 to 135 degrees (chapter 12)."""
    joints = (Joint("q1", "revolute", 45 * DEG, 135 * DEG), Joint("q2", "revolute", 45 * DEG, 135 * DEG))
    flat = [0.0] * 6 + [0.0, 0.0, 0.4, 0.0] + [0.0, 0.0, 0.0, 0.0, 0.3, 0.0]
    return DHModel(joints=joints, nominal=np.array(flat))


def rrp_arm() -> DHModel:
    """An RRP (spherical) arm: waist, shoulder and a radial prismatic joint, as in chapter 12's layout."""
    joints = (Joint("q1", "revolute", -170 * DEG, 170 * DEG), Joint("q2", "revolute", -80 * DEG, 80 * DEG),
              Joint("q3", "prismatic", 0.2, 0.7))
    flat = [0.0] * 6 + [0.0, 0.45, 0.0, 90 * DEG] + [90 * DEG, 0.0, 0.0, 90 * DEG] + [0.0, 0.1, 0.0, 0.0, 0.0, 0.0]
    return DHModel(joints=joints, nominal=np.array(flat))


def ur10() -> DHModel:
    """UR10, Universal Robots' published D-H table, with the URDF's joint names and limits."""
    names = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
             "wrist_3_joint"]
    joints = tuple(Joint(n, "revolute", -2 * np.pi, 2 * np.pi) for n in names)
    d = [0.1273, 0.0, 0.0, 0.163941, 0.1157, 0.0922]
    a = [0.0, -0.612, -0.5723, 0.0, 0.0, 0.0]
    alpha = [np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0]
    flat = [0.0] * 6
    for i in range(5):
        flat += [0.0, d[i], a[i], alpha[i]]
    flat += [0.0, d[5], alpha[5], 0.0, a[5], 0.0]
    return DHModel(joints=joints, nominal=np.array(flat))


@dataclass(frozen=True)
class RobotEntry:
    """A robot of the library: its nominal model and what it is."""

    key: str
    title: str
    source: str
    nominal: Callable[[], KinematicModel]
    actual: Callable[[], KinematicModel] | None = None


ROBOTS: dict[str, RobotEntry] = {e.key: e for e in (
    RobotEntry("puma560", "PUMA 560 (CPC)", "Zhuang & Roth Tables 6.6.1 / 6.6.2", puma560_cpc_nominal,
               puma560_cpc_actual),
    RobotEntry("puma560-stereo", "PUMA 560 with stereo hand cameras (CPC)", "Tables 13.3.1 / 13.3.2",
               puma560_cpc_stereo_nominal, puma560_cpc_stereo_identified),
    RobotEntry("puma560-dh", "PUMA 560 (D-H)", "Table 10.4.1", puma560_dh),
    RobotEntry("puma560-mcpc", "PUMA 560 (MCPC)", "Table 13.3.3", puma560_mcpc),
    RobotEntry("scara", "Intelledex SCARA, joints 1-3 (MCPC)", "Table 13.4.1 (cm)", intelledex_scara),
    RobotEntry("planar2r", "Planar 2R arm", "chapter 12 example", planar_2r),
    RobotEntry("rrp", "RRP spherical arm", "chapter 12 layout", rrp_arm),
    RobotEntry("ur10", "Universal Robots UR10 (D-H)", "Universal Robots D-H table", ur10),
)}


def robot(key: str) -> RobotEntry:
    """The library entry `key`, or a ModelError listing the choices."""
    try:
        return ROBOTS[key]
    except KeyError:
        raise ModelError(f"unknown robot {key!r}; choose one of {', '.join(ROBOTS)}") from None
