"""Vehicle tracks in and out, in the layout of the highD dataset's files (Krajewski et al. 2018).

A *recording* is a pair of CSV files, as highD ships them: ``NN_tracks.csv``, one row per vehicle
per frame, and ``NN_recordingMeta.csv``, one row. Columns read (others are ignored):

``NN_tracks.csv``: ``frame`` (int), ``id`` (int), ``x``, ``y`` (the bounding box's upper-left
corner [m], image frame: x along the road, y *down*), ``width`` (the box along x: the vehicle's
length [m]), ``height`` (across: its width), ``xVelocity``, ``yVelocity`` [m/s],
``xAcceleration``, ``yAcceleration`` [m/s²], ``laneId``.
``NN_recordingMeta.csv``: ``frameRate`` [Hz] and ``lowerLaneMarkings`` (the lane markings' y
[m], ``;``-separated, top to bottom).

Every value is checked before it is used, and a bad one is one line naming the file, the row
and the column (``TRACK_RANGES``): ``frame`` and ``id`` whole numbers in [0, 10^9], ``laneId``
a whole number in [-1, 100], ``x`` and ``y`` within 100 km, the velocities within 100 m/s,
the accelerations within 50 m/s², ``width`` in (0, 50) m and ``height`` in (0, 10) m; a kept
vehicle's centre at most ``ROAD_MARGIN`` (5 m) outside the outer lane markings; a recording at
most ``MAX_RECORDING_SECONDS`` (an hour) from its first frame to its last; at most
``MAX_ROWS`` rows, ``MAX_LINE_CHARS`` characters a line, 4 GB a file; 2 to 33 lane markings.
The files must be regular files (a FIFO or a device is refused, never waited on), and the meta
file, found by its name, is not followed as a symbolic link.

Only the lower carriageway is read, driving in +x, as highD's lower half drives: its lanes lie
between the markings (which, not ``laneId``, place a vehicle in its lane); vehicles driving in -x
are left out and counted. highway-env's frame is the same (x along the road,
y down, lane ids growing to the right), so a straight ``highway`` scenario's vehicles are written
as they are.

``write`` re-simulates a dataset's episodes (same seeds: the same bytes, checked row by row) and
writes every vehicle of each, background traffic too, as one recording per episode, one frame per
policy step. ``read`` turns recordings into a dataset of the scenario given: every vehicle a
demonstrator, its observation built from the other tracks by the scenario's own
``ObservationBuilder`` at each policy step (tracks are interpolated linearly in time when the frame
rate is not a multiple of the policy rate), and its actions *inferred from the kinematics*
(``infer_actions``): the acceleration bin nearest to Δv/Δt over the step, and a lane change at
the step its lateral motion towards the new lane begins. GAIfO uses only the observations;
the other methods learn from the inferred actions. A vehicle's last frame is only a next
observation; it leaves truncated. Rewards are not recorded (0).
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import os
from array import array
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from roadmimic import envs
from roadmimic.core import outputs, seeding, userinput
from roadmimic.core.userinput import MAX_FILE_BYTES, Problem
from roadmimic.data import datasets
from roadmimic.envs.actions import ActionCodec
from roadmimic.envs.observation import ObservationBuilder, Snapshot
from roadmimic.envs.records import KINEMATIC_FIELDS, RECORD_RANGES, KinematicRecord

TRACK_COLUMNS = ("frame", "id", "x", "y", "width", "height", "xVelocity", "yVelocity",
                 "xAcceleration", "yAcceleration", "laneId")
META_COLUMNS = ("id", "frameRate", "lowerLaneMarkings")
MARKER = "roadmimic-export.json"
outputs.register_kind("export", MARKER, {"kind": None})  # every export format's (data/export.py)
ON_LANE_MARGIN = 1.0  # [m] highway-env's Road.neighbour_vehicles: on a lane within 1 m of it
LATERAL_START = 0.1  # [m/s] lateral speed at which a lane change counts as begun
MAX_RECORDINGS = 1000
MAX_ROWS = 50_000_000  # rows of a track file, and transitions made of one
MAX_TRACK_BYTES = 4 * 10**9
MAX_LINE_CHARS = 10_000  # a highD row is some 250 characters; an endless line is refused
MAX_META_ROWS = 1000  # a recording's meta has one row: the first past this are not read
MAX_MARKINGS = 33  # lane markings: 32 lanes, four times any carriageway built
# One hour: highD's recordings last about 17 minutes each; past this a gap between frames
# would be stepped through policy step by policy step.
MAX_RECORDING_SECONDS = 3600.0
# Ranges of the track columns, (low, high, whole number). Positions: 100 km, far past any
# recorded stretch (highD's are 420 m); speeds: 100 m/s (360 km/h); accelerations: 50 m/s^2
# (5 g, past any tyre's grip); ids and frames: whole numbers within 10^9, exact as float64
# and as int64 (highD's ids and frames are below 10^5).
MAX_POSITION = RECORD_RANGES["x"][1]
MAX_SPEED = RECORD_RANGES["speed"][1]
MAX_ACCELERATION = 50.0
MAX_ID = 10**9
MAX_FRAME = 10**9
TRACK_RANGES = {
    "frame": (0, MAX_FRAME, True), "id": (0, MAX_ID, True),
    "x": (-MAX_POSITION, MAX_POSITION, False), "y": (-MAX_POSITION, MAX_POSITION, False),
    "xVelocity": (-MAX_SPEED, MAX_SPEED, False), "yVelocity": (-MAX_SPEED, MAX_SPEED, False),
    "xAcceleration": (-MAX_ACCELERATION, MAX_ACCELERATION, False),
    "yAcceleration": (-MAX_ACCELERATION, MAX_ACCELERATION, False),
    "laneId": (-1, 100, True),  # highD numbers lanes from 1; 0 and -1 for none
}
UNITS = {"x": "m", "y": "m", "xVelocity": "m/s", "yVelocity": "m/s", "xAcceleration": "m/s^2",
         "yAcceleration": "m/s^2"}
# A vehicle's centre farther than this outside the outer lane markings is not on the road
# (highD's shoulders are about 2.5 m wide; half a lane more for a box straddling the marking)
ROAD_MARGIN = 5.0
OBSERVE_GROUP = 32  # vehicles observed together (``_observe``)
# Vehicles within one perception window at once: 2 x 301 m (the largest radius, 300 m, and
# a metre) of 8 lanes packed bumper to bumper with 2.5-m gaps hold under 2000.
MAX_NEARBY = 2000


class TracksError(datasets.DatasetError):
    """A track file that cannot be read as the layout above; names the file and column."""


def _refuse_unless_straight(scenario: envs.Scenario, what: str) -> None:
    if scenario.backend != "highway" or scenario.config()["road"]["type"] != "highway":
        raise TracksError(Problem(
            f"{what} needs a straight highway-env road (backend highway, road.type highway); "
            f"scenario {scenario.name} is a {scenario.backend} "
            f"{scenario.config()['road']['type']}", "scenario"))


# --- out --------------------------------------------------------------------------------------

def write(path: Path, out: Path, *, force: bool = False) -> dict[str, Any]:
    """Recordings of every vehicle of dataset ``path``'s episodes into directory ``out``."""
    path, out = Path(path), Path(out)
    outputs.check_output(out, kind="export", force=force, inputs=[path])
    meta = datasets.check(path)
    scenario = datasets.scenario_of(meta, path)
    _refuse_unless_straight(scenario, "a highD export")
    if meta["policy"] == "tracks":
        raise TracksError(Problem("an imported dataset has no seeds to re-simulate", "policy"))
    demos = datasets.load(path)
    sampler = datasets.EpisodeSampler(scenario, meta["split"], meta["policy"], {})
    cfg = scenario.config(meta["split"])
    rate = 1.0 / float(cfg["timing"]["policy_step"])
    lanes = int(cfg["road"]["lanes"])
    markings = [4.0 * i - 2.0 for i in range(lanes + 1)]  # highway-env: lane i centred at 4 i
    ids: list[dict[str, int]] = []
    try:
        with outputs.replacing(out, directory=True) as tmp:
            for ep, episode_seed in enumerate(meta["episode_seeds"]):
                frames: list[list[list[Any]]] = []
                number: dict[str, int] = {}
                episode = sampler.episode(
                    (ep, episode_seed, seeding.dataset_driver_seed(meta["seed"], ep)),
                    watch=lambda env, frames=frames, number=number: frames.append(
                        _frame(env, number, markings)))
                stored = demos.obs[demos.episode == ep]
                made = np.stack(episode.table.column("obs").to_numpy(zero_copy_only=False))
                if made.shape != stored.shape or not np.array_equal(made, stored):
                    raise TracksError(Problem(f"episode {ep} does not re-simulate to the stored "
                                              "rows (made by other code?)", "episode_seeds"))
                stem = f"{ep + 1:02d}"
                _write_csv(tmp / f"{stem}_tracks.csv", TRACK_COLUMNS,
                           sorted((row for f, rows in enumerate(frames) for row in
                                   ([f, *r] for r in rows)), key=lambda r: (r[1], r[0])))
                _write_csv(tmp / f"{stem}_recordingMeta.csv", META_COLUMNS,
                           [[ep + 1, rate, ";".join(f"{m:.2f}" for m in markings)]])
                ids.append(number)
            (tmp / MARKER).write_text(json.dumps(
                {"kind": "roadmimic.highd", "ids": ids, "source": meta}, indent=2,
                sort_keys=True) + "\n")
    finally:
        sampler.close()
    return {"recordings": len(ids), "vehicles": sum(len(n) for n in ids)}


