"""Throughput of our per-vehicle env against the raw simulator, measured in the same run.

``wrapper``: ``env.step`` of ``envs.make(NAME)`` with the expert choosing actions (the expert's
labelling time is reported apart, it is not part of the env step). ``raw``: the backend's
``raw_benchmark`` — the same road and traffic stepped by the bare simulator (highway-env
``road.act/step``; ``libsumo.simulationStep``), the simulator driving every vehicle. Both count
agent-steps as controlled vehicles x policy steps over the same number of policy steps.
"""

from __future__ import annotations

import time
from typing import Any

import envs


def _raw_benchmark(backend: str):
    if backend == "highway":
        from envs.highway import raw_benchmark
    else:
        from envs.sumo import raw_benchmark
    return raw_benchmark


def measure_env(name: str, *, split: str = "train", steps: int = 200, seed: int = 0
                ) -> dict[str, Any]:
    scenario = envs.load_scenario(name)
    env = envs.make(scenario, split=split, seed=seed)
    expert = envs.expert_for(env)
    step_s = label_s = 0.0
    env_steps = agent_steps = episodes = 0
    try:
        env.reset(seed=seed)
        episodes = 1
        while env_steps < steps:
            if not env.agents:
                env.reset()
                episodes += 1
            t0 = time.perf_counter()
            actions = expert.label()
            t1 = time.perf_counter()
            env.step(actions)
            t2 = time.perf_counter()
            label_s += t1 - t0
            step_s += t2 - t1
            env_steps += 1
            agent_steps += len(actions)
    finally:
        env.close()
    raw = _raw_benchmark(scenario.backend)(scenario.config(split), scenario, steps, seed)
    wrapper_rate = agent_steps / step_s
    raw_rate = raw["agent_steps"] / raw["seconds"]
    return {
        "scenario": scenario.name, "split": split, "backend": scenario.backend,
        "policy_steps": env_steps, "episodes": episodes,
        "wrapper_env_steps_per_s": env_steps / step_s,
        "wrapper_agent_steps_per_s": wrapper_rate,
        "raw_agent_steps_per_s": raw_rate,
        "ratio": raw_rate / wrapper_rate,
        "expert_queries_per_s": agent_steps / label_s if label_s else None,
    }
