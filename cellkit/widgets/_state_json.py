"""The state a JS component draws, as one compact JSON string.

Panel and Bokeh send a string as one value, where they walk and encode a nested list element by element;
JSON has no NaN or infinity (``JSON.parse`` throws on Python's ``NaN``), so they travel as null.
"""

from __future__ import annotations

import json
import math

import numpy as np


def state_json(value) -> str:
    """``value`` (dicts, lists, tuples, numbers, strings, numpy scalars) as compact JSON, non-finite as null."""
    return json.dumps(_finite(value), separators=(",", ":"), allow_nan=False)


def _finite(value):
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    return value
