"""Demonstrations out to the formats other libraries read.

``minari``: a `Minari <https://minari.farama.org>`_ dataset (arrow format), one Minari episode per
agent trajectory — the rows of one vehicle in one episode, in step order, its observations with
the final ``next_obs`` appended (Minari stores T + 1 observations for T actions), actions,
rewards, terminations and truncations. The dataset id is ``roadmimic/SCENARIO-SPLIT-POLICY-v0``;
its description names the scenario, hash, split, policy and seed, and the whole source
``metadata.json`` is kept beside it in ``roadmimic-export.json`` (the directory's marker, so
``force`` replaces only an earlier export). Read it with ``MINARI_DATASETS_PATH=OUT`` and
``minari.load_dataset(ID)``.
"""

from __future__ import annotations

import contextlib
import json
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces as gym_spaces

from roadmimic.agents.data import datasets
from roadmimic.agents.data.spaces import space_from_json
from roadmimic.agents.data.transitions import Transitions
from roadmimic.envs import outputs
from roadmimic.envs.userinput import Problem

FORMATS = ("minari",)
MARKER = "roadmimic-export.json"


def export(path: Path, out: Path, *, format: str = "minari", force: bool = False
           ) -> dict[str, Any]:
    """Write dataset ``path`` (checked first, ``datasets.check``) as ``format`` into ``out``;
    returns what was written (``dataset_id``, ``episodes``, ``steps``)."""
    if format not in FORMATS:
        raise datasets.DatasetError(Problem(
            f"unknown format {format!r} (known: {', '.join(FORMATS)})", "format"))
    path, out = Path(path), Path(out)
    outputs.check_output(out, kind="minari export", force=force, inputs=[path])
    meta = datasets.check(path)
    loaded = datasets.load(path)
    demos = Transitions.from_demonstrations(loaded)
    obs_space = gym_spaces.Box(meta["spaces"]["observation"]["low"],
                               meta["spaces"]["observation"]["high"],
                               shape=tuple(meta["spaces"]["observation"]["shape"]),
                               dtype=np.float32)
    act_space = space_from_json(meta["spaces"]["action"], "spaces.action")
    buffers = _episodes(demos, loaded.rewards, loaded.truncated, act_space)
    info = meta["scenario"]
    dataset_id = f"roadmimic/{info['name']}-{meta['split']}-{meta['policy']}-v0"
    with outputs.replacing(out, directory=True) as tmp:
        _write_minari(tmp, dataset_id, buffers, obs_space, act_space, (
            f"roadmimic demonstrations of scenario {info['name']} (hash {info['hash']}), split "
            f"{meta['split']}, driven by {meta['policy']}, dataset seed {meta['seed']}; one "
            f"episode per agent trajectory. Source metadata: {MARKER}."))
        (tmp / MARKER).write_text(json.dumps({"kind": "roadmimic.minari",
                                              "dataset_id": dataset_id, "source": meta},
                                             indent=2, sort_keys=True) + "\n")
    return {"dataset_id": dataset_id, "episodes": len(buffers), "steps": len(demos)}


def _episodes(demos: Transitions, rewards: np.ndarray, truncated: np.ndarray,
              act_space: gym_spaces.Space) -> list[Any]:
    """One Minari ``EpisodeBuffer`` per agent trajectory (``Transitions.traj``), in order."""
    from minari.data_collector import EpisodeBuffer

    out = []
    order = np.lexsort((demos.step, demos.traj))
    bounds = np.flatnonzero(np.diff(demos.traj[order])) + 1
    for number, rows in enumerate(np.split(order, bounds)):
        if not len(rows):
            continue
        obs = np.concatenate([demos.obs[rows], demos.next_obs[rows[-1:]]])
        actions = demos.actions[rows]
        actions = actions.astype(np.float32 if isinstance(act_space, gym_spaces.Box)
                                 else np.int64)
        ended = demos.done[rows] | truncated[rows]
        trunc = truncated[rows].copy()
        if not ended[-1]:  # an agent the dataset left without an end: its data stops there
            trunc[-1] = True
        out.append(EpisodeBuffer(id=number, observations=list(obs), actions=list(actions),
                                 rewards=[float(r) for r in rewards[rows]],
                                 terminations=[bool(t) for t in demos.done[rows]],
                                 truncations=[bool(t) for t in trunc]))
    return out


def _write_minari(root: Path, dataset_id: str, buffers: list[Any], obs_space: Any,
                  act_space: Any, description: str) -> None:
    """``minari.create_dataset_from_buffers`` into ``root``: Minari writes under
    ``MINARI_DATASETS_PATH``, set for the call and restored after."""
    import minari

    before = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(Path(root).resolve())
    try:
        # Minari warns about what a file export has no use for: no env spec, email, permalink
        with contextlib.redirect_stdout(None), warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            minari.create_dataset_from_buffers(
                dataset_id, buffers, observation_space=obs_space, action_space=act_space,
                algorithm_name="roadmimic expert", author="roadmimic", description=description,
                data_format="arrow")
    finally:
        if before is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = before