def _frame(env: envs.RoadmimicEnv, number: dict[str, int], markings: list[float]
           ) -> list[list[Any]]:
    """One frame's rows (without the frame number): every vehicle on the road, in road order,
    with its velocity and acceleration along its heading (highway-env's ``velocity``)."""
    rows = []
    for v in env.backend.road.vehicles:
        vid = number.setdefault(v.roadmimic_id, len(number) + 1)
        x, y = float(v.position[0]), float(v.position[1])
        c, s = math.cos(v.heading), math.sin(v.heading)
        a = float(v.action["acceleration"]) if getattr(v, "action", None) else 0.0
        lane = int(np.clip(np.searchsorted(markings, y), 1, len(markings) - 1))
        rows.append([vid, x - v.LENGTH / 2, y - v.WIDTH / 2, float(v.LENGTH), float(v.WIDTH),
                     v.speed * c, v.speed * s, a * c, a * s, lane])
    return rows


def _write_csv(file: Path, columns: tuple[str, ...], rows: list[list[Any]]) -> None:
    with file.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(columns)
        writer.writerows([repr(v) if isinstance(v, float) else v for v in row] for row in rows)


# --- in ---------------------------------------------------------------------------------------

def read(files: list[Path], scenario_name: str | Path, *, split: str, out: Path,
         force: bool = False) -> dict[str, Any]:
    """A dataset of scenario ``scenario_name`` from recordings (``NN_tracks.csv`` files, each
    with its ``NN_recordingMeta.csv`` beside it), one episode per recording."""
    out = Path(out)
    files = [Path(f) for f in files]
    if not files or len(files) > MAX_RECORDINGS:
        raise TracksError(Problem(f"give 1 to {MAX_RECORDINGS} track files", "tracks"))
    outputs.check_output(out, kind="dataset", force=force, inputs=files)
    scenario = envs.load_scenario(scenario_name)
    _refuse_unless_straight(scenario, "a highD import")
    if split not in scenario.splits:
        raise TracksError(Problem(f"scenario {scenario.name} has no split {split!r}", "split"))
    cfg = scenario.config(split)
    if cfg["action"]["mode"] != "accel_lane":
        raise TracksError(Problem("tracks infer accel_lane actions; the scenario acts in "
                                  f"{cfg['action']['mode']!r}", "action.mode"))
    codec = ActionCodec(cfg["action"])
    observer = ObservationBuilder(cfg["observation"], codec.accel_range)
    dt = float(cfg["timing"]["policy_step"])
    schema = datasets.arrow_schema(observer.size, "accel_lane")
    tables, agents, speeds, upper = [], 0, [], 0
    for ep, file in enumerate(files):
        rate, markings = _read_meta(file)
        tracks, left_out = _read_tracks(file, rate, markings)
        upper += left_out
        rows = _episode_rows(ep, tracks, rate, markings, dt, observer, codec, file)
        agents += len({r["vehicle_id"] for r in rows})
        speeds += [r["speed"] for r in rows]
        tables.append(datasets.episode_table(rows, schema))
    summary = {"ends": {"left": agents}, "collision_rate": 0.0, "off_road_rate": 0.0,
               "mean_speed": float(np.mean(speeds)) if speeds else 0.0,
               "tracks": [str(f) for f in files], "actions": "inferred from the kinematics",
               "upper_carriageway_left_out": upper}
    datasets.write_tables(out, tables, scenario, split, policy="tracks", agents=agents,
                          summary=summary, observer=observer, codec=codec)
    return {"episodes": len(tables), "transitions": sum(t.num_rows for t in tables),
            "agents": agents, "upper_carriageway_left_out": upper}


