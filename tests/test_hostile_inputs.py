"""Hostile input, round 2: small files that hung the import, filled the memory, crashed SUMO or
ended in a traceback. Each is refused with exit 2 and one line naming the file and the field,
within a time bound where the bug was a hang (docs/architecture.md#hostile-input)."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from roadmimic.bench.cli import main
from roadmimic.core.userinput import Field, Validator
from roadmimic.data import tracks

ROOT = Path(__file__).resolve().parent.parent
MARKINGS = "-2.00;2.00;6.00;10.00"  # three lanes, as our highD export writes them
FAST = 20.0  # [s] a refusal is a read and a check: far below this even on a loaded machine


def _within(seconds: float, run):
    """``run()``'s value, failing (not hanging) when it takes longer than ``seconds``."""
    box: dict[str, object] = {}
    thread = threading.Thread(target=lambda: box.setdefault("value", run()), daemon=True)
    start = time.perf_counter()
    thread.start()
    thread.join(seconds)
    assert not thread.is_alive(), f"still running after {seconds} s"
    assert "value" in box, "raised"
    return box["value"], time.perf_counter() - start


def _refused(argv: list[str], capsys, *needles: str, seconds: float = FAST) -> str:
    """Exit 2 within ``seconds``, one ``roadmimic: error:`` line holding every needle."""
    capsys.readouterr()
    code, _ = _within(seconds, lambda: main(argv))
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2, err
    assert "Traceback" not in err and len(lines) == 1, lines
    assert lines[0].startswith("roadmimic: error: "), lines
    assert all(n in lines[0] for n in needles), (needles, lines)
    return lines[0]


# --- tracks ------------------------------------------------------------------------------------

HEADER = ",".join(tracks.TRACK_COLUMNS)


def _row(frame, vid, x=0.0, y=-1.0, width=5.0, height=2.0, vx=25.0, vy=0.0, ax=0.0, ay=0.0,
         lane=1):
    return ",".join(str(v) for v in (frame, vid, x, y, width, height, vx, vy, ax, ay, lane))


def _good_rows(vehicles: int = 2, frames: int = 14) -> list[str]:
    """``vehicles`` driving side by side in +x for ``frames`` frames at 2 Hz (one per 0.5-s
    policy step of the highway scenario)."""
    return [_row(f, v, x=12.5 * f + 30.0 * v, y=4.0 * (v % 3) - 1.0, lane=v % 3 + 1)
            for v in range(1, vehicles + 1) for f in range(1, frames + 1)]


def _recording(directory: Path, rows: list[str] | None = None, *, rate: str = "2.0",
               markings: str = MARKINGS, header: str = HEADER) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    file = directory / "01_tracks.csv"
    file.write_text("\n".join([header, *(_good_rows() if rows is None else rows)]) + "\n")
    (directory / "01_recordingMeta.csv").write_text(
        f"id,frameRate,lowerLaneMarkings\n1,{rate},{markings}\n")
    return file


@pytest.fixture(scope="module")
def highway(tmp_path_factory, scenario_copy):
    return scenario_copy(tmp_path_factory.mktemp("hostile_inputs"), "highway", 40)


def _import(file: Path, scenario: Path, out: Path) -> list[str]:
    return ["demos", "import", str(file), "--scenario", str(scenario), "--out", str(out)]


def test_a_good_synthetic_recording_imports(highway, tmp_path, capsys):
    """The baseline the hostile variants below are made from is itself accepted."""
    file = _recording(tmp_path / "rec")
    assert main(_import(file, highway, tmp_path / "out")) == 0
    assert "26 transitions of 2 vehicles" in capsys.readouterr().out


def _swap(rows: list[str], index: int, **change) -> list[str]:
    cells = dict(zip(("frame", "vid", "x", "y", "width", "height", "vx", "vy", "ax", "ay",
                      "lane"), rows[index].split(",")))
    cells.update({k: str(v) for k, v in change.items()})
    return [*rows[:index], ",".join(cells.values()), *rows[index + 1:]]


