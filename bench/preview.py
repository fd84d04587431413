"""A short expert rollout rendered to a GIF (highway-env's renderer; SUMO: a matplotlib drawing)."""

from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio

from roadmimic import envs
from roadmimic.envs import outputs


def _is_gif(path: Path) -> bool:
    try:
        with open(path, "rb") as fh:
            return fh.read(6) in (b"GIF87a", b"GIF89a")
    except OSError:
        return False


def preview(name: str, out: Path, *, split: str = "train", steps: int = 40, seed: int = 0) -> int:
    """Write ``out`` (GIF; it may replace only another GIF) from ``steps`` expert policy steps;
    returns the number of frames."""
    out = Path(out)
    outputs.check_output(out, replace_file=out.is_file() and _is_gif(out))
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
    with outputs.replacing(out) as tmp:  # keeps the .gif suffix imageio goes by
        iio.imwrite(tmp, frames, duration=1000.0 / fps, loop=0)
    return len(frames)
