"""Camera models, calibration (Zhang start + bundle), camera.json, uncertainty and stereo (book chapter 2)."""
