"""Calibration cells on disk: load, validate and save the robocal-cell/1 format (DESIGN.md section 4).

A cell is a directory:

    cell.json           what is calibrated and how it is measured
    robot.urdf          nominal robot (or model.json: a kinematic table)
    measurements.csv    one row per robot configuration
    camera.json         optional: intrinsics
    images/             optional: raw images referenced from measurements.csv
    truth.json          optional: the true parameters (simulated cells only)

Everything in a :class:`Cell` is SI (metres, radians; a prismatic joint reading is a length); the
units declared in cell.json apply only to measurements.csv, which is converted on load and converted
back on save, so a mm/deg cell stays mm/deg. Quaternions are (w, x, y, z).

Every problem with a cell raises :class:`calib.errors.CellError` naming the file, the 1-based data row
(the header is row 0) and the column, and saying what to do. Every file is written atomically, so an
interrupted save never leaves a half-written cell behind.

Modules: :mod:`calib.cell._format` (file names, kinds, columns, units), :mod:`calib.cell._files`
(reading files and the robot), :mod:`calib.cell._cell` (the :class:`Cell` object), :mod:`calib.cell._read`
(loading and validating a cell directory) and :mod:`calib.cell._write` (saving one).
"""

from calib.cell._cell import Cell as Cell
from calib.cell._cell import joints_outside_limits as joints_outside_limits
from calib.cell._cell import new_cell as new_cell
from calib.cell._format import ANGLE_UNITS as ANGLE_UNITS
from calib.cell._format import CAMERA_JSON as CAMERA_JSON
from calib.cell._format import CELL_FORMAT as CELL_FORMAT
from calib.cell._format import CELL_JSON as CELL_JSON
from calib.cell._format import IMAGE_COLUMNS as IMAGE_COLUMNS
from calib.cell._format import KINDS as KINDS
from calib.cell._format import LENGTH_UNITS as LENGTH_UNITS
from calib.cell._format import MAX_ANGLE_RAD as MAX_ANGLE_RAD
from calib.cell._format import MAX_LENGTH_M as MAX_LENGTH_M
from calib.cell._format import MAX_WEIGHT as MAX_WEIGHT
from calib.cell._format import MEASUREMENT_COLUMNS as MEASUREMENT_COLUMNS
from calib.cell._format import MEASUREMENTS_CSV as MEASUREMENTS_CSV
from calib.cell._format import POSITION_COLUMNS as POSITION_COLUMNS
from calib.cell._format import QUATERNION_COLUMNS as QUATERNION_COLUMNS
from calib.cell._format import QUATERNION_NORM_TOL as QUATERNION_NORM_TOL
from calib.cell._format import QUATERNION_RENORMALISE_TOL as QUATERNION_RENORMALISE_TOL
from calib.cell._format import RESULT_FILE as RESULT_FILE
from calib.cell._format import SELECTION_FILE as SELECTION_FILE
from calib.cell._format import SPLITS as SPLITS
from calib.cell._format import TRUTH_JSON as TRUTH_JSON
from calib.cell._format import AngleUnit as AngleUnit
from calib.cell._format import Kind as Kind
from calib.cell._format import LengthUnit as LengthUnit
from calib.cell._format import Split as Split
from calib.cell._format import check_accuracy_target as check_accuracy_target
from calib.cell._format import check_noise as check_noise
from calib.cell._format import measurement_columns as measurement_columns
from calib.cell._format import tool_points_from_config as tool_points_from_config
from calib.cell._read import Measurements as Measurements
from calib.cell._read import load_cell as load_cell
from calib.cell._read import read_measurements_csv as read_measurements_csv
from calib.cell._write import measurements_csv_text as measurements_csv_text
from calib.cell._write import save_cell as save_cell
