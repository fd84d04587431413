"""Demonstration datasets: generation, the on-disk format, checking and loading.

A dataset is a directory (docs/architecture.md#file-formats)::

    metadata.json          schema version, scenario name + content hash, split, seeds, counts,
                           spaces, package versions, sha256 of every data file
    transitions.parquet    one row per (episode, step, agent), one row group per episode

Rows hold the observation, action, next observation, terminated, truncated, reward, the kinematic
record of the state the action was taken in, and ``end`` (why the agent left, on its last row).
Generation writes into a temporary sibling directory and renames it into place
(``core.outputs.replacing``), so an interrupted run never leaves a dataset that looks complete, and
``force`` replaces only another dataset. The same command and seed give byte-identical Parquet
data; the stored episode seeds replay to the same data (``relabel``).

A dataset may come from a stranger, so ``check`` trusts nothing: the metadata is checked against
``METADATA`` and against its scenario (name, hash, spaces), the files against their checksums, and
the data itself — finite observations, actions inside the action space — because checksums that
match prove only that whoever wrote the metadata also wrote the data.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import multiprocessing
import os
import re
import sys
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from gymnasium import spaces as gym_spaces

from roadmimic import envs
from roadmimic.core import outputs, seeding
from roadmimic.core.userinput import (
    MAX_FILE_BYTES,
    Field,
    InputError,
    Problem,
    Validator,
    name_field,
    read_json,
)
from roadmimic.data.drivers import DRIVERS
from roadmimic.data.space_schema import SPACE, space_from_json, space_to_json
from roadmimic.envs.actions import ActionCodec
from roadmimic.envs.observation import ObservationBuilder
from roadmimic.envs.records import KINEMATIC_FIELDS, RECORD_RANGES

SCHEMA_VERSION = 1
DATA_FILE = "transitions.parquet"
META_FILE = "metadata.json"
# the marker core.outputs knows a dataset by, so --force replaces only a dataset
outputs.register_kind("dataset", META_FILE, {"kind": "roadmimic.demonstrations"})
PACKAGES = ("roadmimic", "highway-env", "libsumo", "eclipse-sumo", "pettingzoo", "gymnasium",
            "numpy", "pyarrow")
_RECORD_TYPES = {"lane_index": pa.int32(), "leader_id": pa.string(), "collided": pa.bool_(),
                 "off_road": pa.bool_()}


class DatasetError(InputError):
    """A dataset that is missing, truncated, corrupted or does not match; names the file."""


_COUNT = Field(int, min=0, max=2**62)
# metadata.json (docs/architecture.md#file-formats)
METADATA: dict[str, Field] = {
    "schema_version": Field(int, "format version", required=True, choices=(SCHEMA_VERSION,)),
    "kind": Field(str, "what the directory is", required=True,
                  choices=("roadmimic.demonstrations",)),
    "scenario": Field(dict, "the scenario the data comes from", required=True, schema={
        "name": name_field("scenario name", required=True),
        "hash": Field(str, "content hash", required=True, pattern=re.compile(r"[0-9a-f]{16}"),
                      rule="16 hexadecimal digits"),
        "file": Field(str, "scenario file when generated"),
        "yaml": Field(str, "the scenario itself: the file's text (overrides merged)",
                      max_length=MAX_FILE_BYTES),
        "version": Field(int, "scenario version", min=1),
        "base": Field(str, "where the scenario's own network (road.net_file) is found",
                      max_length=4096),
        "backend": Field(str, "simulator", choices=envs.scenario.BACKENDS),
        "action_mode": Field(str, "action mode", required=True,
                             choices=envs.scenario.ACTION_MODES),
    }),
    "split": name_field("split", required=True),
    "policy": Field(str, "who drove (tracks: imported, data/tracks.py)", required=True,
                    choices=(*DRIVERS, "tracks")),
    "seed": Field(int, "dataset seed", required=True, min=0, max=seeding.SEED_LIMIT),
    "episode_seeds": Field(list, "env seed per episode", required=True,
                           items=Field(int, min=0, max=seeding.SEED_LIMIT, required=True)),
    "counts": Field(dict, "sizes", required=True, schema={
        key: dataclasses.replace(_COUNT, required=True)
        for key in ("episodes", "transitions", "agents", "expert_queries")}),
    "spaces": Field(dict, "observation and action spaces", required=True, schema={
        "observation": Field(dict, "observation space", required=True, schema={
            "shape": Field(list, "shape", required=True, length=1,
                           items=Field(int, min=1, max=100_000)),
            "low": Field((int, float), "lower bound"), "high": Field((int, float), "upper bound"),
            "features": Field(list, "feature names", items=Field(str, max_length=100),
                              max_items=100_000)}),
        "action": Field(dict, "action space", required=True, schema=SPACE)}),
    "summary": Field(dict, "what the data shows"),
    "packages": Field(dict, "package versions", values=Field(str, max_length=200)),
    "files": Field(dict, "data files", required=True,
                   keys=Field(str, choices=(DATA_FILE,)), values=Field(dict, required=True, schema={
                       "sha256": Field(str, required=True, pattern=re.compile(r"[0-9a-f]{64}"),
                                       rule="64 hexadecimal digits"),
                       "bytes": dataclasses.replace(_COUNT, required=True)})),
}


def package_versions() -> dict[str, str]:
    out = {}
    for name in PACKAGES:
        try:
            out[name] = importlib_metadata.version(name)
        except importlib_metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def arrow_schema(obs_size: int, action_mode: str) -> pa.Schema:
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


def episode_table(rows: list[dict[str, Any]], schema: pa.Schema) -> pa.Table:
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


class EpisodeSampler:
    """An env and a policy that roll out episodes, in this process or in a worker."""

    def __init__(self, scenario: str | Path | envs.Scenario, split: str, policy: str,
                 overrides: dict[str, Any]):
        if not isinstance(scenario, envs.Scenario):
            scenario = envs.load_scenario(scenario, **overrides)
        self.env = envs.make(scenario, split=split)
        self.policy = policy
        self.schema = arrow_schema(self.env.observer.size, self.env.scenario.action_mode)

    def episode(self, task: tuple[int, int, int],
                watch: Callable[[envs.RoadmimicEnv], None] | None = None) -> _Episode:
        """One episode; ``watch(env)`` sees the env after the reset and after every step."""
        ep, episode_seed, driver_seed = task
        env = self.env
        driver = DRIVERS[self.policy](env, seed=driver_seed)
        obs, infos = env.reset(seed=episode_seed)
        if watch:
            watch(env)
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
            if watch:
                watch(env)
        queries = driver.expert.queries if self.policy == "expert" else 0
        return _Episode(episode_table(rows, self.schema), speeds, ends, len(seen), queries)

    def close(self) -> None:
        self.env.close()


_WORKER: EpisodeSampler | None = None  # the sampler of a worker process


def _start_worker(parent: int, *args: Any) -> None:
    global _WORKER
    outputs.die_with_parent(parent)
    _WORKER = EpisodeSampler(*args)


def _worker_episode(task: tuple[int, int, int]) -> _Episode:
    return _WORKER.episode(task)


def _start_method(scenario: envs.Scenario) -> str:
    """How worker processes start: forked from this one on Linux for highway-env, which then
    starts in milliseconds with everything imported and compiled; spawned for SUMO, as libsumo
    runs one simulation per process (and elsewhere); each backend says which
    (``envs.backends.Backend.start_method``)."""
    return envs.backends.start_method(scenario.backend, sys.platform)


def generate(scenario_name: str | Path, *, split: str, episodes: int, seed: int, out: Path,
             policy: str = "expert", force: bool = False, workers: int = 1,
             progress: Callable[[Iterable], Iterable] | None = None,
             max_failure: float | None = None, **overrides: Any) -> GenerateResult:
    """Roll out ``policy`` (default: the expert) for ``episodes`` episodes and write a dataset.

    ``workers > 1`` samples episodes in that many processes (``multiprocessing``, each its own
    simulator; ``_start_method``); episodes are independent and written in order, so the
    dataset is byte-identical to one process's. ``overrides`` go to ``envs.load_scenario`` (e.g.
    ``engine="stock"``). With ``max_failure`` (``EXPERT_FAILURE_LIMIT`` on the command line) an
    expert whose agents crash or leave the road more often than that share is refused, naming the
    scenario field to change, and nothing is written.
    """
    out = Path(out)
    outputs.check_output(out, kind="dataset", force=force,
                         inputs=[Path(scenario_name)] if Path(scenario_name).exists() else [])
    if workers < 1:
        raise DatasetError(Problem(f"must be >= 1, got {workers}", "workers"))
    scenario = envs.load_scenario(scenario_name, **overrides)
    sampler = EpisodeSampler(scenario_name, split, policy, overrides)
    env = sampler.env
    seeds = seeding.dataset_episode_seeds(seed, episodes)
    tasks = [(ep, seeds[ep], seeding.dataset_driver_seed(seed, ep)) for ep in range(episodes)]
    schema = sampler.schema
    counts = {"episodes": 0, "transitions": 0, "agents": 0, "expert_queries": 0}
    ends: dict[str, int] = {}
    speed_sum = 0.0
    writer = None
    pool = None
    try:
        with outputs.replacing(out, directory=True) as tmp:
            writer = pq.ParquetWriter(tmp / DATA_FILE, schema, compression="zstd",
                                      write_statistics=False)
            if workers == 1:
                results: Iterable[_Episode] = map(sampler.episode, tasks)
            else:
                context = multiprocessing.get_context(_start_method(scenario))
                pool = context.Pool(min(workers, episodes), initializer=_start_worker,
                                    initargs=(os.getpid(), scenario_name, split, policy,
                                              overrides))
                results = pool.imap(_worker_episode, tasks)
            # progress wraps the episode numbers, whichever worker made each episode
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
            summary = {
                "ends": dict(sorted(ends.items())),
                "collision_rate": ends.get("collision", 0) / max(counts["agents"], 1),
                "off_road_rate": ends.get("off_road", 0) / max(counts["agents"], 1),
                "mean_speed": speed_sum / max(counts["transitions"], 1),
            }
            if max_failure is not None and policy == "expert":
                _refuse_failing_expert(scenario, split, summary, counts, max_failure)
            meta = _write_metadata(tmp, scenario, split, policy, seed, seeds, counts, summary,
                                   env.observer, env.codec)
    except BaseException:
        if pool is not None:
            pool.terminate()
        if writer is not None:
            writer.close()
        raise
    finally:
        sampler.close()
    return GenerateResult(out, meta)


def _write_metadata(tmp: Path, scenario: envs.Scenario, split: str, policy: str, seed: int,
                    episode_seeds: list[int], counts: dict[str, int], summary: dict[str, Any],
                    observer: ObservationBuilder, codec: ActionCodec) -> dict[str, Any]:
    """``metadata.json`` for the data file written in ``tmp``; returns it."""
    files = {DATA_FILE: {"sha256": _sha256(tmp / DATA_FILE),
                         "bytes": (tmp / DATA_FILE).stat().st_size}}
    meta = {
        "schema_version": SCHEMA_VERSION,
        "kind": "roadmimic.demonstrations",
        "scenario": {"name": scenario.name, "hash": scenario.hash,
                     "file": str(scenario.file), "yaml": scenario.text,
                     "version": scenario.splits[split]["version"],
                     "backend": scenario.backend, "action_mode": scenario.action_mode},
        "split": split,
        "policy": policy,
        "seed": seed,
        "episode_seeds": episode_seeds,
        "counts": counts,
        "spaces": {"observation": {"shape": [observer.size],
                                   "low": float(observer.space.low[0]),
                                   "high": float(observer.space.high[0]),
                                   "features": observer.feature_names()},
                   "action": space_to_json(codec.space)},
        "summary": summary,
        "packages": package_versions(),
        "files": files,
    }
    if scenario.config(split)["road"]["type"] == "net":
        meta["scenario"]["base"] = str(Path(scenario.base or ".").resolve())
    (tmp / META_FILE).write_text(json.dumps(meta, indent=2, sort_keys=True, allow_nan=False)
                                 + "\n")
    return meta


def write_tables(out: Path, tables: list[pa.Table], scenario: envs.Scenario, split: str, *,
                 policy: str, agents: int, summary: dict[str, Any],
                 observer: ObservationBuilder, codec: ActionCodec) -> dict[str, Any]:
    """A dataset of episodes made elsewhere (``episode_table`` each, e.g. imported tracks),
    written as ``generate`` writes one; the caller checked ``out``. Returns the metadata."""
    with outputs.replacing(Path(out), directory=True) as tmp:
        schema = arrow_schema(observer.size, scenario.action_mode)
        with pq.ParquetWriter(tmp / DATA_FILE, schema, compression="zstd",
                              write_statistics=False) as writer:
            for table in tables:
                writer.write_table(table)
        counts = {"episodes": len(tables), "transitions": sum(t.num_rows for t in tables),
                  "agents": agents, "expert_queries": 0}
        return _write_metadata(tmp, scenario, split, policy, 0, [], counts, summary, observer,
                               codec)


EXPERT_FAILURE_LIMIT = 0.10
"""The largest share of the expert's agents that may crash or leave the road in demonstrations
that ``roadmimic demos generate`` writes: an expert that fails more teaches failing. Measured on
the suite (seed 0): 0 on every split but highway/dense, where 6 of 160 agents crash (3.75%, 20
episodes; 2 of 40 in 5); the issue-15 expert that weaved off a three-lane road failed 54%."""


def _refuse_failing_expert(scenario: envs.Scenario, split: str, summary: dict[str, Any],
                           counts: dict[str, int], limit: float) -> None:
    """``DatasetError`` naming the scenario field to change when the expert failed more than
    ``limit`` (``generate``'s ``max_failure``): the policy step or the action mode when it left the
    road, its time gap when it crashed."""
    crashes = summary["ends"].get("collision", 0)
    off_road = summary["ends"].get("off_road", 0)
    agents = max(counts["agents"], 1)
    if (crashes + off_road) / agents <= limit:
        return
    cfg = scenario.config(split)
    what = (f"the expert crashed with {crashes} and left the road with {off_road} of "
            f"{counts['agents']} agents ({(crashes + off_road) / agents:.0%}, more than the "
            f"{limit:.0%} allowed): ")
    steer = cfg["action"]["mode"] == "accel_steer"
    if off_road >= crashes and steer and cfg["timing"]["policy_step"] > cfg["timing"]["sim_step"]:
        field = "timing.policy_step"
        what += (f"steering held for {cfg['timing']['policy_step']:g} s does not keep it on this "
                 f"road; try a shorter policy step (down to timing.sim_step, "
                 f"{cfg['timing']['sim_step']:g} s) or a larger action.steer_max (now "
                 f"{cfg['action']['steer_max']:g} rad) for tighter curves")
    elif off_road >= crashes and steer:
        field = "action.steer_max"
        what += (f"steering of at most {cfg['action']['steer_max']:g} rad does not take this "
                 "road's curves; allow more, or use action.mode accel_lane")
    elif off_road >= crashes:
        field = "road"
        what += "its lane keeping does not hold on this road"
    else:
        field = "expert.time_gap"
        what += (f"give it a longer time gap (now {cfg['expert']['time_gap']:g} s) or lighter "
                 "traffic (traffic.vehicles)")
    prefix = "" if split == "train" else f"splits.{split}."
    raise DatasetError(Problem(what, prefix + field, str(scenario.file)))


# --- checking and loading ---------------------------------------------------------------------

def read_metadata(path: Path) -> dict[str, Any]:
    """``metadata.json`` of a dataset directory, checked against ``METADATA``."""
    meta_file = Path(path) / META_FILE
    if not Path(path).is_dir():
        raise DatasetError(Problem("not a dataset directory", where=str(path)))
    if not meta_file.exists():
        raise DatasetError(Problem("missing (not a dataset, or an unfinished one)",
                                   where=str(meta_file)))
    meta = read_json(meta_file, error=DatasetError)
    v = Validator(str(meta_file))
    v.mapping(meta, METADATA)
    v.raise_problems(DatasetError)
    seeds = 0 if meta["policy"] == "tracks" else meta["counts"]["episodes"]  # tracks: none
    if len(meta["episode_seeds"]) != seeds:
        raise DatasetError(Problem(f"{len(meta['episode_seeds'])} seeds for "
                                   f"{meta['counts']['episodes']} episodes", "episode_seeds",
                                   str(meta_file)))
    if DATA_FILE not in meta["files"]:
        raise DatasetError(Problem(f"has no {DATA_FILE}", "files", str(meta_file)))
    return meta


def check(path: Path) -> dict[str, Any]:
    """Verify the metadata, its scenario, the checksums, the Parquet structure and counts, and the
    data (module docstring); return the metadata."""
    path = Path(path)
    meta = read_metadata(path)
    scenario_of(meta, path)
    file = path / DATA_FILE
    info = meta["files"][DATA_FILE]
    if not file.is_file() or file.is_symlink():
        raise DatasetError(Problem("missing (or not a regular file)", where=str(file)))
    if file.stat().st_size != info["bytes"]:
        raise DatasetError(Problem(f"{file.stat().st_size} bytes, metadata says "
                                   f"{info['bytes']} (truncated?)", where=str(file)))
    if _sha256(file) != info["sha256"]:
        raise DatasetError(Problem("sha256 does not match metadata (corrupted or modified)",
                                   where=str(file)))
    try:
        parquet = pq.ParquetFile(file)
    except (pa.ArrowException, OSError) as exc:
        raise DatasetError(Problem(f"not a readable Parquet file: {exc}", where=str(file))
                           ) from None
    obs_size = meta["spaces"]["observation"]["shape"][0]
    expected = arrow_schema(obs_size, meta["scenario"]["action_mode"])
    if not parquet.schema_arrow.equals(expected):
        raise DatasetError(Problem(f"columns do not match schema version {SCHEMA_VERSION}",
                                   where=str(file)))
    counts = meta["counts"]
    if parquet.metadata.num_rows != counts["transitions"]:
        raise DatasetError(Problem(f"{parquet.metadata.num_rows} rows, metadata says "
                                   f"{counts['transitions']}", where=str(file)))
    if parquet.metadata.num_row_groups != counts["episodes"]:
        raise DatasetError(Problem(f"{parquet.metadata.num_row_groups} episodes, metadata says "
                                   f"{counts['episodes']}", where=str(file)))
    _check_values(parquet, meta, file)
    return meta


def _check_values(parquet: pq.ParquetFile, meta: dict[str, Any], file: Path) -> None:
    """Finite observations and rewards, actions inside the action space, kinematic records a
    vehicle can have (``envs.records.RECORD_RANGES``), episode numbers that match the row
    groups."""
    space = space_from_json(meta["spaces"]["action"], "spaces.action")
    for group in range(parquet.metadata.num_row_groups):
        table = parquet.read_row_group(group, columns=["episode", "obs", "next_obs", "action",
                                                       "reward", *RECORD_RANGES])
        where = f"{file}: episode {group}"
        if not np.all(table.column("episode").to_numpy() == group):
            raise DatasetError(Problem("rows of another episode in its row group", "episode",
                                       where))
        for name in ("obs", "next_obs", "reward"):
            col = table.column(name).combine_chunks()
            values = col.values.to_numpy(zero_copy_only=False) if name != "reward" \
                else col.to_numpy(zero_copy_only=False)
            if not np.all(np.isfinite(values)):
                raise DatasetError(Problem("holds NaN or infinite values", name, where))
        for name, (low, high) in RECORD_RANGES.items():
            values = table.column(name).to_numpy(zero_copy_only=False)
            outside = np.flatnonzero(~((values >= low) & (values <= high)))  # NaN is outside
            if len(outside):
                raise DatasetError(Problem(f"{values[outside[0]]!r} is outside [{low:g}, {high:g}]",
                                           name, f"{where}, row {outside[0]}"))
        actions = np.asarray(table.column("action").combine_chunks().values.to_numpy(
            zero_copy_only=False)).reshape(-1, 2)
        if isinstance(space, gym_spaces.MultiDiscrete):
            inside = np.all((actions >= 0) & (actions < space.nvec), axis=1)
        else:  # a Box: NaN fails both comparisons
            inside = np.all((actions >= space.low) & (actions <= space.high), axis=1)
        if not np.all(inside):
            bad = actions[np.flatnonzero(~inside)[0]]
            raise DatasetError(Problem(f"{bad.tolist()} is not in {space}", "action", where))


def scenario_of(meta: dict[str, Any], path: Path) -> envs.Scenario:
    """The scenario a dataset was made from — the copy it carries (``scenario.yaml``), so that a
    dataset works from any directory and after its file moved or changed; for a dataset made
    before it carried one, its file if still there, else the suite's by name — refused when its
    name, content hash or spaces do not match the dataset's."""
    info = meta["scenario"]
    meta_file = str(Path(path) / META_FILE)
    try:
        if info.get("yaml"):
            # an own network (road.net_file) is found where the scenario file found it
            scenario = envs.scenario_from_text(info["yaml"], f"{meta_file}: scenario.yaml",
                                               base=Path(info.get("base") or path))
        else:
            source = info.get("file") if info.get("file") and Path(info["file"]).is_file() \
                else info["name"]
            scenario = envs.load_scenario(source)
    except envs.ScenarioError as exc:
        raise DatasetError(Problem(f"its scenario no longer loads: {exc.problems[0]}",
                                   "scenario", meta_file)) from None
    if scenario.name != info["name"]:
        raise DatasetError(Problem(f"says {info['name']!r}, but {scenario.file} is scenario "
                                   f"{scenario.name!r}", "scenario.name", meta_file))
    if scenario.hash != info["hash"]:
        raise DatasetError(Problem(f"made from scenario {info['name']} {info['hash']}, but "
                                   f"{scenario.file} now hashes to {scenario.hash} (regenerate)",
                                   "scenario.hash", meta_file))
    if meta["split"] not in scenario.splits:
        raise DatasetError(Problem(f"scenario {scenario.name} has no split {meta['split']!r}",
                                   "split", meta_file))
    cfg = scenario.config(meta["split"])
    codec = ActionCodec(cfg["action"])
    observer = ObservationBuilder(cfg["observation"], codec.accel_range)
    if info["action_mode"] != scenario.action_mode:
        raise DatasetError(Problem(f"{info['action_mode']!r}, but scenario {scenario.name} acts "
                                   f"in {scenario.action_mode!r}", "scenario.action_mode",
                                   meta_file))
    if meta["spaces"]["observation"]["shape"] != [observer.size]:
        raise DatasetError(Problem(f"{meta['spaces']['observation']['shape']}, but scenario "
                                   f"{scenario.name} observes {observer.size} features",
                                   "spaces.observation.shape", meta_file))
    if meta["spaces"]["action"] != space_to_json(codec.space):
        raise DatasetError(Problem(f"not scenario {scenario.name}'s {codec.space}",
                                   "spaces.action", meta_file))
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
    visited state; compare with the stored actions (the expert's labels should reproduce them)."""
    demos = load(path)
    meta = demos.metadata
    if meta["policy"] == "tracks":
        raise DatasetError(Problem("imported tracks have no seeds to replay", "policy",
                                   str(Path(path) / META_FILE)))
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
