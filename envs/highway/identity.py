"""The fast engine's identity check: the fast and the stock engine stepped side by side on the same
seeds and actions, everything compared bit for bit, the first difference reported
(``roadmimic perf identity``). It sits with the engine it checks; ``tests/test_fast_engine.py``
runs a short version of it.
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np

from roadmimic import envs

POLICIES = ("expert", "random")  # who chooses the actions both engines take


def _differ(a: Any, b: Any) -> bool:
    """Not bit-for-bit equal: numbers as doubles by their bytes (signed zeros, NaNs), arrays by
    dtype, shape and bytes, containers item by item."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.dtype != b.dtype or a.shape != b.shape or a.tobytes() != b.tobytes()
    if isinstance(a, float | np.floating) or isinstance(b, float | np.floating):
        return struct.pack("<d", a) != struct.pack("<d", b)
    if isinstance(a, dict) and isinstance(b, dict):
        return list(a) != list(b) or any(_differ(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return type(a) is not type(b) or len(a) != len(b) or any(
            _differ(x, y) for x, y in zip(a, b))
    return type(a) is not type(b) or a != b


def _vehicle_states(env: Any) -> dict[str, tuple]:
    """Every vehicle on the road: position, heading, speed (highway-env's own values)."""
    return {v.roadmimic_id: (v.position.copy(), v.heading, v.speed)
            for v in env.backend.road.vehicles}


def _first_difference(fast: dict[str, Any], stock: dict[str, Any]) -> tuple[str, str] | None:
    """(field, key) of the first difference between two mappings of per-key values."""
    for field, a in fast.items():
        b = stock[field]
        if list(a) != list(b):
            return field, f"keys {sorted(a)} vs {sorted(b)}"
        for key in a:
            if _differ(a[key], b[key]):
                return field, str(key)
    return None


class _RandomActions:
    """Uniform actions from their own seeded generator, drawn as ``data.drivers.RandomPolicy``
    draws them (the same actions for the same seed), for both engines at once."""

    def __init__(self, env: Any, seed: int):
        self.space = env.action_space(env.possible_agents[0])
        self.rng = np.random.default_rng(seed)

    def act(self, agents: list[str]) -> dict[str, np.ndarray]:
        if hasattr(self.space, "nvec"):
            return {a: self.rng.integers(0, self.space.nvec).astype(np.int64) for a in agents}
        if hasattr(self.space, "n"):
            return {a: np.int64(self.rng.integers(0, self.space.n)) for a in agents}
        return {a: self.rng.uniform(self.space.low, self.space.high).astype(np.float32)
                for a in agents}


def identity(name: str, *, policy: str = "expert", seeds: int = 20, steps: int = 200,
             split: str = "train", first_seed: int = 0) -> dict[str, Any]:
    """Step the fast and the stock engine side by side and compare everything, exactly.

    For each of ``seeds`` seeds, ``steps`` policy steps (an episode that ends is followed by the
    env's next one, as ``reset()`` draws it). Compared at reset and after every step: every
    vehicle's position, heading and speed; observations, rewards, terminations, truncations and
    infos; and the actions each engine's expert would take (``policy="expert"``; with ``random``
    both engines get the same seeded random actions). Returns coverage counts and ``mismatch``:
    ``None``, or the first differing field, vehicle or agent, seed and step.
    """
    if policy not in POLICIES:
        raise ValueError(f"policy {policy!r} is not one of {', '.join(POLICIES)}")
    engines = {e: envs.make(name, split=split, engine=e) for e in ("fast", "stock")}
    fast, stock = engines["fast"], engines["stock"]
    experts = {e: envs.expert_for(env) for e, env in engines.items()}
    counts = {"policy_steps": 0, "episodes": 0, "agent_steps": 0}
    mismatch = None

    def compare(seed: int, step: int, fields: dict[str, tuple[Any, Any]]) -> dict | None:
        found = _first_difference({f: a for f, (a, _) in fields.items()},
                                  {f: b for f, (_, b) in fields.items()})
        if found is None:
            return None
        field, key = found
        return {"seed": seed, "step": step, "field": field, "key": key}

    try:
        for seed in range(first_seed, first_seed + seeds):
            random = _RandomActions(fast, seed=seed)
            step = 0
            obs = {e: env.reset(seed=seed) for e, env in engines.items()}
            counts["episodes"] += 1
            mismatch = compare(seed, step, {
                "vehicles": (_vehicle_states(fast), _vehicle_states(stock)),
                "observations": (obs["fast"][0], obs["stock"][0]),
                "infos": (obs["fast"][1], obs["stock"][1])})
            while mismatch is None and step < steps:
                if not fast.agents:
                    obs = {e: env.reset() for e, env in engines.items()}
                    counts["episodes"] += 1
                labels = {e: x.label() for e, x in experts.items()}
                actions = labels["fast"] if policy == "expert" else random.act(fast.agents)
                counts["agent_steps"] += len(actions)
                out = {e: env.step(actions) for e, env in engines.items()}
                step += 1
                counts["policy_steps"] += 1
                fields = {"expert_labels": (labels["fast"], labels["stock"]),
                          "vehicles": (_vehicle_states(fast), _vehicle_states(stock)),
                          "agents": ({"live": fast.agents}, {"live": stock.agents})}
                for k, field in enumerate(("observations", "rewards", "terminations",
                                           "truncations", "infos")):
                    fields[field] = (out["fast"][k], out["stock"][k])
                mismatch = compare(seed, step, fields)
            if mismatch is not None:
                break
    finally:
        for env in engines.values():
            env.close()
    return {"scenario": name, "split": split, "policy": policy, "seeds": seeds,
            "steps_per_seed": steps, **counts, "identical": mismatch is None,
            "mismatch": mismatch}