FRAME_GAPS = [
    # 28 rows, the second vehicle 10^13 frames later: 8 x 10^11 policy steps to walk through
    ("gap of 10^13 frames", [_row(f, 1, x=12.5 * f) for f in range(1, 15)]
     + [_row(10**13 + f, 2, x=12.5 * f) for f in range(1, 15)], "2.0", "frame"),
    ("gap of 10^8 frames, inside the frame range", [_row(f, 1, x=12.5 * f) for f in range(1, 15)]
     + [_row(10**8 + f, 2, x=12.5 * f) for f in range(1, 15)], "2.0", "more than 3600.0 s"),
    ("a slow frame rate stretches 28 frames past an hour", _good_rows(), "0.001",
     "more than 3600.0 s"),
    ("negative frame", _swap(_good_rows(), 0, frame=-1), "2.0", "frame"),
    ("a frame of 2^70", _swap(_good_rows(), 3, frame=2**70), "2.0", "frame"),
]


@pytest.mark.parametrize("rows, rate, needle", [c[1:] for c in FRAME_GAPS],
                         ids=[c[0] for c in FRAME_GAPS])
def test_a_frame_gap_or_an_endless_recording_is_refused_at_once(highway, tmp_path, capsys,
                                                                rows, rate, needle):
    file = _recording(tmp_path / "rec", rows, rate=rate)
    _refused(_import(file, highway, tmp_path / "out"), capsys, str(file), "frame", needle)
    assert not (tmp_path / "out").exists()


