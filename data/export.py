"""Demonstrations out to the formats other libraries read, one trajectory per agent trajectory
— the rows of one vehicle in one episode, in step order, its observations with the final
``next_obs`` appended (T + 1 observations for T actions, as both libraries store them).

``minari``: a `Minari <https://minari.farama.org>`_ dataset (arrow format) with actions, rewards,
terminations and truncations. The dataset id is ``roadmimic/SCENARIO-SPLIT-POLICY-v0``; its
description names the scenario, hash, split, policy and seed. Read it with
``MINARI_DATASETS_PATH=OUT`` and ``minari.load_dataset(ID)``.

``imitation``: the `imitation <https://imitation.readthedocs.io>`_ library's trajectory format,
what ``imitation.data.serialize.save`` writes — a HuggingFace ``datasets`` directory, one row per
trajectory with ``obs``, ``acts``, ``infos`` (JSON strings, as imitation stores them), ``terminal``
and ``rews``. ``terminal`` is true when the vehicle's episode ended (a crash, leaving, or the time
limit); the last step's info says which (``terminated``, ``truncated``). Read it with
``imitation.data.serialize.load_with_rewards(OUT)``; writing it needs the ``datasets`` package,
which imitation brings (``pip install roadmimic[imitation]`` without it).

``highd``: every vehicle of the dataset's episodes, background traffic too, re-simulated from
their seeds, as highD recordings (``data/tracks.py``, which also reads them back).

Each keeps the whole source ``metadata.json`` beside the data in ``roadmimic-export.json``, the
directory's marker, so ``force`` replaces only an earlier export.
"""
from __future__ import annotations

import contextlib
import json
import os
import warnings
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from gymnasium import spaces as gym_spaces

from roadmimic.core import outputs
from roadmimic.core.userinput import Problem
from roadmimic.data import datasets, tracks
from roadmimic.data.space_schema import space_from_json
from roadmimic.data.transitions import Transitions

FORMATS = ("minari", "imitation", "highd")
# every format's marker is tracks.MARKER (registered there): --force replaces only an export
MARKER = tracks.MARKER


class Trajectory(NamedTuple):
    """One vehicle's trajectory in one episode: ``obs`` has one row more than ``actions``."""

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminations: np.ndarray
    truncations: np.ndarray


def export(path: Path, out: Path, *, format: str = "minari", force: bool = False
           ) -> dict[str, Any]:
    """Write dataset ``path`` (checked first, ``datasets.check``) as ``format`` into ``out``;
    returns what was written (``dataset_id``, ``episodes``, ``steps``)."""
    if format not in FORMATS:
        raise datasets.DatasetError(Problem(
            f"unknown format {format!r} (known: {', '.join(FORMATS)})", "format"))
    path, out = Path(path), Path(out)
    if format == "highd":
        return {"format": format, **tracks.write(path, out, force=force)}
    outputs.check_output(out, kind="export", force=force, inputs=[path])
    if format == "imitation":
        _require_datasets()
    meta = datasets.check(path)
    loaded = datasets.load(path)
    demos = Transitions.from_demonstrations(loaded)
    act_space = space_from_json(meta["spaces"]["action"], "spaces.action")
    trajectories = _trajectories(demos, loaded.rewards, loaded.truncated, act_space)
    info = meta["scenario"]
    dataset_id = f"roadmimic/{info['name']}-{meta['split']}-{meta['policy']}-v0"
    with outputs.replacing(out, directory=True) as tmp:
        if format == "minari":
            obs_space = gym_spaces.Box(meta["spaces"]["observation"]["low"],
                                       meta["spaces"]["observation"]["high"],
                                       shape=tuple(meta["spaces"]["observation"]["shape"]),
                                       dtype=np.float32)
            _write_minari(tmp, dataset_id, trajectories, obs_space, act_space, (
                f"roadmimic demonstrations of scenario {info['name']} (hash {info['hash']}), "
                f"split {meta['split']}, driven by {meta['policy']}, dataset seed "
                f"{meta['seed']}; one episode per agent trajectory. Source metadata: {MARKER}."))
        else:
            _write_imitation(tmp, trajectories)
        (tmp / MARKER).write_text(json.dumps({"kind": f"roadmimic.{format}",
                                              "dataset_id": dataset_id, "source": meta},
                                             indent=2, sort_keys=True) + "\n")
    return {"dataset_id": dataset_id, "format": format, "episodes": len(trajectories),
            "steps": len(demos)}


def _trajectories(demos: Transitions, rewards: np.ndarray, truncated: np.ndarray,
                  act_space: gym_spaces.Space) -> list[Trajectory]:
    """One ``Trajectory`` per agent trajectory (``Transitions.traj``), in order."""
    out = []
    order = np.lexsort((demos.step, demos.traj))
    bounds = np.flatnonzero(np.diff(demos.traj[order])) + 1
    for rows in np.split(order, bounds):
        if not len(rows):
            continue
        actions = demos.actions[rows].astype(
            np.float32 if isinstance(act_space, gym_spaces.Box) else np.int64)
        trunc = truncated[rows].copy()
        if not (demos.done[rows[-1]] or trunc[-1]):
            trunc[-1] = True  # an agent the dataset left without an end: its data stops there
        out.append(Trajectory(np.concatenate([demos.obs[rows], demos.next_obs[rows[-1:]]]),
                              actions, rewards[rows].astype(np.float64),
                              demos.done[rows].astype(bool), trunc.astype(bool)))
    return out


def _write_minari(root: Path, dataset_id: str, trajectories: list[Trajectory], obs_space: Any,
                  act_space: Any, description: str) -> None:
    """``minari.create_dataset_from_buffers`` into ``root``: Minari writes under
    ``MINARI_DATASETS_PATH``, set for the call and restored after."""
    import minari
    from minari.data_collector import EpisodeBuffer

    buffers = [EpisodeBuffer(id=number, observations=list(t.obs), actions=list(t.actions),
                             rewards=[float(r) for r in t.rewards],
                             terminations=[bool(x) for x in t.terminations],
                             truncations=[bool(x) for x in t.truncations])
               for number, t in enumerate(trajectories)]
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


def _require_datasets() -> None:
    try:
        import datasets as _  # noqa: F401
    except ImportError:
        raise datasets.DatasetError(Problem(
            "format 'imitation' is written with the `datasets` package, which is not installed "
            "(imitation brings it; or pip install 'roadmimic[imitation]')", "format")) from None


def _write_imitation(root: Path, trajectories: list[Trajectory]) -> None:
    """The layout of imitation 1.0's ``huggingface_utils.trajectories_to_dict``, saved as
    ``serialize.save`` does (``Dataset.save_to_disk``)."""
    import datasets as hf

    def info(t: Trajectory, i: int) -> str:
        last = i == len(t.actions) - 1
        return json.dumps({"terminated": bool(t.terminations[i]),
                           "truncated": bool(t.truncations[i])} if last else {})

    table = {"obs": [t.obs for t in trajectories],
             "acts": [t.actions for t in trajectories],
             "infos": [[info(t, i) for i in range(len(t.actions))] for t in trajectories],
             "terminal": [bool(t.terminations[-1] or t.truncations[-1]) for t in trajectories],
             "rews": [t.rewards for t in trajectories]}
    bars = hf.is_progress_bar_enabled()
    hf.disable_progress_bars()
    try:
        hf.Dataset.from_dict(table).save_to_disk(str(root))
    finally:
        if bars:
            hf.enable_progress_bars()
