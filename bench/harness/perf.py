"""Throughput of our per-vehicle env against the raw simulator, measured in the same run.

``wrapper``: ``env.step`` of ``envs.make(NAME)`` with the expert choosing actions (the expert's
labelling time is reported apart, it is not part of the env step). ``raw``: the backend's
``raw_benchmark`` — the same road and traffic stepped by the bare simulator (highway-env
``road.act/step``; ``libsumo.simulationStep``), the simulator driving every vehicle. Both count
agent-steps as controlled vehicles x policy steps over the same number of policy steps.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from roadmimic import envs


def _raw_benchmark(backend: str):
    return envs.backends.raw_benchmark(backend)


def _env_rate(scenario: envs.Scenario, split: str, steps: int, seed: int,
              **overrides: Any) -> dict[str, Any]:
    """``steps`` policy steps of ``env.step`` with the expert's actions; only the step is timed."""
    env = envs.make(scenario.file if overrides else scenario, split=split, seed=seed,
                    **overrides)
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
    return {"env_steps": env_steps, "agent_steps": agent_steps, "episodes": episodes,
            "step_s": step_s, "label_s": label_s}


def measure_env(name: str, *, split: str = "train", steps: int = 200, seed: int = 0,
                compare_stock: bool = False, repeats: int = 1, **overrides: Any) -> dict[str, Any]:
    """Wrapper vs raw figures, ``repeats`` times in one run, interleaved; each figure is the median
    over the runs (ratios: the median of each run's ratio) and ``runs`` holds every run.

    ``raw`` is the bare simulator with the wrapper's engine; on highway-env's fast engine also
    ``raw_stock`` (stock highway-env) and ``ratio_stock_raw``. With ``compare_stock``
    (highway-env) the fast and the stock engine's env on the same seed and steps in each run:
    ``speedup`` = fast / stock agent-steps/s. ``warmup_s``: the first env creation, reset and
    step of the process (the fast engine loads or compiles its kernels then), not timed in the
    figures."""
    scenario = envs.load_scenario(name, **overrides)
    config = scenario.config(split)
    highway = scenario.backend == "highway"
    engine = config["engine"] if highway else None
    other = {"fast": "stock", "stock": "fast"}.get(engine)
    raw_benchmark = _raw_benchmark(scenario.backend)
    warmup_s = _warm_up(scenario, split, seed, **overrides)
    runs = []
    for _ in range(repeats):
        run = _env_rate(scenario, split, steps, seed, **overrides)
        wrapper = run["agent_steps"] / run["step_s"]
        figures = {"policy_steps": run["env_steps"], "episodes": run["episodes"],
                   "wrapper_env_steps_per_s": run["env_steps"] / run["step_s"],
                   "wrapper_agent_steps_per_s": wrapper,
                   "expert_queries_per_s": (run["agent_steps"] / run["label_s"]
                                            if run["label_s"] else None)}
        if compare_stock:
            alt = _env_rate(scenario, split, steps, seed, **{**overrides, "engine": other})
            rates = {engine: wrapper, other: alt["agent_steps"] / alt["step_s"]}
            figures.update(fast_agent_steps_per_s=rates["fast"],
                           stock_agent_steps_per_s=rates["stock"],
                           speedup=rates["fast"] / rates["stock"])
        raw = raw_benchmark(config, scenario, steps, seed)
        figures["raw_agent_steps_per_s"] = raw["agent_steps"] / raw["seconds"]
        figures["ratio"] = figures["raw_agent_steps_per_s"] / wrapper
        if engine == "fast":
            stock = raw_benchmark({**config, "engine": "stock"}, scenario, steps, seed)
            figures["raw_stock_agent_steps_per_s"] = stock["agent_steps"] / stock["seconds"]
            figures["ratio_stock_raw"] = figures["raw_stock_agent_steps_per_s"] / wrapper
        runs.append(figures)
    result = {"scenario": scenario.name, "split": split, "backend": scenario.backend,
              "repeats": repeats, "warmup_s": warmup_s}
    if highway:
        result["engine"] = engine
    for key, value in runs[0].items():
        values = [r[key] for r in runs]
        result[key] = float(np.median(values)) if value is not None else None
    result["runs"] = runs
    return result


def _warm_up(scenario: envs.Scenario, split: str, seed: int, **overrides: Any) -> float:
    """Seconds to create the process's first env of ``scenario``, reset it and step it once."""
    start = time.perf_counter()
    env = envs.make(scenario.file if overrides else scenario, split=split, seed=seed,
                    **overrides)
    try:
        env.reset(seed=seed)
        env.step(envs.expert_for(env).label())
    finally:
        env.close()
    return time.perf_counter() - start


