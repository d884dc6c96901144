"""Display formatting of a report: SI values in, mm and degrees out (DESIGN.md section 3).

Each formatter takes an SI number (or None, shown as an en dash) and returns text; the templates use
them as jinja2 filters (`{{ rms_m | mm }}`).
"""

from __future__ import annotations

import math
from typing import Any

from calib.io import number_or_none  # noqa: F401 (re-exported: the report reads JSON numbers as calib does)

MISSING = "\u2013"  # en dash: a value that does not exist (no verification rows, position-only cell)


def fixed(value: Any, decimals: int = 3, sci: bool = True) -> str:
    """`value` with `decimals` decimals; with `sci`, tiny non-zero values in scientific notation instead
    of 0.000 (a noise-free result's errors are real numbers, not zero)."""
    x = number_or_none(value)
    if x is None:
        return MISSING
    if sci and x != 0.0 and abs(x) < 0.5 * 10.0**-decimals:
        return f"{x:.2e}"
    return f"{x:.{decimals}f}"


def mm(value_m: Any, decimals: int = 3, sci: bool = True) -> str:
    """A length in metres, shown in millimetres."""
    x = number_or_none(value_m)
    return MISSING if x is None else fixed(x * 1e3, decimals, sci)


def deg(value_rad: Any, decimals: int = 4, sci: bool = True) -> str:
    """An angle in radians, shown in degrees."""
    x = number_or_none(value_rad)
    return MISSING if x is None else fixed(math.degrees(x), decimals, sci)


def sig(value: Any, digits: int = 4) -> str:
    """A dimensionless number with `digits` significant digits (condition numbers, O1, costs)."""
    x = number_or_none(value)
    return MISSING if x is None else f"{x:.{digits}g}"


def percent(fraction: Any, decimals: int = 1) -> str:
    x = number_or_none(fraction)
    return MISSING if x is None else f"{100.0 * x:.{decimals}f} %"


#: SI unit of a parameter or error -> (display unit, factor, decimals).
DISPLAY_UNITS: dict[str, tuple[str, float, int]] = {
    "m": ("mm", 1e3, 4),
    "rad": ("deg", math.degrees(1.0), 5),
    "1": ("", 1.0, 6),
}


def display_unit(unit: str) -> str:
    """The unit a value of SI unit `unit` is shown in."""
    return DISPLAY_UNITS.get(unit, (unit, 1.0, 6))[0]


def in_unit(value: Any, unit: str, decimals: int | None = None, sci: bool = False) -> str:
    """A value of SI unit `unit` ("m", "rad" or "1") in its display unit, with the unit's default
    decimals unless given; without `sci`, rounding noise such as 6e-17 shows as 0.000000."""
    x = number_or_none(value)
    if x is None:
        return MISSING
    _, factor, default = DISPLAY_UNITS.get(unit, (unit, 1.0, 6))
    return fixed(x * factor, default if decimals is None else decimals, sci)


FILTERS = {"mm": mm, "deg": deg, "sig": sig, "fixed": fixed, "percent": percent, "in_unit": in_unit,
           "display_unit": display_unit}


def get_key(d: Any, *keys: str, default: Any = None) -> Any:
    """d[k1][k2]..., or `default` where a key is missing or a level is not an object (results are JSON from
    files, of any version)."""
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return default
        d = d[k]
    return d
