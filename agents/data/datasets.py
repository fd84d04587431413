"""Demonstration datasets: generation, the on-disk format, checking and loading.

A dataset is a directory (DESIGN: files)::

    metadata.json          schema version, scenario name + content hash, split, seeds, counts,
                           spaces, package versions, sha256 of every data file
    transitions.parquet    one row per (episode, step, agent), one row group per episode

Rows hold the observation, action, next observation, terminated, truncated, reward, the kinematic
record of the state the action was taken in, and ``end`` (why the agent left, on its last row).
Generation writes into a temporary sibling directory and renames it into place, so an interrupted
run never leaves a dataset that looks complete. The same command and seed give byte-identical
Parquet data; the stored episode seeds replay to the same data (``relabel``).
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import shutil
import sys
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from roadmimic import envs
from roadmimic.agents.data.drivers import DRIVERS
from roadmimic.envs import seeding
from roadmimic.envs.records import KINEMATIC_FIELDS

SCHEMA_VERSION = 1
DATA_FILE = "transitions.parquet"
META_FILE = "metadata.json"
PACKAGES = ("roadmimic", "highway-env", "libsumo", "eclipse-sumo", "pettingzoo", "gymnasium",
            "numpy", "pyarrow")
_RECORD_TYPES = {"lane_index": pa.int32(), "leader_id": pa.string(), "collided": pa.bool_(),
                 "off_road": pa.bool_()}


class DatasetError(ValueError):
    """A dataset that is missing, truncated, corrupted or does not match; names the file."""


def package_versions() -> dict[str, str]:
    out = {}
    for name in PACKAGES:
        try:
            out[name] = importlib_metadata.version(name)
        except importlib_metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def _arrow_schema(obs_size: int, action_mode: str) -> pa.Schema:
    action_type = pa.int64() if action_mode == "accel_lane" else pa.float32()
    fields = [
        pa.field("episode", pa.int32()), pa.field("step", pa.int32()),
        pa.field("agent", pa.string()), pa.field("vehicle_id", pa.string()),
        pa.field("obs", pa.list_(pa.float32(), obs_size)),
        pa.field("action", pa.list_(action_type, 2)),
        pa.field("next_obs", pa.list_(pa.float32(), obs_size)),
        pa.field("terminated", pa.bool_()), pa.field("truncated", pa.bool_()),
        pa.field("reward", pa.float64()), pa.field("end", pa.string()),
    ]
    fields += [pa.field(f, _RECORD_TYPES.get(f, pa.float64())) for f in KINEMATIC_FIELDS]
    return pa.schema(fields)


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _episode_table(rows: list[dict[str, Any]], schema: pa.Schema) -> pa.Table:
    columns = {name: [r[name] for r in rows] for name in schema.names}
    obs_size = schema.field("obs").type.list_size
    for key in ("obs", "next_obs"):
        flat = np.concatenate(columns[key]).astype(np.float32) if rows else np.zeros(0, np.float32)
        columns[key] = pa.FixedSizeListArray.from_arrays(pa.array(flat), obs_size)
    action_type = schema.field("action").type.value_type
    flat = np.concatenate(columns["action"]) if rows else np.zeros(0)
    columns["action"] = pa.FixedSizeListArray.from_arrays(
        pa.array(flat, type=action_type), 2)
    return pa.table({n: columns[n] for n in schema.names}, schema=schema)


@dataclass
class GenerateResult:
    path: Path
    metadata: dict[str, Any]


@dataclass
class _Episode:
    """One sampled episode: its Parquet row group and what the metadata summarises."""

    table: pa.Table
    speeds: list[float]  # per row, in row order (summed in order, as one process would)
    ends: list[str]
    agents: int
    expert_queries: int


class _Sampler:
    """An env and a policy that roll out episodes, in this process or in a worker."""

    def __init__(self, scenario_name: str | Path, split: str, policy: str,
                 overrides: dict[str, Any]):
        self.env = envs.make(envs.load_scenario(scenario_name, **overrides), split=split)
        self.policy = policy
        self.schema = _arrow_schema(self.env.observer.size, self.env.scenario.action_mode)

    def episode(self, task: tuple[int, int, int]) -> _Episode:
        ep, episode_seed, driver_seed = task
        env = self.env
        driver = DRIVERS[self.policy](env, seed=driver_seed)
        obs, infos = env.reset(seed=episode_seed)
        rows: list[dict[str, Any]] = []
        speeds: list[float] = []
        ends: list[str] = []
        seen: set[str] = set(env.agents)
        step = 0
        while env.agents:
            live = list(env.agents)
            actions = driver.act({a: obs[a] for a in live})
            next_obs, rewards, terms, truncs, next_infos = env.step(actions)
            for a in live:
                rec = infos[a]["record"]
                rows.append({
                    "episode": ep, "step": step, "agent": a,
                    "vehicle_id": infos[a]["vehicle_id"], "obs": obs[a],
                    "action": np.asarray(actions[a]), "next_obs": next_obs[a],
                    "terminated": bool(terms[a]), "truncated": bool(truncs[a]),
                    "reward": float(rewards[a]), "end": next_infos[a].get("end", ""),
                    **{f: rec[f] for f in KINEMATIC_FIELDS},
                })
                speeds.append(rec["speed"])
                if terms[a]:
                    ends.append(next_infos[a].get("end", "terminated"))
            seen.update(env.agents)
            obs, infos = next_obs, next_infos
            step += 1
        queries = driver.expert.queries if self.policy == "expert" else 0
        return _Episode(_episode_table(rows, self.schema), speeds, ends, len(seen), queries)

    def close(self) -> None:
        self.env.close()


_WORKER: _Sampler | None = None  # the sampler of a worker process


def _start_worker(*args: Any) -> None:
    global _WORKER
    _WORKER = _Sampler(*args)


def _worker_episode(task: tuple[int, int, int]) -> _Episode:
    return _WORKER.episode(task)


def _start_method(scenario: envs.Scenario) -> str:
    """How worker processes start: forked from this one on Linux for highway-env, which then
    starts in milliseconds with everything imported and compiled; spawned for SUMO, as libsumo
    runs one simulation per process (and elsewhere)."""
    if scenario.backend == "highway" and sys.platform.startswith("linux"):
        return "fork"
    return "spawn"


def generate(scenario_name: str | Path, *, split: str, episodes: int, seed: int, out: Path,
             policy: str = "expert", force: bool = False, workers: int = 1,
             progress: Callable[[Iterable], Iterable] | None = None,
             **overrides: Any) -> GenerateResult:
    """Roll out ``policy`` (default: the expert) for ``episodes`` episodes and write a dataset.

    ``workers > 1`` samples episodes in that many processes (``multiprocessing``, each its own
    simulator; ``_start_method``); episodes are independent and written in order, so the
    dataset is byte-identical to one process's. ``overrides`` go to ``envs.load_scenario`` (e.g.
    ``engine="stock"``).
    """
    out = Path(out)
    if out.exists() and not force:
        raise DatasetError(f"{out}: already exists; pass --force to replace it")
    if out.exists() and not (out / META_FILE).is_file():
        raise DatasetError(f"{out}: exists and is not a dataset; refusing to replace it")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    scenario = envs.load_scenario(scenario_name, **overrides)
    sampler = _Sampler(scenario_name, split, policy, overrides)
    env = sampler.env
    seeds = seeding.dataset_episode_seeds(seed, episodes)
    tasks = [(ep, seeds[ep], seeding.dataset_driver_seed(seed, ep)) for ep in range(episodes)]
    obs_size = env.observer.size
    schema = sampler.schema
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        tmp.mkdir(parents=True)
    except OSError as exc:
        raise DatasetError(f"{out}: cannot write there: {exc.strerror}") from None
    counts = {"episodes": 0, "transitions": 0, "agents": 0, "expert_queries": 0}
    ends: dict[str, int] = {}
    speed_sum = 0.0
    writer = None
    pool = None
    try:
        writer = pq.ParquetWriter(tmp / DATA_FILE, schema, compression="zstd",
                                  write_statistics=False)
        if workers == 1:
            results: Iterable[_Episode] = map(sampler.episode, tasks)
        else:
            context = multiprocessing.get_context(_start_method(scenario))
            pool = context.Pool(min(workers, episodes), initializer=_start_worker,
                                initargs=(scenario_name, split, policy, overrides))
            results = pool.imap(_worker_episode, tasks)
        # progress wraps the episode numbers, as it did before there were workers
        numbers = progress(range(episodes)) if progress else range(episodes)
        for _, result in zip(numbers, results):
            writer.write_table(result.table)
            counts["episodes"] += 1
            counts["transitions"] += result.table.num_rows
            counts["agents"] += result.agents
            counts["expert_queries"] += result.expert_queries
            for speed in result.speeds:
                speed_sum += speed
            for end in result.ends:
                ends[end] = ends.get(end, 0) + 1
        writer.close()
        if pool is not None:
            pool.close()
            pool.join()
        sampler.close()
        files = {DATA_FILE: {"sha256": _sha256(tmp / DATA_FILE),
                             "bytes": (tmp / DATA_FILE).stat().st_size}}
        meta = {
            "schema_version": SCHEMA_VERSION,
            "kind": "roadmimic.demonstrations",
            "scenario": {"name": scenario.name, "hash": scenario.hash, "file": str(scenario.file),
                         "version": scenario.splits[split]["version"],
                         "backend": scenario.backend, "action_mode": scenario.action_mode},
            "split": split,
            "policy": policy,
            "seed": seed,
            "episode_seeds": seeds,
            "counts": counts,
            "spaces": {"observation": {"shape": [obs_size], "low": float(env.observer.space.low[0]),
                                       "high": float(env.observer.space.high[0]),
                                       "features": env.observer.feature_names()},
                       "action": _space_json(env.codec.space)},
            "summary": {
                "ends": dict(sorted(ends.items())),
                "collision_rate": ends.get("collision", 0) / max(counts["agents"], 1),
                "mean_speed": speed_sum / max(counts["transitions"], 1),
            },
            "packages": package_versions(),
            "files": files,
        }
        (tmp / META_FILE).write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
        swap_into_place(tmp, out)
    except BaseException:
        if pool is not None:
            pool.terminate()
        if writer is not None:
            writer.close()
        sampler.close()
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return GenerateResult(out, meta)


def _space_json(space: Any) -> dict[str, Any]:
    if hasattr(space, "nvec"):
        return {"type": "MultiDiscrete", "nvec": [int(n) for n in space.nvec]}
    return {"type": "Box", "shape": list(space.shape), "low": space.low.tolist(),
            "high": space.high.tolist()}


def swap_into_place(tmp: Path, out: Path) -> None:
    """Rename ``tmp`` to ``out``; an existing ``out`` is removed only after the new one is there."""
    if out.exists():
        old = out.parent / f".{out.name}.old-{os.getpid()}"
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)


# --- checking and loading ---------------------------------------------------------------------

_META_KEYS = {"schema_version": int, "kind": str, "scenario": dict, "split": str, "seed": int,
              "episode_seeds": list, "counts": dict, "spaces": dict, "packages": dict,
              "files": dict, "policy": str}


def read_metadata(path: Path) -> dict[str, Any]:
    meta_file = Path(path) / META_FILE
    if not Path(path).is_dir():
        raise DatasetError(f"{path}: not a dataset directory")
    try:
        meta = json.loads(meta_file.read_text())
    except FileNotFoundError:
        raise DatasetError(f"{meta_file}: missing (not a dataset, or an unfinished one)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{meta_file}: unreadable JSON: {exc}") from None
    if not isinstance(meta, dict):
        raise DatasetError(f"{meta_file}: expected a JSON object")
    for key, kind in _META_KEYS.items():
        if not isinstance(meta.get(key), kind):
            raise DatasetError(f"{meta_file}: field {key!r} missing or not a {kind.__name__}")
    if meta["schema_version"] != SCHEMA_VERSION or meta["kind"] != "roadmimic.demonstrations":
        raise DatasetError(f"{meta_file}: schema_version {meta['schema_version']} of "
                           f"{meta['kind']!r} is not supported (expected {SCHEMA_VERSION})")
    for key in ("name", "hash", "action_mode"):
        if not isinstance(meta["scenario"].get(key), str):
            raise DatasetError(f"{meta_file}: field 'scenario.{key}' missing")
    return meta


def check(path: Path, *, scenario_hash: bool = True) -> dict[str, Any]:
    """Verify metadata, checksums, Parquet structure and counts; return the metadata."""
    path = Path(path)
    meta = read_metadata(path)
    for name, info in meta["files"].items():
        file = path / name
        if not file.is_file():
            raise DatasetError(f"{file}: missing")
        if not isinstance(info, dict) or "sha256" not in info:
            raise DatasetError(f"{path / META_FILE}: files.{name} has no sha256")
        if file.stat().st_size != info.get("bytes", file.stat().st_size):
            raise DatasetError(f"{file}: {file.stat().st_size} bytes, metadata says "
                               f"{info['bytes']} (truncated?)")
        if _sha256(file) != info["sha256"]:
            raise DatasetError(f"{file}: sha256 does not match metadata (corrupted or modified)")
    if DATA_FILE not in meta["files"]:
        raise DatasetError(f"{path / META_FILE}: files has no {DATA_FILE}")
    file = path / DATA_FILE
    try:
        parquet = pq.ParquetFile(file)
    except (pa.ArrowException, OSError) as exc:
        raise DatasetError(f"{file}: not a readable Parquet file: {exc}") from None
    obs_size = meta["spaces"]["observation"]["shape"][0]
    expected = _arrow_schema(obs_size, meta["scenario"]["action_mode"])
    if not parquet.schema_arrow.equals(expected):
        raise DatasetError(f"{file}: columns do not match schema version {SCHEMA_VERSION}")
    counts = meta["counts"]
    if parquet.metadata.num_rows != counts.get("transitions"):
        raise DatasetError(f"{file}: {parquet.metadata.num_rows} rows, metadata says "
                           f"{counts.get('transitions')}")
    if parquet.metadata.num_row_groups != counts.get("episodes"):
        raise DatasetError(f"{file}: {parquet.metadata.num_row_groups} episodes, metadata says "
                           f"{counts.get('episodes')}")
    if scenario_hash:
        scenario_of(meta, path)
    return meta


def scenario_of(meta: dict[str, Any], path: Path) -> envs.Scenario:
    """The scenario a dataset was made from (its file if still there, else the suite's by name),
    refused when its content hash no longer matches the dataset's."""
    info = meta["scenario"]
    source = info.get("file") if Path(info.get("file", "")).is_file() else info["name"]
    try:
        scenario = envs.load_scenario(source)
    except envs.ScenarioError as exc:
        raise DatasetError(f"{path / META_FILE}: its scenario no longer loads: "
                           f"{exc.problems[0]}") from None
    if scenario.hash != info["hash"]:
        raise DatasetError(f"{path / META_FILE}: made from scenario {info['name']} {info['hash']}, "
                           f"but {scenario.file} now hashes to {scenario.hash} (regenerate)")
    return scenario


@dataclass
class Demonstrations:
    """Transitions as numpy arrays (``torch.from_numpy`` works on each), plus the metadata."""

    metadata: dict[str, Any]
    episode: np.ndarray
    step: np.ndarray
    agent: np.ndarray
    obs: np.ndarray
    actions: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    rewards: np.ndarray
    records: dict[str, np.ndarray]

    def __len__(self) -> int:
        return len(self.obs)

    def as_tensors(self) -> dict[str, Any]:
        import torch

        return {k: torch.from_numpy(np.array(getattr(self, k)))
                for k in ("obs", "actions", "next_obs", "terminated", "truncated", "rewards")}


def load(path: Path, *, split: str | None = None, episodes: Iterable[int] | None = None,
         verify: bool = True) -> Demonstrations:
    """Load a dataset (checked first unless ``verify=False``), optionally some episodes only."""
    path = Path(path)
    meta = check(path) if verify else read_metadata(path)
    if split is not None and meta["split"] != split:
        raise DatasetError(f"{path}: holds split {meta['split']!r}, not {split!r}")
    parquet = pq.ParquetFile(path / DATA_FILE)
    groups = range(parquet.metadata.num_row_groups) if episodes is None else sorted(set(episodes))
    bad = [g for g in groups if not 0 <= g < parquet.metadata.num_row_groups]
    if bad:
        raise DatasetError(f"{path}: no episode {bad[0]} (have {parquet.metadata.num_row_groups})")
    table = parquet.read_row_groups(list(groups)) if groups else parquet.schema_arrow.empty_table()
    obs_size = meta["spaces"]["observation"]["shape"][0]

    def fixed(name: str, width: int) -> np.ndarray:
        col = table.column(name).combine_chunks()
        # a writable copy: Arrow buffers are read-only, and torch.from_numpy warns on those
        return np.array(col.values.to_numpy(zero_copy_only=False)).reshape(-1, width)

    return Demonstrations(
        metadata=meta,
        episode=table.column("episode").to_numpy(),
        step=table.column("step").to_numpy(),
        agent=np.asarray(table.column("agent").to_pylist(), dtype=object),
        obs=fixed("obs", obs_size), actions=fixed("action", 2),
        next_obs=fixed("next_obs", obs_size),
        terminated=table.column("terminated").to_numpy(zero_copy_only=False),
        truncated=table.column("truncated").to_numpy(zero_copy_only=False),
        rewards=table.column("reward").to_numpy(),
        records={f: table.column(f).to_numpy(zero_copy_only=False) for f in KINEMATIC_FIELDS},
    )


def relabel(path: Path, *, episodes: int | None = None) -> dict[str, float]:
    """Replay stored episodes from their stored seeds and actions, asking the expert to label every
    visited state; compare with the stored actions (DESIGN: relabelling reproduces the demo)."""
    demos = load(path)
    meta = demos.metadata
    env = envs.make(scenario_of(meta, Path(path)), split=meta["split"])
    expert = envs.expert_for(env)
    n_ep = meta["counts"]["episodes"] if episodes is None else min(episodes,
                                                                    meta["counts"]["episodes"])
    exact = total = 0
    max_abs = 0.0
    try:
        for ep in range(n_ep):
            rows = np.nonzero(demos.episode == ep)[0]
            by_step: dict[int, dict[str, np.ndarray]] = {}
            for r in rows:
                by_step.setdefault(int(demos.step[r]), {})[demos.agent[r]] = demos.actions[r]
            env.reset(seed=meta["episode_seeds"][ep])
            for step in sorted(by_step):
                stored = by_step[step]
                if set(stored) != set(env.agents):
                    raise DatasetError(f"{path}: replay of episode {ep} diverged at step {step} "
                                       f"(agents {sorted(env.agents)} vs stored {sorted(stored)})")
                labels = expert.label(list(stored))
                for agent, action in stored.items():
                    diff = np.abs(labels[agent].astype(np.float64) - action.astype(np.float64))
                    exact += bool(np.all(diff == 0))
                    max_abs = max(max_abs, float(diff.max()))
                    total += 1
                env.step(stored)
    finally:
        env.close()
    return {"states": total, "exact": exact / max(total, 1), "max_abs_diff": max_abs}
