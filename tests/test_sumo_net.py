"""Own SUMO networks and vehicle sizes: a scenario names a ``.net.xml`` of the user's
and routes on it, hashed with the scenario; drivers set their vehicles' length and width, which
the records, positions and the expert use. One simulation per process: every env is closed."""

from __future__ import annotations

import math
import shutil
import subprocess

import libsumo
import pytest
from pettingzoo.test import parallel_api_test

from roadmimic import envs
from roadmimic.bench.cli import main
from roadmimic.envs.sumo.network import sumo_binary

NODES = """<nodes>
  <node id="a" x="0" y="0"/>
  <node id="b" x="400" y="0" type="priority"/>
  <node id="c" x="800" y="0"/>
  <node id="d" x="150" y="-150"/>
</nodes>
"""
EDGES = """<edges>
  <edge id="ab" from="a" to="b" numLanes="2" speed="{speed}"/>
  <edge id="bc" from="b" to="c" numLanes="2" speed="{speed}"/>
  <edge id="db" from="d" to="b" numLanes="1" speed="15" priority="-1"/>
</edges>
"""
SCENARIO = """name: my_net
backend: sumo
road:
  type: net
  net_file: nets/my.net.xml
  speed_limit: 25
  routes:
    main: {edges: [ab, bc], flow: 1200}
    side: {edges: [db, bc], flow: 300}
traffic:
  drivers:
    - {name: car, share: 0.7, params: {target_speed: 24}}
    - {name: truck, share: 0.3, params: {target_speed: 20, length: 12, width: 2.5}}
controlled:
  count: 3
expert:
  target_speed: 25
  length: 8
action:
  mode: accel_lane
timing:
  horizon: 20
splits:
  train: {}
  busy:
    road: {routes: {main: {edges: [ab, bc], flow: 2000}, side: {edges: [db, bc], flow: 500}}}
"""


def _net(directory, speed=25):
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "my.nod.xml").write_text(NODES)
    (directory / "my.edg.xml").write_text(EDGES.format(speed=speed))
    subprocess.run([sumo_binary("netconvert"), "-n", "my.nod.xml", "-e", "my.edg.xml", "-o",
                    "my.net.xml", "--no-turnarounds", "--no-warnings"], cwd=directory,
                   check=True, capture_output=True)
    return directory / "my.net.xml"


@pytest.fixture
def own(tmp_path, monkeypatch):
    monkeypatch.setenv("ROADMIMIC_CACHE", str(tmp_path / "cache"))
    _net(tmp_path / "nets")
    (tmp_path / "my_net.yaml").write_text(SCENARIO)
    return tmp_path / "my_net.yaml"


def test_own_network_is_a_pettingzoo_env_with_sized_vehicles(own):
    env = envs.make(own)
    try:
        parallel_api_test(env, num_cycles=30)
        env.reset(seed=3)
        sizes = {}
        for _ in range(40):  # until trucks and cars are both on the road
            env.step({a: env.action_space(a).sample() * 0 + [5, 1] for a in env.agents})
            sizes = {libsumo.vehicle.getTypeID(v): (libsumo.vehicle.getLength(v),
                                                    libsumo.vehicle.getWidth(v))
                     for v in libsumo.vehicle.getIDList()}
            if {"bg_truck", "bg_car", "expert"} <= set(sizes) and env.agents:
                break
        assert sizes["bg_truck"] == (12.0, 2.5) and sizes["bg_car"] == (5.0, 1.8)
        assert sizes["expert"] == (8.0, 1.8)
        agent = env.agents[0]
        vid = env.sim_id(agent)
        record = env.backend._records[vid]
        assert (record["length"], record["width"]) == (8.0, 1.8)
        fx, fy = libsumo.vehicle.getPosition(vid)  # SUMO's front bumper; records the centre
        assert math.hypot(fx - record["x"], fy - record["y"]) == pytest.approx(4.0, abs=1e-6)
        snap = env.backend.snapshot()
        trucks = [i for i, v in enumerate(snap.ids)
                  if libsumo.vehicle.getTypeID(v) == "bg_truck"]
        tx, ty = libsumo.vehicle.getPosition(snap.ids[trucks[0]])
        assert math.hypot(tx - snap.xy[trucks[0], 0], ty - snap.xy[trucks[0], 1]) == \
            pytest.approx(6.0, abs=1e-6)
    finally:
        env.close()


def test_the_hash_follows_the_network_content_not_its_place(own, tmp_path):
    first = envs.load_scenario(own)
    moved = tmp_path / "elsewhere"
    shutil.copytree(tmp_path / "nets", moved / "nets")
    shutil.copy(own, moved / "my_net.yaml")
    assert envs.load_scenario(moved / "my_net.yaml").hash == first.hash
    _net(moved / "nets", speed=20)  # a different network under the same name
    assert envs.load_scenario(moved / "my_net.yaml").hash != first.hash


def test_datasets_of_an_own_network_work_from_anywhere(own, tmp_path, monkeypatch, capsys):
    out = tmp_path / "demos"
    assert main(["demos", "generate", str(own), "--episodes", "1", "--seed", "0",
                 "--out", str(out)]) == 0
    monkeypatch.chdir(tmp_path / "nets")
    assert main(["demos", "check", str(out)]) == 0
    (tmp_path / "nets" / "my.net.xml").write_text("<net/>")  # the network changed under it
    capsys.readouterr()
    assert main(["demos", "check", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "my.net.xml" in err[0], err


@pytest.mark.parametrize("edit, field", [
    (lambda t: t.replace("nets/my.net.xml", "nets/none.net.xml"), "road.net_file"),
    (lambda t: t.replace("nets/my.net.xml", "my_net.yaml"), "road.net_file"),  # not XML
    (lambda t: t.replace("nets/my.net.xml", "nets/my.nod.xml"), "road.net_file"),  # not <net>
    (lambda t: t.replace("[db, bc]", "[db, zz]", 1), "road.routes.side.edges"),
    (lambda t: t.replace("[db, bc]", "[bc, ab]", 1), "road.routes.side.edges"),  # no link
    (lambda t: t.replace("    side: {edges: [db, bc], flow: 300}\n", "")
     .replace("flow: 1200}", "flow: -5}"), "road.routes.main.flow"),
    (lambda t: t.replace("  net_file: nets/my.net.xml\n", ""), "road.net_file"),
    (lambda t: t.replace("type: net", "type: ring"), "road.net_file, road.routes"),
    (lambda t: t.replace("length: 12", "length: 99"), "params.length"),
    (lambda t: t.replace("busy:\n    road: {routes: {main: {edges: [ab, bc]",
                         "busy:\n    road: {routes: {main: {edges: [ab, nope]"),
     "splits.busy.road.routes.main.edges"),
])
def test_a_bad_own_network_is_one_line_naming_the_field(own, edit, field, capsys):
    own.write_text(edit(SCENARIO))
    capsys.readouterr()
    assert main(["scenarios", "validate", str(own)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    fields = field.split(", ")  # one line per bad value
    assert len(err) == len(fields) and all(f in e for f, e in zip(fields, err)), err