def _read_meta(tracks: Path) -> tuple[float, np.ndarray]:
    file = tracks.with_name(tracks.name.replace("_tracks.csv", "_recordingMeta.csv"))
    if file == tracks or not os.path.lexists(file):
        raise TracksError(Problem("no NN_recordingMeta.csv beside it (frameRate, "
                                  "lowerLaneMarkings)", where=str(tracks)))
    rows = _csv_rows(file, ("frameRate", "lowerLaneMarkings"))
    if len(rows) != 1:
        raise TracksError(Problem(f"{len(rows)} rows; expected 1", where=str(file)))
    rate = _number(rows[0]["frameRate"], "frameRate", file, row=2)
    if not 0 < rate <= 1000:
        raise TracksError(Problem(f"{rate} Hz is not in (0, 1000]", "frameRate", str(file)))
    try:
        # a short row leaves the field None
        markings = np.array([float(m) for m in (rows[0]["lowerLaneMarkings"] or "").split(";")])
    except ValueError:
        markings = np.array([])
    if (len(markings) < 2 or len(markings) > MAX_MARKINGS or not np.all(np.isfinite(markings))
            or not np.all(np.abs(markings) <= MAX_POSITION)
            or not np.all(np.diff(markings) > 0)):
        raise TracksError(Problem(f"expected 2 to {MAX_MARKINGS} increasing numbers in "
                                  f"[-{MAX_POSITION}, {MAX_POSITION}] m separated by ';'",
                                  "lowerLaneMarkings", str(file)))
    return rate, markings


