"""NumPy results as plain JSON values, the same for the CLI's ``--json`` and the HTTP answers.

Floats are written with :data:`SIGNIFICANT_DIGITS` (13) significant digits: ``0.1``, not the
``0.09999999999999987`` that floating-point arithmetic leaves. Thirteen digits change a value by
at most 5e-13 relative (far below any model's accuracy, and within the 1e-12 to which the tests
compare JSON with the models) while dropping the noise of the last ~1000 units in the last
place. NaN and infinities never reach the JSON: they become ``null``. Display tables use 4
decimals (``service.commands._common.format_table``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["SIGNIFICANT_DIGITS", "jsonable", "number"]

#: Significant digits of the floats in JSON answers (see the module docstring).
SIGNIFICANT_DIGITS = 13


def _rounded(x: float) -> float:
    return float(f"{x:.{SIGNIFICANT_DIGITS}g}")


def number(x: float) -> float | int:
    """A JSON-friendly number: integral angles print as 30, not 30.0 (after rounding to
    :data:`SIGNIFICANT_DIGITS`, so 30.000000000000004 is 30 too). ``x`` must be finite."""
    x = _rounded(float(x))
    return int(x) if x.is_integer() and abs(x) < 2**53 else x


def jsonable(obj: Any) -> Any:
    """Convert NumPy arrays/scalars (recursively) to lists and Python numbers: floats rounded
    to :data:`SIGNIFICANT_DIGITS` significant digits, NaN and infinities -> None."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return _rounded(f) if math.isfinite(f) else None
    return obj
