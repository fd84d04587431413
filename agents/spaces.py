"""Gymnasium spaces as JSON (for ``config.json`` of a saved policy) and back, without pickle."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces


def space_to_json(space: spaces.Space) -> dict[str, Any]:
    if isinstance(space, spaces.MultiDiscrete):
        return {"type": "MultiDiscrete", "nvec": [int(n) for n in space.nvec]}
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n)}
    if isinstance(space, spaces.Box):
        return {"type": "Box", "shape": list(space.shape), "low": space.low.tolist(),
                "high": space.high.tolist()}
    raise ValueError(f"unsupported space {space!r}: Box, Discrete or MultiDiscrete only")


def space_from_json(data: dict[str, Any]) -> spaces.Space:
    kind = data.get("type")
    if kind == "MultiDiscrete":
        return spaces.MultiDiscrete(np.asarray(data["nvec"], dtype=np.int64))
    if kind == "Discrete":
        return spaces.Discrete(int(data["n"]))
    if kind == "Box":
        low = np.asarray(data["low"], dtype=np.float32).reshape(data["shape"])
        high = np.asarray(data["high"], dtype=np.float32).reshape(data["shape"])
        return spaces.Box(low, high, dtype=np.float32)
    raise ValueError(f"unsupported space type {kind!r}")


def is_discrete(space: spaces.Space) -> bool:
    return isinstance(space, (spaces.Discrete, spaces.MultiDiscrete))


def action_dims(space: spaces.Space) -> list[int]:
    """Categories per action component (discrete spaces)."""
    if isinstance(space, spaces.Discrete):
        return [int(space.n)]
    return [int(n) for n in space.nvec]


def actions_agree(predicted: np.ndarray, expert: np.ndarray, space: spaces.Space,
                  tolerance: float = 0.1) -> np.ndarray:
    """Per row: does the action match the expert's? Discrete: every component equal. Box: every
    component within ``tolerance`` x the component's range (0.1 = a tenth of full scale)."""
    p = np.asarray(predicted).reshape(len(predicted), -1)
    e = np.asarray(expert).reshape(len(expert), -1)
    if is_discrete(space):
        return (p.astype(np.int64) == e.astype(np.int64)).all(axis=1)
    scale = (space.high - space.low).reshape(1, -1)
    return (np.abs(p - e) <= tolerance * scale).all(axis=1)
