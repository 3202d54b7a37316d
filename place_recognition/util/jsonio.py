"""Strict JSON out of everything the package writes (model manifests, results, `classify --json`).

`json.dumps` writes NaN and infinities as `NaN` / `Infinity`, which are not JSON: JSON.parse,
jq and most parsers outside Python reject them. `jsonable` turns them into `null` (and NumPy
scalars and arrays into plain Python), and `dumps` then refuses anything non-strict
(`allow_nan=False`).
"""
from __future__ import annotations

import json
import math
from collections.abc import Mapping

import numpy as np


def jsonable(obj):
    """Plain Python containers and numbers; NaN and +-inf become None; other objects their str()."""
    if isinstance(obj, Mapping):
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
    if obj is None or isinstance(obj, str):
        return obj
    return str(obj)


def dumps(obj, **kwargs) -> str:
    """Strict JSON text of `obj` (see `jsonable`)."""
    return json.dumps(jsonable(obj), allow_nan=False, **kwargs)
