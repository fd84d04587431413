"""What the methods need to know about action spaces: discrete or not, categories, agreement.

(Spaces as JSON, for datasets and policies: ``data.space_schema``.)
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces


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
