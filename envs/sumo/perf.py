"""Reference throughput: the same network and demand on plain libsumo, no roadmimic layer."""

from __future__ import annotations

import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import libsumo

from roadmimic.core import outputs
from roadmimic.envs.scenario import Scenario
from roadmimic.envs.sumo.backend import claim_libsumo, libsumo_busy, release_libsumo, sumo_args
from roadmimic.envs.sumo.demand import generate
from roadmimic.envs.sumo.network import build_network


def raw_benchmark(cfg: dict[str, Any], scenario: Scenario, steps: int, seed: int) -> dict:
    """Step ``cfg``'s network and demand (from ``seed``) with plain ``libsumo.simulationStep()``
    for ``steps`` policy steps: SUMO drives every vehicle; no subscriptions, observations or
    experts. Agent-steps count the vehicles that would be controlled, present at each policy step.
    The same warm-up as the backend (until a controlled vehicle drives) is run before the clock
    starts, so ``seconds`` covers only the ``steps`` policy steps.

    If a SUMO env is running in this process (libsumo allows one simulation per process), the
    benchmark runs in a fresh spawned process instead."""
    if libsumo_busy():
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=1, mp_context=ctx) as pool:
            return pool.submit(_raw_benchmark, cfg, scenario, steps, seed).result()
    return _raw_benchmark(cfg, scenario, steps, seed)


def _raw_benchmark(cfg: dict[str, Any], scenario: Scenario, steps: int, seed: int) -> dict:
    owner = object()
    claim_libsumo(owner)
    tmp = outputs.scratch_dir("sumo-raw")  # a killed run's is swept, like the env's
    try:
        net = build_network(cfg["road"])
        demand = generate(net, cfg, seed, tmp / "episode.rou.xml")
        libsumo.start(["sumo", *sumo_args(net, demand, cfg, seed)])
        per_policy = int(round(cfg["timing"]["policy_step"] / cfg["timing"]["sim_step"]))
        controlled = set(demand.controlled)
        while not controlled.intersection(libsumo.vehicle.getIDList()):
            for _ in range(per_policy):
                libsumo.simulationStep()
        agent_steps = 0
        start = time.perf_counter()
        for _ in range(steps):
            for _ in range(per_policy):
                libsumo.simulationStep()
            agent_steps += len(controlled.intersection(libsumo.vehicle.getIDList()))
        seconds = time.perf_counter() - start
        vehicle_steps = libsumo.vehicle.getIDCount()
        libsumo.close()
    finally:
        release_libsumo(owner)
        outputs.release_scratch(tmp)
    return {"agent_steps": agent_steps, "seconds": seconds, "policy_steps": steps,
            "vehicles_at_end": vehicle_steps}