def _lines(file: Path, max_bytes: int, *, follow: bool = True) -> Iterator[str]:
    """The lines of regular file ``file`` (``userinput.open_regular``: a FIFO or device is
    refused, never waited on), each at most ``MAX_LINE_CHARS`` and all at most ``max_bytes``,
    so an endless line cannot fill the memory."""
    fd = userinput.open_regular(file, follow=follow, error=TracksError)
    with open(fd, encoding="utf-8", newline="") as fh:
        size = os.fstat(fd).st_size
        if size > max_bytes:
            raise TracksError(Problem(f"file is {size} bytes, more than {max_bytes}",
                                      where=str(file)))
        total = 0
        for n in itertools.count(1):
            line = fh.readline(MAX_LINE_CHARS + 1)
            if not line:
                return
            total += len(line)
            if len(line) > MAX_LINE_CHARS and not line.endswith("\n"):
                raise TracksError(Problem(f"line {n} is longer than {MAX_LINE_CHARS} "
                                          "characters", where=str(file)))
            if total > max_bytes:
                raise TracksError(Problem(f"file is more than {max_bytes} bytes",
                                          where=str(file)))
            yield line


def _csv_rows(file: Path, need: tuple[str, ...]) -> list[dict[str, str]]:
    """The rows of a small CSV file (a recording's meta) as dicts. Found beside the track file
    by its name, it is not followed out of the directory as a symbolic link."""
    try:
        reader = csv.DictReader(_lines(file, MAX_FILE_BYTES, follow=False))
        missing = [c for c in need if c not in (reader.fieldnames or [])]
        if missing:
            raise TracksError(Problem(f"no column {missing[0]!r}", missing[0], str(file)))
        return list(itertools.islice(reader, MAX_META_ROWS + 1))
    except (UnicodeDecodeError, csv.Error) as exc:
        raise TracksError(Problem(f"not a readable CSV file: {exc}", where=str(file))) from None