def measure_sampling(name: str, *, split: str = "train", episodes: int = 4, seed: int = 0,
                     workers: list[int] = (1, 2), **overrides: Any) -> list[dict[str, Any]]:
    """``datasets.generate`` wall time per worker count (processes started and datasets written
    included): agent-steps (transitions) per second."""
    import tempfile
    from pathlib import Path

    from roadmimic.data import datasets

    results = []
    with tempfile.TemporaryDirectory(prefix="roadmimic-sample-") as tmp:
        for n in workers:
            start = time.perf_counter()
            made = datasets.generate(name, split=split, episodes=episodes, seed=seed,
                                     out=Path(tmp) / f"workers-{n}", workers=n, **overrides)
            seconds = time.perf_counter() - start
            transitions = made.metadata["counts"]["transitions"]
            results.append({"scenario": made.metadata["scenario"]["name"], "split": split,
                            "workers": n, "episodes": episodes, "transitions": transitions,
                            "seconds": seconds, "agent_steps_per_s": transitions / seconds})
    return results


# --- fast engine against stock ----------------------------------------------------------------


def measure_grid(suite_name: str, *, executor: str = "local", workers: list[int] = (1, 2),
                 methods: list[str] | None = None, seeds: int | None = None) -> list[dict]:
    """Wall time of the same grid (``roadmimic run``) per worker count, from the same
    demonstrations (generated once, not timed); ``speedup`` is against the first count."""
    import shutil
    import tempfile
    from pathlib import Path

    from roadmimic.bench.grid import runner
    from roadmimic.bench.grid.run import make_demos
    from roadmimic.bench.grid.specs import plan
    from roadmimic.bench.runs.suites import load_suite

    suite = load_suite(suite_name)
    results: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        shared = Path(tmp) / "shared"
        (shared / "demos").mkdir(parents=True)
        for sc in suite.scenarios:
            make_demos({"scenario": sc.name, "episodes": suite.demo_episodes,
                        "seed": suite.demo_seed, "out": str(shared / "demos" / sc.name)})
        for count in workers:
            out = Path(tmp) / f"w{count}"
            shutil.copytree(shared / "demos", out / "demos")
            specs = plan(suite, out, methods=methods, seeds=seeds)
            summary = runner.run_grid(suite, specs, out, executor=executor, workers=count,
                                      log=lambda _: None)
            if summary["failed"]:
                raise RuntimeError(f"runs failed: {', '.join(summary['failed'])}")
            seconds = summary["wall_seconds"]
            results.append({"suite": suite.name, "executor": executor, "workers": count,
                            "runs": len(specs), "seconds": seconds,
                            "runs_per_minute": 60 * len(specs) / seconds,
                            "speedup": results[0]["seconds"] / seconds if results else 1.0})
    return results


# --- training against sampling ----------------------------------------------------------------


PARALLEL_SETTINGS = ("workers", "envs_per_worker")


def parallel_settings(cls: type) -> set[str]:
    """Which of ``workers`` and ``envs_per_worker`` the method takes (DAgger: one env per
    worker, so only ``workers``)."""
    return set(PARALLEL_SETTINGS) & {f.name for f in dataclasses.fields(cls.Config)}


def measure_train(method: str, name: str, *, workers: list[int] = (1,), envs_per_worker: int = 1,
                  steps: int = 20_000, seed: int = 0, demo_episodes: int = 10,
                  settings: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    """Per worker count, in one run: the env stepped by the method's own untrained policy with
    no learning (``env_agent_steps_per_s``), then the whole of the method's training on the same
    number of agent-steps (``train_agent_steps_per_s``); ``efficiency`` = train / env, and where
    the training time went. The demonstrations (``demo_episodes`` expert episodes) are made
    once, in a temporary directory, and not timed."""
    import tempfile
    from pathlib import Path

    from roadmimic import agents
    from roadmimic.agents.api import Budget
    from roadmimic.agents.tasks import scenario_task
    from roadmimic.bench.runs.training import method_settings
    from roadmimic.data import datasets

    scenario = envs.load_scenario(name)
    results: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="roadmimic-perf-train-") as tmp:
        demos = datasets.generate(name, split="train", episodes=demo_episodes, seed=seed,
                                  out=Path(tmp) / "demos")
        loaded = datasets.load(demos.path)
        cls = agents.resolve_method(method)
        for count in workers:
            chosen = dict(settings or {})
            chosen.update({k: v for k, v in zip(PARALLEL_SETTINGS, (count, envs_per_worker))
                           if k in parallel_settings(cls)})
            config = method_settings(method, chosen)

            def task() -> Any:
                return scenario_task(scenario, demonstrations=loaded, seed=seed,
                                     budget=Budget(env_steps=steps, expert_queries=steps))

            sampled, sample_s = cls(config, seed=seed).sampling_only(task(), steps)
            agent = cls(config, seed=seed).train(task())
            train_s = agent.usage.wall_seconds
            timing = dict(agent.extra.get("timing", {}))
            timing["other"] = max(train_s - sum(timing.values()), 0.0)
            env_rate = sampled / sample_s
            train_rate = agent.usage.env_steps / train_s
            results.append({
                "method": method, "scenario": scenario.name, "workers": count,
                "envs_per_worker": envs_per_worker, "steps": steps,
                "env_agent_steps_per_s": env_rate, "train_agent_steps_per_s": train_rate,
                "efficiency": train_rate / env_rate, "train_seconds": train_s,
                "train_env_steps": agent.usage.env_steps, "timing_seconds": timing,
                "timing_share": {k: v / train_s for k, v in timing.items()},
                "speedup": train_rate / results[0]["train_agent_steps_per_s"] if results else 1.0,
            })
    return results


