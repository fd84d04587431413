"""``check_agent``: the public conformance check every method — and every submitted agent — passes.

In the spirit of PettingZoo's ``parallel_api_test`` and SB3's test set, it trains the agent twice
on fresh tasks and checks:

- declared needs are honoured: resources it did not declare stay unused (the task refuses them);
- it acts validly: in an episode of the task's env, ``act`` returns exactly one action per live
  agent, each inside the action space, in one call per step;
- seeded determinism: the two trainings give identical weights and identical actions;
- save/load equivalence: the reloaded policy (safetensors + JSON only) acts identically.

Actions are compared over whole seeded episodes, replayed for each copy of the agent, so agents
that read the simulator (the expert baseline) are checked the same way as learned ones.

``CheckedAgent`` keeps checking a submitted agent's actions after the conformance check, at every
step of its runs: an answer for the wrong agents, a NaN or an action outside the space raises
``AgentFault``, and the run fails with that one line (bench/grid/sandbox.py).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from roadmimic.agents.api import Agent, Task
from roadmimic.core import outputs, seeding


class AgentFault(AssertionError):
    """A (submitted) agent broke the agent contract while acting; the message says how."""


def check_actions(name: str, live: dict[str, Any], actions: Any, space: Any) -> None:
    """Raise ``AgentFault`` unless ``actions`` holds one action in ``space`` per live agent."""
    if not isinstance(actions, dict) or set(actions) != set(live):
        got = sorted(map(str, actions)) if isinstance(actions, dict) else type(actions).__name__
        raise AgentFault(f"{name}: act() answered for {got}, the live agents are "
                         f"{sorted(live)}")
    for a, action in actions.items():
        try:
            raw = np.asarray(action)
            # a discrete space takes whole numbers: 1.7 must not pass as 1
            whole = raw.dtype.kind in "iub" or (raw.dtype.kind == "f" and bool(
                np.all(np.isfinite(raw)) and np.all(raw == np.round(raw))))
            value = np.asarray(raw, dtype=space.dtype) if whole or space.dtype.kind == "f" \
                else None
        except (TypeError, ValueError):
            value = None
        if value is None or not space.contains(value):
            raise AgentFault(f"{name}: action {action!r} for {a} is not in {space}")


class CheckedAgent:
    """``agent`` with every ``act`` checked (``check_actions``); everything else is the agent's."""

    def __init__(self, agent: Agent, space: Any):
        self.agent, self.space = agent, space

    def act(self, observations: dict[str, np.ndarray], deterministic: bool = True
            ) -> dict[str, np.ndarray]:
        actions = self.agent.act(observations, deterministic)
        check_actions(self.agent.name, observations, actions, self.space)
        return actions

    def __getattr__(self, name: str) -> Any:
        return getattr(self.agent, name)


def _weights(agent: Agent) -> dict[str, torch.Tensor]:
    return {f"{m}.{k}": v.detach().clone() for m, mod in agent.modules().items()
            for k, v in mod.state_dict().items()}


def _episode(agent: Agent, env: Any, seed: int, max_steps: int
             ) -> list[tuple[dict[str, np.ndarray], dict[str, Any]]]:
    """(observations, actions) at each step of one episode driven by ``agent``."""
    space = env.action_space(env.possible_agents[0])
    obs, _ = env.reset(seed=seed)
    agent.bind(env)
    agent.reset()
    steps = []
    while env.agents and len(steps) < max_steps:
        live = {a: obs[a] for a in env.agents}
        actions = agent.act(live)
        check_actions(agent.name, live, actions, space)
        steps.append((live, actions))
        obs, *_ = env.step(actions)
    return steps


def _same_actions(a: list[dict], b: list[dict]) -> bool:
    return len(a) == len(b) and all(
        x.keys() == y.keys() and all(np.array_equal(np.asarray(x[k]), np.asarray(y[k])) for k in x)
        for x, y in zip(a, b))


def check_agent(make_agent: Callable[[], Agent], make_task: Callable[[], Task], *,
                seed: int = 0, max_steps: int = 200) -> dict[str, Any]:
    """Run the conformance check; raise ``AssertionError`` naming the first failure.

    ``make_agent()`` must return an untrained agent with a fixed seed, ``make_task()`` a fresh
    task (with env access and an expert, so undeclared needs can be shown unused).
    """
    first, second = make_agent(), make_agent()
    task_a, task_b = make_task(), make_task()
    first.train(task_a)
    second.train(task_b)
    for resource, need in (("env_steps", "env_access"), ("expert_queries", "expert_queries"),
                           ("demo_transitions", "demonstrations")):
        if need not in first.needs and getattr(first.usage, resource):
            raise AssertionError(f"{first.name}: used {resource} without declaring {need!r}")
    wa, wb = _weights(first), _weights(second)
    if wa.keys() != wb.keys() or not all(torch.equal(wa[k], wb[k]) for k in wa):
        raise AssertionError(f"{first.name}: two trainings with the same seed differ in weights")

    # acting is not training: an uncounted env
    env = task_a.uncounted_env(seeding.rollout_episode_seeds(seed, 1)[0])
    try:
        steps = _episode(first, env, seed, max_steps)
        actions = [acts for _, acts in steps]
        if not _same_actions([acts for _, acts in _episode(second, env, seed, max_steps)],
                             actions):
            raise AssertionError(f"{first.name}: same seed, different actions")
        # in the swept scratch (its owner's pid in its name): a check killed midway leaves
        # nothing that the next command, or the sandbox around it, does not remove
        tmp = outputs.scratch_dir("check-agent")
        try:
            from roadmimic.agents import load_agent

            first.save(tmp / "policy")
            reloaded = load_agent(tmp / "policy", type(first))
            again = [acts for _, acts in _episode(reloaded, env, seed, max_steps)]
            if not _same_actions(again, actions):
                raise AssertionError(f"{first.name}: the reloaded policy acts differently")
        finally:
            outputs.release_scratch(tmp)
    finally:
        env.close()
    return {"method": first.name, "needs": sorted(first.needs), "steps_checked": len(steps),
            "usage": first.usage}