def _number(text: str | None, column: str, file: Path, row: int) -> float:
    try:
        value = float(text)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        value = math.nan
    if not math.isfinite(value):
        raise TracksError(Problem(f"row {row}: {text!r} is not a finite number", column,
                                  str(file)))
    return value


def _columns(file: Path) -> dict[str, np.ndarray]:
    """``TRACK_COLUMNS`` of a track file as float arrays, one value per row (a track file of a
    highD recording holds about a million rows; each is parsed and checked once)."""
    values = {c: array("d") for c in TRACK_COLUMNS}
    try:
        reader = csv.reader(_lines(file, MAX_TRACK_BYTES))
        header = next(reader, [])
        missing = [c for c in TRACK_COLUMNS if c not in header]
        if missing:
            raise TracksError(Problem(f"no column {missing[0]!r}", missing[0], str(file)))
        at = [(values[c].append, header.index(c), c) for c in TRACK_COLUMNS]
        for n, row in enumerate(reader, start=2):
            if n > MAX_ROWS + 1:
                raise TracksError(Problem(f"more than {MAX_ROWS} rows", where=str(file)))
            try:
                for append, i, _ in at:
                    append(float(row[i]))
            except (ValueError, IndexError):
                for _, i, column in at:  # which cell: the slow way, once
                    _number(row[i] if i < len(row) else None, column, file, n)
    except (UnicodeDecodeError, csv.Error) as exc:
        raise TracksError(Problem(f"not a readable CSV file: {exc}", where=str(file))) from None
    out = {c: np.frombuffer(v, dtype=np.float64) for c, v in values.items()}
    if not len(out["frame"]):
        raise TracksError(Problem("no rows after the header: no vehicle to import",
                                  where=str(file)))
    for column, v in out.items():
        bad = np.flatnonzero(~np.isfinite(v))
        if len(bad):
            raise TracksError(Problem(f"row {bad[0] + 2}: {v[bad[0]]} is not a finite number",
                                      column, str(file)))
    for column, (lo, hi, whole) in TRACK_RANGES.items():
        v = out[column]
        bad = np.flatnonzero((v < lo) | (v > hi))
        if len(bad):
            raise TracksError(Problem(f"row {bad[0] + 2}: {float(v[bad[0]])!r} is not in "
                                      f"[{lo}, {hi}] {UNITS.get(column, '')}".rstrip(), column,
                                      str(file)))
        if whole:
            bad = np.flatnonzero(v != np.round(v))
            if len(bad):
                raise TracksError(Problem(f"row {bad[0] + 2}: {v[bad[0]]} is not a whole "
                                          "number", column, str(file)))
    return out


def _read_tracks(file: Path, rate: float, markings: np.ndarray
                 ) -> tuple[dict[int, np.ndarray], int]:
    """Per vehicle id driving in +x, its rows in frame order: frame, centre x, centre y (image
    frame), length, width, vx, vy, ax, ay; and how many vehicles drove in -x (left out)."""
    c = _columns(file)
    bad = np.flatnonzero(~((c["width"] > 0) & (c["width"] < 50) & (c["height"] > 0)
                           & (c["height"] < 10)))
    if len(bad):
        raise TracksError(Problem(f"row {bad[0] + 2}: a vehicle {c['width'][bad[0]]} m by "
                                  f"{c['height'][bad[0]]} m", "width", str(file)))
    ids = c["id"].astype(np.int64)
    upper = set(ids[c["xVelocity"] < 0].tolist())  # the upper carriageway: not read
    keep = ~np.isin(ids, list(upper)) if upper else np.ones(len(ids), dtype=bool)
    if not keep.any():
        raise TracksError(Problem("every vehicle drives in -x (the upper carriageway, which is "
                                  "not read): no vehicle to import", "xVelocity", str(file)))
    table = np.stack([c["frame"], c["x"] + c["width"] / 2, c["y"] + c["height"] / 2,
                      c["width"], c["height"], c["xVelocity"], c["yVelocity"],
                      c["xAcceleration"], c["yAcceleration"]], axis=1)[keep]
    row = np.flatnonzero(keep) + 2
    off = np.flatnonzero((table[:, 2] < markings[0] - ROAD_MARGIN)
                         | (table[:, 2] > markings[-1] + ROAD_MARGIN))
    if len(off):
        raise TracksError(Problem(
            f"row {row[off[0]]}: the vehicle's centre, y = {table[off[0], 2]!r} m, is more than "
            f"{ROAD_MARGIN} m outside the lower lane markings [{markings[0]}, {markings[-1]}] m",
            "y", str(file)))
    frames = table[:, 0]
    if (frames.max() - frames.min()) / rate > MAX_RECORDING_SECONDS:
        late = int(np.argmax(frames))
        raise TracksError(Problem(
            f"row {row[late]}: frames {frames.min():.0f} to {frames.max():.0f} span "
            f"{(frames.max() - frames.min()) / rate:.6g} s at {rate} Hz, more than "
            f"{MAX_RECORDING_SECONDS} s", "frame", str(file)))
    ids = ids[keep]
    order = np.lexsort((table[:, 0], ids))
    table, ids = table[order], ids[order]
    out = {}
    for rows in np.split(np.arange(len(ids)), np.flatnonzero(np.diff(ids)) + 1):
        if not len(rows):
            continue
        track = table[rows]
        if len(track) > 1 and not np.all(np.diff(track[:, 0]) == 1):
            raise TracksError(Problem(f"vehicle {ids[rows[0]]}: frames are not consecutive",
                                      "frame", str(file)))
        out[int(ids[rows[0]])] = track
    return out, len(upper)


