"""Gymnasium spaces as JSON and back, without pickle: the ``action`` of a dataset's
``metadata.json`` and the spaces of a policy's ``config.json`` (docs/architecture.md#file-formats).

A Box bound that is infinite is written ``null`` (JSON has no infinity). ``SPACE`` is the schema a
space read from a file must meet: sizes are capped, so a hostile file cannot ask for a
10^12-category action or a 10^9-wide observation.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium import spaces

from roadmimic.core.userinput import Field, InputError, Problem

MAX_CATEGORIES = 10_000  # per discrete component
MAX_ELEMENTS = 100_000  # elements of a Box

_BOUND = Field((int, float), "a bound (null: unbounded)")
SPACE: dict[str, Field] = {
    "type": Field(str, "space type", required=True, choices=("MultiDiscrete", "Discrete", "Box")),
    "nvec": Field(list, "categories per component", items=Field(int, min=1, max=MAX_CATEGORIES),
                  min_items=1, max_items=16),
    "n": Field(int, "categories", min=1, max=MAX_CATEGORIES),
    "shape": Field(list, "shape", items=Field(int, min=1, max=MAX_ELEMENTS), min_items=1,
                   max_items=4),
    "low": Field(list, "lower bounds", items=_BOUND, max_items=MAX_ELEMENTS),
    "high": Field(list, "upper bounds", items=_BOUND, max_items=MAX_ELEMENTS),
}


def space_to_json(space: spaces.Space) -> dict[str, Any]:
    if isinstance(space, spaces.MultiDiscrete):
        return {"type": "MultiDiscrete", "nvec": [int(n) for n in space.nvec]}
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n)}
    if isinstance(space, spaces.Box):
        def bounds(values: np.ndarray) -> list[float | None]:
            return [float(v) if math.isfinite(v) else None for v in values.ravel().tolist()]

        return {"type": "Box", "shape": list(space.shape), "low": bounds(space.low),
                "high": bounds(space.high)}
    raise ValueError(f"unsupported space {space!r}: Box, Discrete or MultiDiscrete only")


def space_from_json(data: dict[str, Any], field: str = "") -> spaces.Space:
    """The space ``data`` describes (already checked against ``SPACE``); ``InputError`` naming
    ``field`` when its parts do not fit together."""
    kind = data.get("type")
    if kind == "MultiDiscrete" and "nvec" in data:
        return spaces.MultiDiscrete(np.asarray(data["nvec"], dtype=np.int64))
    if kind == "Discrete" and "n" in data:
        return spaces.Discrete(int(data["n"]))
    if kind == "Box" and all(k in data for k in ("shape", "low", "high")):
        size = math.prod(data["shape"])
        if size > MAX_ELEMENTS or len(data["low"]) != size or len(data["high"]) != size:
            raise InputError(Problem(f"a Box of shape {data['shape']} needs {size} low and high "
                                     f"bounds (at most {MAX_ELEMENTS})", field))
        low = np.asarray([-np.inf if v is None else v for v in data["low"]], np.float32)
        high = np.asarray([np.inf if v is None else v for v in data["high"]], np.float32)
        if not np.all(low <= high):
            raise InputError(Problem("low bounds must not exceed high bounds", field))
        return spaces.Box(low.reshape(data["shape"]), high.reshape(data["shape"]),
                          dtype=np.float32)
    raise InputError(Problem(f"a {kind} space needs "
                             + {"MultiDiscrete": "nvec", "Discrete": "n"}.get(kind,
                                                                              "shape, low, high"),
                             field))
