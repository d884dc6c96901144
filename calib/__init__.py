"""robocal's numerical library: camera-aided robot calibration after Zhuang & Roth (1996).

Pure numerics (numpy, scipy, OpenCV); it never imports the workbench (`app`).
"""

__version__ = "0.1.0"
