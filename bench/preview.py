"""A short expert rollout rendered to a GIF (highway-env's renderer; SUMO: a matplotlib drawing)."""

from __future__ import annotations

import os
from pathlib import Path

import imageio.v3 as iio

from roadmimic import envs


def preview(name: str, out: Path, *, split: str = "train", steps: int = 40, seed: int = 0) -> int:
    """Write ``out`` (GIF) from ``steps`` expert policy steps; returns the number of frames."""
    env = envs.make(name, split=split, seed=seed, render_mode="rgb_array")
    expert = envs.expert_for(env)
    frames = []
    try:
        env.reset(seed=seed)
        frames.append(env.render())
        for _ in range(steps):
            if not env.agents:
                break
            env.step(expert.label())
            frames.append(env.render())
    finally:
        env.close()
    fps = 1.0 / env.cfg["timing"]["policy_step"]
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}.gif")
    iio.imwrite(tmp, frames, duration=1000.0 / fps, loop=0)
    os.replace(tmp, out)
    return len(frames)
