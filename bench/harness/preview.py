"""A short rollout rendered to a GIF (highway-env's renderer; SUMO: a matplotlib drawing with a
legend): the expert driving the agents, or a trained policy."""

from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio

from roadmimic import envs
from roadmimic.agents.api import Agent
from roadmimic.core import outputs


class PreviewError(ValueError):
    """The policy cannot drive this scenario (another observation or action space)."""


def _is_gif(path: Path) -> bool:
    try:
        with open(path, "rb") as fh:
            return fh.read(6) in (b"GIF87a", b"GIF89a")
    except OSError:
        return False


def preview(name: str, out: Path, *, split: str = "train", steps: int = 40, seed: int = 0,
            policy: Agent | None = None) -> int:
    """Write ``out`` (GIF; it may replace only another GIF) from ``steps`` policy steps of
    ``policy`` driving every agent (default: the expert); returns the number of frames."""
    out = Path(out)
    outputs.check_output(out, replace_file=out.is_file() and _is_gif(out))
    env = envs.make(name, split=split, seed=seed, render_mode="rgb_array")
    frames = []
    try:
        if policy is not None:
            _check_spaces(policy, env)
            policy.bind(env)
            policy.reset()
            act = policy.act
        else:
            expert = envs.expert_for(env)
            act = lambda obs: expert.label()  # noqa: E731
        obs, _ = env.reset(seed=seed)
        frames.append(env.render())
        for _ in range(steps):
            if not env.agents:
                break
            obs, *_ = env.step(act({a: obs[a] for a in env.agents}))
            frames.append(env.render())
    finally:
        env.close()
    fps = 1.0 / env.cfg["timing"]["policy_step"]
    with outputs.replacing(out) as tmp:  # keeps the .gif suffix imageio goes by
        iio.imwrite(tmp, frames, duration=1000.0 / fps, loop=0)
    return len(frames)


def _check_spaces(policy: Agent, env: envs.RoadmimicEnv) -> None:
    agent = env.possible_agents[0]
    acts, sees = env.action_space(agent), env.observation_space(agent)
    if policy.modules() and policy.action_space != acts:
        raise PreviewError(f"policy acts in {policy.action_space}, the scenario in {acts}")
    if (policy.modules() and policy.observation_space is not None
            and policy.observation_space.shape != sees.shape):
        raise PreviewError(f"policy observes {policy.observation_space.shape[0]} values, the "
                           f"scenario gives {sees.shape[0]}")