def _crowd(directory: Path, vehicles: int) -> Path:
    """``vehicles`` at once, 10 frames, on three lanes 25 m apart: a jam a few km long."""
    return _recording(directory, [
        _row(f, v, x=25.0 * (v // 3) + 12.5 * f, y=4.0 * (v % 3) - 1.0 + 0.01 * (f % 3),
             lane=v % 3 + 1) for v in range(1, vehicles + 1) for f in range(1, 11)])


def test_import_time_grows_about_linearly_with_the_vehicles_at_once(highway, tmp_path, capsys):
    """Every vehicle used to be compared with every other, for its leader, its lane neighbours
    and its observation: 200/400/800 vehicles x 10 frames took 2.3/5.3/16.6 s (about 28 s
    for 800 on this loaded machine, quadratic). Four times the vehicles must now cost well
    under eight times the time (linear: 4; quadratic: 16)."""
    seconds = {}
    for n in (400, 1600):
        file = _crowd(tmp_path / f"n{n}", n)
        code, seconds[n] = _within(300, lambda file=file, n=n: main(
            _import(file, highway, tmp_path / f"out{n}")))
        assert code == 0
    capsys.readouterr()
    assert seconds[1600] < 8 * seconds[400], seconds
    assert seconds[1600] < 120, seconds


def test_a_crowd_no_road_holds_is_refused_at_once(highway, tmp_path, capsys):
    """2,400 vehicles within a few metres: every one is in every other's perception radius, so
    observing them would be quadratic again."""
    file = _recording(tmp_path / "rec", [
        _row(f, v, x=0.01 * v + 12.5 * f, y=4.0 * (v % 3) - 1.0, lane=v % 3 + 1)
        for v in range(1, 2401) for f in (1, 2)])
    _refused(_import(file, highway, tmp_path / "out"), capsys, str(file), ": x: ",
             "more than a road holds")


def _fifo(path: Path) -> Path:
    os.mkfifo(path)
    return path


def test_a_fifo_a_device_a_directory_or_an_endless_line_is_refused_at_once(highway, tmp_path,
                                                                           capsys):
    # a FIFO with no writer: opening it used to wait forever
    fifo = tmp_path / "fifo"
    fifo.mkdir()
    _fifo(fifo / "01_tracks.csv")
    (fifo / "01_recordingMeta.csv").write_text(
        f"id,frameRate,lowerLaneMarkings\n1,2.0,{MARKINGS}\n")
    _refused(_import(fifo / "01_tracks.csv", highway, tmp_path / "out"), capsys,
             "01_tracks.csv", "is not a regular file")
    # /dev/zero under the file's name: one endless line of NUL bytes until the memory ran out
    zero = tmp_path / "zero"
    _recording(zero).unlink()
    (zero / "01_tracks.csv").symlink_to("/dev/zero")
    _refused(_import(zero / "01_tracks.csv", highway, tmp_path / "out"), capsys,
             "01_tracks.csv", "is not a regular file")
    # a regular file of one line that never ends
    long = _recording(tmp_path / "long", [_row(1, 1) + "," + "9" * 200_000])
    _refused(_import(long, highway, tmp_path / "out"), capsys, str(long),
             "line 2 is longer than 10000 characters")
    # a directory under the file's name (IsADirectoryError)
    folder = tmp_path / "folder"
    folder.mkdir()
    (folder / "01_tracks.csv").mkdir()
    (folder / "01_recordingMeta.csv").write_text(
        f"id,frameRate,lowerLaneMarkings\n1,2.0,{MARKINGS}\n")
    _refused(_import(folder / "01_tracks.csv", highway, tmp_path / "out"), capsys,
             "01_tracks.csv", "is a directory")
    # the meta file beside it, found by its name: a FIFO, or a link (to a device, or out of
    # the directory)
    for name, make in (("meta_fifo", _fifo), ("meta_zero", lambda p: p.symlink_to("/dev/zero")),
                       ("meta_link", lambda p: p.symlink_to(tmp_path / "long" /
                                                            "01_recordingMeta.csv"))):
        file = _recording(tmp_path / name)
        (tmp_path / name / "01_recordingMeta.csv").unlink()
        make(tmp_path / name / "01_recordingMeta.csv")
        _refused(_import(file, highway, tmp_path / "out"), capsys, "01_recordingMeta.csv",
                 "is not a regular file" if name == "meta_fifo" else "symbolic link")
    assert not (tmp_path / "out").exists()


def test_a_short_meta_row_is_one_line(highway, tmp_path, capsys):
    """A meta row with fewer fields than its header left ``lowerLaneMarkings`` None
    (AttributeError)."""
    file = _recording(tmp_path / "short")
    (tmp_path / "short" / "01_recordingMeta.csv").write_text(
        "frameRate,lowerLaneMarkings\n25\n")
    _refused(_import(file, highway, tmp_path / "out"), capsys, "01_recordingMeta.csv",
             "lowerLaneMarkings")


def test_a_device_is_refused_unopened_even_where_links_are_not_followed(tmp_path):
    """``open_regular(follow=False)`` refuses a device from ``lstat``: opening some has
    effects."""
    from roadmimic.core.userinput import InputError, open_regular

    with pytest.raises(InputError, match="is not a regular file"):
        open_regular("/dev/zero", follow=False)


def test_the_generic_readers_refuse_a_fifo_or_a_device_at_once(tmp_path, capsys):
    scenario = _fifo(tmp_path / "ring.yaml")
    _refused(["scenarios", "validate", str(scenario)], capsys, str(scenario),
             "is not a regular file")
    (tmp_path / "zero.yaml").symlink_to("/dev/zero")
    _refused(["scenarios", "validate", str(tmp_path / "zero.yaml")], capsys, "zero.yaml",
             "is not a regular file")
    dataset = tmp_path / "dataset"
    dataset.mkdir()
    _fifo(dataset / "metadata.json")
    _refused(["demos", "check", str(dataset)], capsys, "metadata.json", "is not a regular file")


NOTHING_TO_IMPORT = [
    ("header only", [], "no rows after the header"),
    ("every vehicle drives in -x", [_row(f, v, x=500 - 12.5 * f, vx=-25.0) for v in (1, 2)
                                    for f in range(1, 15)], "xVelocity: every vehicle drives"),
    ("no vehicle seen for a whole step", [_row(1, 1), _row(1, 2, x=30.0)],
     "frame: no vehicle is seen for a whole policy step"),
]


@pytest.mark.parametrize("rows, needle", [c[1:] for c in NOTHING_TO_IMPORT],
                         ids=[c[0] for c in NOTHING_TO_IMPORT])
def test_a_recording_with_nothing_to_import_is_one_line(highway, tmp_path, capsys, rows, needle):
    file = _recording(tmp_path / "rec", rows)
    _refused(_import(file, highway, tmp_path / "out"), capsys, str(file), needle)
    assert not (tmp_path / "out").exists()


IMPOSSIBLE = [
    ("xVelocity 1e308", dict(vx=1e308), "xVelocity", "row 3: 1e+308 is not in [-100.0, 100.0]"),
    ("xVelocity inf", dict(vx="inf"), "xVelocity", "not a finite number"),
    ("yVelocity -1e3", dict(vy=-1e3), "yVelocity", "row 3"),
    ("xAcceleration 1e6", dict(ax=1e6), "xAcceleration", "m/s^2"),
    ("yAcceleration -inf", dict(ay="-inf"), "yAcceleration", "not a finite number"),
    ("1e6 m off the road", dict(y=1e6), "y", "row 3"),
    ("1e6 m off the road, on the other side", dict(y=-1e6), "y", "row 3"),
    ("50 m off the road", dict(y=50.0), "y", "outside the lower lane markings"),
    ("x 1e9 m down the road", dict(x=1e9), "x", "row 3"),
    ("id 2^70", dict(vid=2**70), "id", "row 3"),
    ("id -1", dict(vid=-1), "id", "row 3"),
    ("id 1.5", dict(vid=1.5), "id", "not a whole number"),
    ("laneId 1e12", dict(lane=10**12), "laneId", "row 3"),
    ("laneId nan", dict(lane="nan"), "laneId", "not a finite number"),
    ("length 1e300", dict(width=1e300), "width", "row 3"),
    ("width negative", dict(height=-2.0), "width", "row 3"),
]


@pytest.mark.parametrize("change, column, needle", [c[1:] for c in IMPOSSIBLE],
                         ids=[c[0] for c in IMPOSSIBLE])
def test_a_physically_impossible_track_is_refused_naming_row_and_column(highway, tmp_path,
                                                                        capsys, change, column,
                                                                        needle):
    file = _recording(tmp_path / "rec", _swap(_good_rows(), 1, **change))
    line = _refused(_import(file, highway, tmp_path / "out"), capsys, str(file), needle)
    assert f": {column}: " in line, line
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("markings", ["-2;2;" + ";".join(str(4.0 * i) for i in range(2, 40)),
                                      "-1e9;2", "2;-2", "nan;2"])
def test_lane_markings_out_of_bounds_are_refused(highway, tmp_path, capsys, markings):
    file = _recording(tmp_path / "rec", markings=markings)
    _refused(_import(file, highway, tmp_path / "out"), capsys, "01_recordingMeta.csv",
             "lowerLaneMarkings")


# --- mappings: size limits -----------------------------------------------------------------------

def test_a_mapping_field_is_held_to_its_item_limits():
    spec = Field(dict, "routes", max_items=3, min_items=1, values=Field(int))
    v = Validator("f.yaml")
    v.value({f"r{i}": i for i in range(5)}, spec, "road.routes")
    v.value({}, spec, "road.other")
    v.value({"a": 1, "b": 2, "c": 3}, spec, "road.fine")
    assert [str(p) for p in v.problems] == ["f.yaml: road.routes: at most 3 entries, got 5",
                                            "f.yaml: road.other: needs at least 1 entry"]


NET_SCENARIO = """name: my_net
backend: sumo
road:
  type: net
  net_file: my.net.xml
  speed_limit: 25
  routes:
{routes}
traffic:
  drivers:
    - {{name: car, share: 1.0, params: {{target_speed: 24}}}}
controlled:
  count: 2
action:
  mode: accel_lane
timing:
  horizon: 10
splits:
  train: {{}}
  busy: {{traffic: {{drivers: [{{name: car, share: 1.0, params: {{target_speed: 20}}}}]}}}}
"""


def test_thousands_of_routes_are_refused(tmp_path, capsys):
    """3000 routes of 10000 veh/h each validated, and an episode ran past 100 s."""
    routes = "\n".join(f"    r{i}: {{edges: [ab, bc], flow: 10000}}" for i in range(3000))
    file = tmp_path / "my_net.yaml"
    file.write_text(NET_SCENARIO.format(routes=routes))
    line = _refused(["scenarios", "validate", str(file)], capsys, str(file), "road.routes",
                    "at most 100 entries, got 3000")
    assert "my_net.yaml:8" in line  # the line the routes start on


def test_a_network_flooded_by_its_routes_is_refused_before_sumo_runs(tmp_path, capsys,
                                                                     monkeypatch):
    """100 routes (the most a scenario may have) of 10,000 veh/h each: SUMO queued insertions
    for 176 s, then the episode failed with a traceback (no controlled vehicle departed). It is
    refused when the scenario is read, naming the file, line and field."""
    monkeypatch.setenv("ROADMIMIC_CACHE", str(tmp_path / "cache"))
    scenario = _own_net(tmp_path, routes=100, flow=10_000)
    for argv in (["scenarios", "validate", str(scenario)], _generate(scenario, tmp_path / "out")):
        _refused(argv, capsys, "my_net.yaml:", "road.routes",
                 "1e+06 veh/h on all routes together, more than 20000")
    scenario = _own_net(tmp_path, routes=3, flow=7000)
    _refused(_generate(scenario, tmp_path / "out"), capsys, "road.routes", "21000 veh/h")
    assert not (tmp_path / "out").exists()


# --- SUMO networks -------------------------------------------------------------------------------

NET = """<net version="1.16">
  <location netOffset="0.00,0.00" convBoundary="0.00,0.00,800.00,0.00"/>
  <edge id="ab" from="a" to="b" priority="-1">
    <lane id="ab_0" index="0" speed="25.00" length="{length}" shape="0.00,-1.60 400.00,-1.60"/>
  </edge>
  <edge id="bc" from="b" to="c" priority="-1">
    <lane id="bc_0" index="0" speed="25.00" length="400.00" shape="{shape}"/>
  </edge>
  <junction id="a" type="dead_end" x="0.00" y="0.00" incLanes="" intLanes=""/>
  <junction id="b" type="priority" x="400.00" y="0.00" incLanes="ab_0" intLanes=""/>
  <junction id="c" type="dead_end" x="800.00" y="0.00" incLanes="bc_0" intLanes=""/>
  <connection from="ab" to="bc" fromLane="0" toLane="0" dir="s" state="M"/>
{extra}</net>
"""


def _own_net(directory: Path, *, length: str = "400.00",
             shape: str = "400.00,-1.60 800.00,-1.60", extra: str = "",
             head: str = "", routes: int = 1, flow: float = 1200) -> Path:
    (directory / "my.net.xml").write_text(head + NET.format(length=length, shape=shape,
                                                            extra=extra))
    scenario = directory / "my_net.yaml"
    scenario.write_text(NET_SCENARIO.format(routes="\n".join(
        f"    r{i}: {{edges: [ab, bc], flow: {flow}}}" for i in range(routes))))
    return scenario


def _generate(scenario: Path, out: Path) -> list[str]:
    return ["demos", "generate", str(scenario), "--episodes", "1", "--seed", "0",
            "--out", str(out)]


def test_a_deep_network_is_refused_before_sumo_sees_it(tmp_path):
    """200,000 levels passed validation and libsumo died of it (exit -11, nothing printed). A
    crash would take pytest down with it, so the command runs in its own process."""
    deep = 200_000
    scenario = _own_net(tmp_path, extra="  " + "<x>" * deep + "</x>" * deep + "\n")
    env = {**os.environ, "ROADMIMIC_CACHE": str(tmp_path / "cache")}
    for argv in (["scenarios", "validate", str(scenario)], _generate(scenario, tmp_path / "out")):
        done = subprocess.run([sys.executable, "-c", "import sys; from roadmimic.bench.cli "
                               "import main; sys.exit(main(sys.argv[1:]))", *argv],
                              capture_output=True, text=True, timeout=300, env=env, cwd=ROOT)
        lines = done.stderr.strip().splitlines()
        assert done.returncode == 2, done.stderr[-2000:]
        assert len(lines) == 1 and "Traceback" not in done.stderr, lines
        assert "my.net.xml" in lines[0] and "road.net_file" in lines[0], lines
        assert "nested more than 40 levels deep" in lines[0], lines
    assert not (tmp_path / "out").exists()


BAD_NETS = [
    ("lane length nan", dict(length="nan"), "length='nan': not a finite number"),
    ("lane length inf", dict(length="inf"), "length='inf': not a finite number"),
    ("lane length negative", dict(length="-400"), "edge 'ab': its first lane's length '-400'"),
    ("lane length not a number", dict(length="long"), "edge 'ab': its first lane's length"),
    ("a shape point at -Infinity", dict(shape="400.00,-1.60 -Infinity,-1.60"),
     "shape='400.00,-1.60 -Infinity,-1.60': not a finite number"),
    ("a junction past a double's range", dict(extra='  <junction id="d" type="dead_end" '
                                                  'x="1e999" y="0"/>\n'),
     "x='1e999': not a finite number"),
    ("a shape point past a double's range", dict(shape="400.00,-1.60 -1E400,-1.60"),
     "not a finite number"),
    ("a NaN junction", dict(extra='  <junction id="d" type="dead_end" x="NaN" y="0"/>\n'),
     "x='NaN': not a finite number"),
    ("an entity-declaring DTD", dict(head='<?xml version="1.0"?>\n<!DOCTYPE net [<!ENTITY a '
                                     '"aaaaaaaaaa">]>\n'), "has a DTD"),
    ("a million elements", dict(extra="<p/>" * 1_000_001), "more than 1000000 elements"),
]


@pytest.mark.parametrize("change, needle", [c[1:] for c in BAD_NETS],
                         ids=[c[0] for c in BAD_NETS])
def test_a_network_with_bad_numbers_is_one_line(tmp_path, capsys, monkeypatch, change, needle):
    monkeypatch.setenv("ROADMIMIC_CACHE", str(tmp_path / "cache"))
    scenario = _own_net(tmp_path, **change)
    _refused(_generate(scenario, tmp_path / "out"), capsys, "my.net.xml", "road.net_file",
             needle, seconds=120)
    assert not (tmp_path / "out").exists()


# --- datasets whose records no vehicle can have ----------------------------------------------

IMPOSSIBLE_RECORDS = [("x", 1e308), ("y", float("nan")), ("speed", -1e6), ("width", -1.0),
                      ("length", 1e9)]


@pytest.mark.parametrize("column, value", IMPOSSIBLE_RECORDS,
                         ids=[f"{c}={v}" for c, v in IMPOSSIBLE_RECORDS])
def test_demos_check_refuses_records_no_vehicle_can_have(short_scenario, tmp_path, capsys,
                                                          column, value):
    """A dataset made elsewhere (or by hand, checksums recomputed) with a vehicle 10^308 m
    away or 10^6 m/s fast passed ``demos check``: it names the column and the row."""
    import hashlib
    import json

    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    data = tmp_path / "d"
    assert main(["demos", "generate", str(short_scenario("ring")), "--episodes", "1", "--seed", "0",
                 "--out", str(data)]) == 0
    parquet = data / "transitions.parquet"
    table = pq.read_table(parquet)
    values = table.column(column).to_numpy().copy()
    values[3] = value
    table = table.set_column(table.schema.get_field_index(column), column, pa.array(values))
    pq.write_table(table, parquet)
    meta = json.loads((data / "metadata.json").read_text())
    meta["files"]["transitions.parquet"] = {
        "sha256": hashlib.sha256(parquet.read_bytes()).hexdigest(),
        "bytes": parquet.stat().st_size}
    (data / "metadata.json").write_text(json.dumps(meta))
    assert np.isfinite(table.column("obs").combine_chunks().values.to_numpy()).all()
    _refused(["demos", "check", str(data)], capsys, str(parquet), column, "row 3",
             "is outside")
