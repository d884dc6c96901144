"""Camera models, calibration (Zhang start + bundle), camera.json, uncertainty and stereo (book chapter 2).

Conventions (issue 11, DESIGN.md 3 and 4a): pixels (u, v) right/down from the centre of the top-left pixel;
camera frame z forward, x right, y down (OpenCV's); a view's pose is T_camera_board (4x4, metres); K and dist
as OpenCV's. The book's Tsai model is the "book" camera model (radial k in 1/px^2, its own direction).
"""

from calib.camera._board import Board as Board
from calib.camera._board import BoardError as BoardError
from calib.camera._board import read_board as read_board
from calib.camera._board import write_board as write_board
from calib.camera._bundle import METHODS as METHODS
from calib.camera._bundle import CameraCalibration as CameraCalibration
from calib.camera._bundle import calibrate as calibrate
from calib.camera._detect import Detection as Detection
from calib.camera._detect import DetectionError as DetectionError
from calib.camera._detect import calibration_views as calibration_views
from calib.camera._detect import detect as detect
from calib.camera._detect import detect_folder as detect_folder
from calib.camera._io import CAMERA_FORMAT as CAMERA_FORMAT
from calib.camera._io import CameraFile as CameraFile
from calib.camera._io import camera_file_from_json as camera_file_from_json
from calib.camera._io import camera_json as camera_json
from calib.camera._io import read_camera_json as read_camera_json
from calib.camera._io import write_camera_json as write_camera_json
from calib.camera._measure import MeasuredCell as MeasuredCell
from calib.camera._measure import MeasurementError as MeasurementError
from calib.camera._measure import RowMeasurement as RowMeasurement
from calib.camera._measure import image_cell_setup as image_cell_setup
from calib.camera._measure import measure_image_cell as measure_image_cell
from calib.camera._measure import write_measured_cell as write_measured_cell
from calib.camera._model import MODELS as MODELS
from calib.camera._model import Camera as Camera
from calib.camera._model import CameraError as CameraError
from calib.camera._model import ConvertedCamera as ConvertedCamera
from calib.camera._model import DegenerateViewsError as DegenerateViewsError
from calib.camera._model import convert as convert
from calib.camera._model import pixel_grid as pixel_grid
from calib.camera._pipeline import BookView as BookView
from calib.camera._pipeline import CameraRun as CameraRun
from calib.camera._pipeline import calibrate_detections as calibrate_detections
from calib.camera._pipeline import calibrate_images as calibrate_images
from calib.camera._pose import PoseEstimate as PoseEstimate
from calib.camera._pose import PoseEstimationError as PoseEstimationError
from calib.camera._pose import board_pose as board_pose
from calib.camera._pose import stereo_board_pose as stereo_board_pose
from calib.camera._print import write_board_files as write_board_files
from calib.camera._render import render as render
from calib.camera._report import camera_report_html as camera_report_html
from calib.camera._stereo import StereoCalibration as StereoCalibration
from calib.camera._stereo import stereo_calibrate as stereo_calibrate
from calib.camera._tsai import BookCalibration as BookCalibration
from calib.camera._tsai import calibrate_tsai as calibrate_tsai
from calib.camera._uncertainty import CrossValidation as CrossValidation
from calib.camera._uncertainty import Outlier as Outlier
from calib.camera._uncertainty import OutlierReport as OutlierReport
from calib.camera._uncertainty import ProjectionMap as ProjectionMap
from calib.camera._uncertainty import covered as covered
from calib.camera._uncertainty import cross_validate as cross_validate
from calib.camera._uncertainty import find_outliers as find_outliers
from calib.camera._uncertainty import heldout_rms_px as heldout_rms_px
from calib.camera._uncertainty import projection_difference as projection_difference
from calib.camera._uncertainty import projection_std_map as projection_std_map
from calib.camera._uncertainty import projection_uncertainty as projection_uncertainty
