"""Hand/eye (book chapter 8, A X = X B), base and tool together (chapter 10, A X = Y B), base from points
(chapter 9), joint axes and the tool frame from the camera (chapter 4 section IV).

The two setups and their frame-named unknowns (eye-in-hand T_flange_camera and T_base_target, eye-to-hand
T_base_camera and T_flange_target) are described in `calib.handeye._data`; conventions: README "Conventions".
"""

from calib.handeye._axxb import book_linear as book_linear
from calib.handeye._axxb import book_nonlinear as book_nonlinear
from calib.handeye._axyb import RefinedSolution as RefinedSolution
from calib.handeye._axyb import book_linear_axyb as book_linear_axyb
from calib.handeye._axyb import refine_axyb as refine_axyb
from calib.handeye._base import BASE_METHODS as BASE_METHODS
from calib.handeye._base import BaseFit as BaseFit
from calib.handeye._base import base_from_points as base_from_points
from calib.handeye._cell import CellHandEye as CellHandEye
from calib.handeye._cell import LeftOutRow as LeftOutRow
from calib.handeye._cell import flange_poses as flange_poses
from calib.handeye._cell import hand_eye_data_from_cell as hand_eye_data_from_cell
from calib.handeye._cpa import JointAxis as JointAxis
from calib.handeye._cpa import axis_from_two_views as axis_from_two_views
from calib.handeye._cpa import circle_point_analysis as circle_point_analysis
from calib.handeye._cpa import tool_frame_from_axes as tool_frame_from_axes
from calib.handeye._data import SETUPS as SETUPS
from calib.handeye._data import HandEyeData as HandEyeData
from calib.handeye._data import HandEyeError as HandEyeError
from calib.handeye._data import ab_from_setup as ab_from_setup
from calib.handeye._data import pair_by_id as pair_by_id
from calib.handeye._data import read_pose_csv as read_pose_csv
from calib.handeye._data import write_pose_csv as write_pose_csv
from calib.handeye._degeneracy import DegeneracyCheck as DegeneracyCheck
from calib.handeye._degeneracy import DegenerateMotionError as DegenerateMotionError
from calib.handeye._degeneracy import check_directions as check_directions
from calib.handeye._degeneracy import check_poses as check_poses
from calib.handeye._motions import relative_motions as relative_motions
from calib.handeye._opencv import OpenCVFailure as OpenCVFailure
from calib.handeye._opencv import opencv_hand_eye as opencv_hand_eye
from calib.handeye._opencv import opencv_robot_world as opencv_robot_world
from calib.handeye._solve import DEFAULT_METHOD as DEFAULT_METHOD
from calib.handeye._solve import METHODS as METHODS
from calib.handeye._solve import HandEyeResult as HandEyeResult
from calib.handeye._solve import MethodAnswer as MethodAnswer
from calib.handeye._solve import Noise as Noise
from calib.handeye._solve import calibrate_hand_eye as calibrate_hand_eye
from calib.handeye._solve import more_poses as more_poses
from calib.handeye._solve import result_to_json as result_to_json
from calib.handeye._solve import solve_method as solve_method
from calib.handeye._solve import transform_distance as transform_distance
