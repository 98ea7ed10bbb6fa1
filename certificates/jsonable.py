"""Plain JSON values from numpy arrays, numpy scalars and exact rationals (one conversion for every result file)."""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Any

import numpy as np


def jsonable(v: Any, keep_nonfinite: bool = False) -> Any:
    """Plain JSON-ready value: lists, floats (non-finite -> None unless ``keep_nonfinite``), str, bool.

    ``keep_nonfinite`` keeps ``inf`` and ``nan`` as floats (for data saved with
    ``allow_nan`` and read back losslessly, e.g. a saved proof).
    """
    if isinstance(v, dict):
        return {str(k): jsonable(x, keep_nonfinite) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [jsonable(x, keep_nonfinite) for x in v]
    if isinstance(v, np.ndarray):
        return jsonable(v.tolist(), keep_nonfinite)
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating, Fraction)):
        f = float(v)
        return f if (keep_nonfinite or math.isfinite(f)) else None
    if v is None or isinstance(v, str):
        return v
    return str(v)