def _episode_rows(ep: int, tracks: dict[int, np.ndarray], rate: float, markings: np.ndarray,
                  dt: float, observer: ObservationBuilder, codec: ActionCodec, file: Path
                  ) -> list[dict[str, Any]]:
    """Dataset rows of one recording: tracks sampled every policy step from the first frame."""
    first = min(t[0, 0] for t in tracks.values())
    times: dict[int, np.ndarray] = {}  # per vehicle: its states at the steps it is seen whole
    start: dict[int, int] = {}
    spans = {}
    for vid, t in tracks.items():
        k0 = math.ceil((t[0, 0] - first) / (rate * dt) - 1e-9)
        k1 = math.floor((t[-1, 0] - first) / (rate * dt) + 1e-9)
        if k1 > k0:
            spans[vid] = k0, k1
    if not spans:
        raise TracksError(Problem(f"no vehicle is seen for a whole policy step ({dt} s)",
                                  "frame", str(file)))
    if sum(k1 - k0 for k0, k1 in spans.values()) > MAX_ROWS:
        raise TracksError(Problem(f"more than {MAX_ROWS} transitions at the policy step "
                                  f"{dt} s", "frame", str(file)))
    for vid, (k0, k1) in spans.items():
        t = tracks[vid]
        frames = first + np.arange(k0, k1 + 1) * rate * dt
        times[vid] = np.stack([np.interp(frames, t[:, 0], t[:, j]) for j in range(1, 9)],
                              axis=1)
        start[vid] = k0
    at_step: dict[int, list[int]] = {}  # the vehicles seen at each step, in ``times`` order
    for v, s in times.items():
        for k in range(start[v], start[v] + len(s)):
            at_step.setdefault(k, []).append(v)
    obs: dict[int, list[np.ndarray]] = {v: [] for v in times}
    recs: dict[int, list[KinematicRecord]] = {v: [] for v in times}
    for k in sorted(at_step):
        here = at_step[k]
        state = np.stack([times[v][k - start[v]] for v in here])
        snap = _snapshot([str(v) for v in here], state, markings, observer.options)
        built = _observe(observer, snap, file)
        for i, v in enumerate(here):
            obs[v].append(built[i])
            recs[v].append(snap.records[str(v)])
    rows = []
    for v in sorted(times):
        accel = np.diff([r["speed"] for r in recs[v]]) / dt
        lanes = [r["lane_index"] for r in recs[v]]
        lateral = [r["speed"] * math.sin(r["heading"]) for r in recs[v]]
        actions = infer_actions(accel, lanes, lateral, codec)
        for j in range(len(recs[v]) - 1):
            last = j == len(recs[v]) - 2
            rows.append({"episode": ep, "step": start[v] + j, "agent": f"vehicle_{v}",
                         "vehicle_id": str(v), "obs": obs[v][j], "action": actions[j],
                         "next_obs": obs[v][j + 1], "terminated": False, "truncated": last,
                         "reward": 0.0, "end": "left" if last else "",
                         **{f: recs[v][j][f] for f in KINEMATIC_FIELDS}})
    rows.sort(key=lambda r: (r["step"], int(r["vehicle_id"])))
    return rows


