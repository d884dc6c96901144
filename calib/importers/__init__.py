"""Importers: measurements kept in other tools' formats, read into robocal cells (robocal-cell/1).

One module per source format: :mod:`calib.importers.figaroh` (FIGAROH calibration CSV). Camera files
(OpenCV, ROS) and robot-controller formats are to join it here.
"""

from calib.importers.figaroh import import_figaroh as import_figaroh
