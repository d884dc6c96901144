"""Accuracy compensation (book chapter 11) and ISO 9283 accuracy tests.

- `manipulator_jacobian`: the world-frame Jacobian of any model (eqs. 11.4.10-11.4.13).
- `newton_step`, `dls_step`, `lqr_step` and the weights `pose_weights`, `joint_damping` (section 11.IV).
- `solve_joints`: those steps iterated to the exact inverse kinematics, with limits, damping and a status
  per target.
- `redefined_pose`: model-based pose redefinition (section 11.III).
- `compensate`: targets to joint commands and redefined targets (DESIGN.md 4a); `setup_from_result`
  builds its setup from a cell and its identification, `read_targets` / `write_compensation_csv` the files.
- `inverse_verification`: on a simulated cell's twin, where the true robot lands before and after (ch. 13 Q7).
"""

from calib.compensate._compensate import DEFAULT_METHOD as DEFAULT_METHOD
from calib.compensate._compensate import METHODS as METHODS
from calib.compensate._compensate import Compensation as Compensation
from calib.compensate._compensate import CompensationSetup as CompensationSetup
from calib.compensate._compensate import Controller as Controller
from calib.compensate._compensate import Targets as Targets
from calib.compensate._compensate import compensate as compensate
from calib.compensate._compensate import controller_for as controller_for
from calib.compensate._compensate import inverse_kinematics as inverse_kinematics
from calib.compensate._compensate import uncompensated_joints as uncompensated_joints
from calib.compensate._files import compensation_json as compensation_json
from calib.compensate._files import load_result as load_result
from calib.compensate._files import read_targets as read_targets
from calib.compensate._files import result_path_of as result_path_of
from calib.compensate._files import setup_from_result as setup_from_result
from calib.compensate._files import write_compensation_csv as write_compensation_csv
from calib.compensate._gradient import dls_step as dls_step
from calib.compensate._gradient import flop_counts as flop_counts
from calib.compensate._gradient import joint_damping as joint_damping
from calib.compensate._gradient import lqr_step as lqr_step
from calib.compensate._gradient import newton_step as newton_step
from calib.compensate._gradient import pose_weights as pose_weights
from calib.compensate._gradient import smallest_singular_value as smallest_singular_value
from calib.compensate._jacobian import manipulator_jacobian as manipulator_jacobian
from calib.compensate._redefine import redefined_pose as redefined_pose
from calib.compensate._solve import STATUS_TEXT as STATUS_TEXT
from calib.compensate._solve import STATUSES as STATUSES
from calib.compensate._solve import JointSolution as JointSolution
from calib.compensate._solve import SolverOptions as SolverOptions
from calib.compensate._solve import solve_joints as solve_joints
from calib.compensate._verify import inverse_verification as inverse_verification
from calib.compensate._verify import landing_errors as landing_errors
