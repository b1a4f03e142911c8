"""NumPy results as plain JSON values, the same for the CLI's ``--json`` and the HTTP answers."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["jsonable", "number"]


def number(x: float) -> float | int:
    """A JSON-friendly number: integral angles print as 30, not 30.0."""
    x = float(x)
    return int(x) if x.is_integer() and abs(x) < 2**53 else x


def jsonable(obj: Any) -> Any:
    """Convert NumPy arrays/scalars (recursively) to lists and Python numbers; NaN -> None."""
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
        return f if math.isfinite(f) else None
    return obj