def _observe(observer: ObservationBuilder, snap: Snapshot, file: Path) -> np.ndarray:
    """``observer.build`` for every vehicle of ``snap``, in groups of ``OBSERVE_GROUP``
    neighbours along the road, each given only the vehicles within its reach: the observer
    compares every vehicle with every other, and a recording holds hundreds at once. A vehicle
    farther than the perception radius along x is never a neighbour, so the rows are those of
    one call on the whole snapshot (the vehicles kept in their order: ties go the same way)."""
    x = snap.xy[:, 0]
    reach = observer.radius + 1.0  # beyond any rounding of the observer's distance test
    order = np.argsort(x, kind="stable")
    xs = x[order]
    out = np.zeros((len(snap.ids), observer.size), dtype=np.float32)
    for g in range(0, len(order), OBSERVE_GROUP):
        group = order[g:g + OBSERVE_GROUP]
        lo = np.searchsorted(xs, xs[g] - reach, "left")
        hi = np.searchsorted(xs, xs[min(g + OBSERVE_GROUP, len(xs)) - 1] + reach, "right")
        near = np.sort(order[lo:hi])
        if hi - lo > MAX_NEARBY + len(group):
            raise TracksError(Problem(
                f"{hi - lo} vehicles at once within {observer.radius} m (the perception radius) "
                f"of vehicles {snap.ids[group[0]]} to {snap.ids[group[-1]]}: more than "
                f"{MAX_NEARBY + len(group)}, more than a road holds", "x", str(file)))
        ids = [snap.ids[j] for j in near]
        part = Snapshot(ids=ids, xy=snap.xy[near], heading=snap.heading[near],
                        speed=snap.speed[near], visible=snap.visible[near],
                        records=snap.records, lane_heading=snap.lane_heading,
                        side_lanes=snap.side_lanes, extras=snap.extras)
        out[group] = observer.build(part, [snap.ids[j] for j in group])
    return out


def infer_actions(accel: np.ndarray, lanes: list[int], lateral: list[float],
                  codec: ActionCodec) -> np.ndarray:
    """``accel_lane`` actions for one vehicle's T steps from its T + 1 states: the bin nearest
    to each step's mean acceleration ``accel``; a lane change (to the lane index it reaches)
    at the last step, going back from the step it crosses into the new lane, at which its
    ``lateral`` speed [m/s, + left] towards that lane was below ``LATERAL_START``."""
    bins = codec.accel_values
    out = np.zeros((len(accel), 2), dtype=np.int64)
    out[:, 0] = np.abs(np.asarray(accel)[:, None] - bins[None, :]).argmin(axis=1)
    out[:, 1] = 1  # keep
    for k in range(len(lanes) - 1):
        change = lanes[k + 1] - lanes[k]
        if change == 0:
            continue
        side = 1.0 if change > 0 else -1.0  # lane index counts from the right: up is left
        j = k
        while j > 0 and side * lateral[j] > LATERAL_START and out[j - 1, 1] == 1:
            j -= 1
        out[j, 1] = 0 if change > 0 else 2  # accel_lane: 0 left, 1 keep, 2 right
    return out


