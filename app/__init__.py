"""The robocal workbench: viser scene and GUI, FastAPI routes, session state."""
