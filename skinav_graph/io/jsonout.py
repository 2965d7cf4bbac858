"""JSON text of the outputs (metrics.json, summary.json, course.json, ...): numpy scalars and arrays, settings
dataclasses (as their run.yaml mapping) and anything else as its string; NaN written as NaN."""
from __future__ import annotations

import dataclasses
import json

import numpy as np

from ..core.settings import to_mapping


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if dataclasses.is_dataclass(o):
        return to_mapping(o)
    return str(o)


def dumps_json(data) -> str:
    return json.dumps(data, indent=2, default=_json_default, allow_nan=True) + "\n"
