"""Cameras: models, calibration (book chapter 2), boards, detection and pose measurement (chapter 4)."""