# --- against a peer library -------------------------------------------------------------------

# The peer environment's script: a tool of the repository (it imports nothing of roadmimic), not
# part of the product; ``measure_peer(script=...)`` / ``perf peer --script`` run another copy.
PEER_SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "tools" / "peer_imitation.py"
# Ours as the peer runs its own: DAgger with imitation's BC defaults (FeedForward32Policy's two
# hidden layers of 32, batch_size 32, DAggerTrainer.DEFAULT_N_EPOCHS = 4 per round; our defaults
# are a 256x256 net and 30 epochs a round, sized for traffic); GAIL sampling 8 CartPoles a worker.
PEER_SETTINGS: dict[str, dict[str, Any]] = {
    "dagger": {"hidden": (32, 32), "batch_size": 32, "epochs": 4},
    "gail": {"envs_per_worker": 8},
}


class _Reached(Exception):
    """Raised from a training callback once the policy reaches the target return."""


def measure_peer(python: str, *, seed: int = 0, demo_episodes: int = 10,
                 dagger_steps: int = 8_000, gail_max_steps: int = 400_000,
                 methods: tuple[str, ...] = ("bc", "dagger", "gail"),
                 script: Path = PEER_SCRIPT) -> dict[str, Any]:
    """Ours against the ``imitation`` library on CartPole-v1 with the same scripted expert, one
    method at a time, ours then theirs (same machine, same run). BC: training seconds and
    return on ``demo_episodes`` expert episodes; DAgger: seconds and return at ``dagger_steps``
    env steps; GAIL: training seconds until the deterministic policy's mean return over 10
    episodes is 500 (checked after every round, evaluation time excluded). ``python`` is an
    interpreter with imitation 1.0.1 installed (``scripts/peer-imitation`` makes one);
    ``script`` the peer's side (``PEER_SCRIPT``, in the repository)."""
    import subprocess
    import sys

    import gymnasium as gym

    from roadmimic import agents
    from roadmimic.agents.adapters import GymParallelEnv, cartpole_expert
    from roadmimic.agents.api import Budget
    from roadmimic.agents.tasks import gym_task
    from roadmimic.data.rollout import collect

    def mean_return(agent: Any, episodes: int = 10) -> float:
        env = GymParallelEnv(gym.make("CartPole-v1"))
        agent.bind(env)
        roll = collect(env, lambda obs, labels: agent.act(obs), episodes=episodes, seed=777,
                       on_reset=agent.reset)
        env.close()
        return float(np.mean(roll.returns))

    def ours(method: str) -> dict[str, Any]:
        steps = {"dagger": dagger_steps, "gail": gail_max_steps}.get(method, 0)
        task = gym_task("CartPole-v1", cartpole_expert, demo_episodes=demo_episodes, seed=seed,
                        budget=Budget(env_steps=steps, expert_queries=steps))
        settings = PEER_SETTINGS.get(method, {})
        agent = agents.make_agent(method, seed=seed, **settings)
        if method != "gail":
            agent.train(task)
            return {"seconds": agent.usage.wall_seconds, "env_steps": agent.usage.env_steps,
                    "return": mean_return(agent)}
        spent = {"eval": 0.0}

        def check(row: dict[str, float]) -> None:
            t0 = time.perf_counter()
            if "round" in row and row["round"] >= 1 and mean_return(agent) >= 500:
                raise _Reached
            spent["eval"] += time.perf_counter() - t0

        start = time.perf_counter()
        reached = None
        try:
            agent.train(task, progress=check)
        except _Reached:
            reached = time.perf_counter() - start - spent["eval"]
        return {"seconds_to_500": reached, "env_steps": task.usage.env_steps,
                "return": mean_return(agent)}

    def theirs(method: str) -> dict[str, Any]:
        done = subprocess.run(
            [python, str(script), "--methods", method, "--seed", str(seed),
             "--demo-episodes", str(demo_episodes), "--dagger-steps", str(dagger_steps),
             "--gail-max-steps", str(gail_max_steps)],
            capture_output=True, text=True, check=False)
        if done.returncode != 0:
            raise RuntimeError(f"the peer script failed:\n{done.stderr[-2000:]}")
        return json.loads(done.stdout.strip().splitlines()[-1])[method]

    import torch

    # torch imports its compiler stack (seconds) when the first optimizer is made; the peer
    # script does the same before its clocks start (its warm_up), so neither time includes it
    torch.optim.Adam([torch.zeros(1, requires_grad=True)])
    results: dict[str, Any] = {"seed": seed, "python": sys.executable, "peer_python": python}
    for method in methods:
        mine, peer = ours(method), theirs(method)
        mine["settings"] = dict(PEER_SETTINGS.get(method, {}))
        key = "seconds_to_500" if method == "gail" else "seconds"
        ratio = (mine[key] / peer[key] if mine[key] is not None and peer[key] else None)
        results[method] = {"roadmimic": mine, "imitation": peer, "time_ratio": ratio}
    return results
