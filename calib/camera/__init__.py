"""Cameras: models, calibration (Zhuang & Roth chapter 2), boards, detection and rendering."""