def _snapshot(ids: list[str], state: np.ndarray, markings: np.ndarray,
              options: list[str]) -> Snapshot:
    """Our frame (y left) from the image frame (y down), records for every vehicle, and the
    opt-in blocks the scenario observes (``lane_neighbours`` as highway-env computes it)."""
    x, y_img, length, width, vx, vy_img, ax, ay_img = state.T
    n_lanes = len(markings) - 1
    lane_img = np.clip(np.searchsorted(markings, y_img) - 1, 0, n_lanes - 1)  # 0: top lane
    centres = (markings[:-1] + markings[1:]) / 2
    speed = np.hypot(vx, vy_img)
    heading = np.arctan2(-vy_img, vx)
    snap = Snapshot(ids=ids, xy=np.stack([x, -y_img], axis=1), heading=heading, speed=speed,
                    visible=np.ones(len(ids), dtype=bool))
    lanes = _Lanes(x, y_img, centres)
    ahead = lanes.front(lane_img)
    want = "lane_neighbours" in options
    if want:  # own, left (up in the image), right
        around = [(lane_img + d, lanes.front(lane_img + d), lanes.rear(lane_img + d))
                  for d in (0, -1, 1)]
    for i, sid in enumerate(ids):
        lane = int(lane_img[i])
        j = int(ahead[i])
        gap = float(x[j] - x[i] - (length[i] + length[j]) / 2) if j >= 0 else math.inf
        accel = float((ax[i] * vx[i] + ay_img[i] * vy_img[i]) / speed[i]) if speed[i] else 0.0
        snap.records[sid] = KinematicRecord(
            x=float(x[i]), y=-float(y_img[i]), heading=float(heading[i]), speed=float(speed[i]),
            accel=accel, lane_index=n_lanes - 1 - lane,
            lane_offset=-float(y_img[i] - centres[lane]),
            length=float(length[i]), width=float(width[i]),
            leader_id=ids[j] if j >= 0 else "", gap=gap, collided=False, off_road=False)
        snap.lane_heading[sid] = 0.0
        snap.side_lanes[sid] = (lane > 0, lane < n_lanes - 1)
        if want:
            snap.extras[sid] = {"lane_neighbours": _lane_neighbours(
                i, [(int(ln[i]), int(f[i]), int(r[i])) for ln, f, r in around], x, length,
                speed, vy_img, n_lanes)}
    return snap


class _Lanes:
    """The vehicles on each lane (within ``ON_LANE_MARGIN`` of its edge) in road order, and
    for every vehicle the first ahead of it (the nearest in road order at or beyond its x, itself
    excepted) and the last behind it (strictly behind) on a lane: what scanning all vehicles
    in road order finds, by binary search."""

    def __init__(self, x: np.ndarray, y_img: np.ndarray, centres: np.ndarray):
        order = np.argsort(x, kind="stable")
        self.x = x
        self.on = [order[np.abs(y_img[order] - c) <= 2.0 + ON_LANE_MARGIN] for c in centres]
        self.xs = [x[on] for on in self.on]

    def _search(self, lane: np.ndarray, ahead: bool) -> np.ndarray:
        found = np.full(len(lane), -1, dtype=np.int64)
        for k, (on, xs) in enumerate(zip(self.on, self.xs)):
            mine = np.flatnonzero(lane == k)
            if not len(mine) or not len(on):
                continue
            q = np.searchsorted(xs, self.x[mine], "left")
            if ahead:
                q = q + ((q < len(on)) & (on[np.minimum(q, len(on) - 1)] == mine))
                found[mine] = np.where(q < len(on), on[np.minimum(q, len(on) - 1)], -1)
            else:
                found[mine] = np.where(q > 0, on[np.maximum(q - 1, 0)], -1)
        return found

    def front(self, lane: np.ndarray) -> np.ndarray:
        return self._search(lane, True)

    def rear(self, lane: np.ndarray) -> np.ndarray:
        return self._search(lane, False)


def _lane_neighbours(i: int, around: list[tuple[int, int, int]], x: np.ndarray,
                     length: np.ndarray, speed: np.ndarray, vy_img: np.ndarray, n_lanes: int
                     ) -> tuple[float, ...]:
    """``envs.highway.features.lane_neighbours`` on tracks: front and rear on the own, left and
    right lane (``around``: each lane with its front and rear vehicle, -1 for none), a vehicle
    being on a lane within ``ON_LANE_MARGIN`` of its edge."""
    values: list[float] = []
    for other_lane, front, rear in around:
        if not 0 <= other_lane < n_lanes:
            values += [0.0] * 8
            continue
        for j, ahead in ((front, True), (rear, False)):
            if j < 0:
                values += [0.0] * 4
                continue
            d = x[j] - x[i]
            values += [1.0, float((d if ahead else -d) - (length[i] + length[j]) / 2),
                       float(speed[j] - speed[i]), float(-vy_img[j])]
    return tuple(values)
