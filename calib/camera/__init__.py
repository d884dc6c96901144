"""Camera models, calibration (Zhuang & Roth 1996, chapter 2), boards and detection."""
