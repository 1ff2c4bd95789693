"""Strict JSON for everything hevoc prints or writes: no bare ``NaN`` or ``Infinity``.

A number that is not finite becomes ``null``, and the object that holds it gets a
``null_reasons`` entry saying what it was (``{"error": "NaN (not a number)"}``), so a reader can
tell a missing figure from a failed one. numpy scalars and arrays become plain numbers and lists.

Examples
--------
>>> import math
>>> strict({"fuel_g": 845.4, "error": math.nan, "checks": [{"x": math.inf}]})
{'fuel_g': 845.4, 'error': None, 'checks': [{'x': None, 'null_reasons': {'x': 'infinite (+inf)'}}], 'null_reasons': {'error': 'NaN (not a number)'}}
>>> dumps([1.0, float("-inf")])
'[1.0, null]'
"""

from __future__ import annotations

import json
import math
import numbers

import numpy as np

__all__ = ["strict", "dumps", "REASONS_KEY"]

#: the key of an object's reasons for its nulls
REASONS_KEY = "null_reasons"


def _reason(x: float) -> str:
    if math.isnan(x):
        return "NaN (not a number)"
    return "infinite (+inf)" if x > 0 else "infinite (-inf)"


def _value(v, reasons: dict, key: str):
    """``v`` as a JSON value; a non-finite number becomes None and its reason goes to ``reasons``
    under ``key``."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (numbers.Integral, np.integer)):
        return int(v)
    if isinstance(v, (numbers.Real, np.floating)):
        x = float(v)
        if math.isfinite(x):
            return x
        reasons[key] = _reason(x)
        return None
    if isinstance(v, dict):
        return strict(v)
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, (list, tuple)):
        return [_value(x, reasons, f"{key}[{i}]") for i, x in enumerate(v)]
    return v


def strict(obj):
    """``obj`` (dicts, lists, numbers, strings; numpy types) as strict JSON-ready values: each
    non-finite number None, with its reason in the enclosing object's ``null_reasons``."""
    if isinstance(obj, dict):
        reasons: dict = dict(obj.get(REASONS_KEY) or {}) if isinstance(obj.get(REASONS_KEY), dict) else {}
        out = {str(k): _value(v, reasons, str(k)) for k, v in obj.items() if k != REASONS_KEY}
        if reasons:
            out[REASONS_KEY] = reasons
        return out
    reasons = {}
    value = _value(obj, reasons, "")
    return value


def dumps(obj, **kwargs) -> str:
    """``json.dumps`` of :func:`strict` ``(obj)`` with ``allow_nan=False`` (what cannot be written
    strictly raises instead of printing ``NaN``)."""
    return json.dumps(strict(obj), allow_nan=False, **kwargs)
