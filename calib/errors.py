"""Domain errors and warnings of the calibration library.

Every error a user can cause derives from :class:`CalibrationError`; its message says what is wrong and
what to do about it, so the CLI and the workbench can show it as it is, without a traceback.
"""

from __future__ import annotations


class CalibrationError(Exception):
    """Base class of every error a user can cause: bad input, degenerate data, an unusable model."""


class ModelError(CalibrationError, ValueError):
    """A kinematic model is malformed or cannot represent the requested geometry."""


class ConversionError(ModelError):
    """A model conversion is impossible for this geometry (for example CPC with b_z = -1)."""


class CellError(CalibrationError, ValueError):
    """A cell directory is missing files or holds invalid data.

    Attributes:
        file: the offending file, relative to the cell when possible.
        row: 1-based data row in a CSV file (the header is row 0), or None.
        column: the offending column name, or None.
    """

    def __init__(self, message: str, *, file: str | None = None, row: int | None = None,
                 column: str | None = None) -> None:
        where = []
        if file is not None:
            where.append(file)
        if row is not None:
            where.append(f"row {row}")
        if column is not None:
            where.append(f"column {column!r}")
        prefix = ", ".join(where)
        super().__init__(f"{prefix}: {message}" if prefix else message)
        self.file = file
        self.row = row
        self.column = column


class SingularityWarning(UserWarning):
    """A model parameterisation is at or near one of its singularities (book section 3.13)."""
