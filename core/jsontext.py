"""JSON as the standard has it: no NaN, no Infinity.

Python's ``json`` writes a float that is not finite as the bare word ``NaN`` or ``Infinity``,
which JSON does not have: jq, JavaScript's ``JSON.parse`` and most other readers refuse the
whole file. Every JSON file the project writes (report.json, scan.json, calib.json,
placement.json, program.json, sweep.json, an experiment's NAME.json) goes through
:func:`dumps`, which writes such a value as ``null``: a figure that could not be computed
(the registration's RMS error when Pc stays in the robot's frame, say).
"""

from __future__ import annotations

import json
import math


def finite(data):
    """``data`` (dicts, lists and tuples of numbers, strings, booleans, None) with every float
    that is NaN or infinite replaced by None.

    >>> finite({"rmse_mm": float("nan"), "points": [1.5, float("inf")], "ok": True})
    {'rmse_mm': None, 'points': [1.5, None], 'ok': True}
    """
    if isinstance(data, float):
        return data if math.isfinite(data) else None
    if isinstance(data, dict):
        return {key: finite(value) for key, value in data.items()}
    if isinstance(data, (list, tuple)):
        return [finite(value) for value in data]
    return data


def dumps(data, indent: int | None = 2) -> str:
    """``data`` as standard JSON text (:func:`finite`: a value that is not finite is null).

    >>> dumps({"mean_mm": 0.1, "rmse_mm": float("nan")}, indent=None)
    '{"mean_mm": 0.1, "rmse_mm": null}'
    """
    return json.dumps(finite(data), indent=indent, allow_nan=False)
