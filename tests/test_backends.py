"""The backend registry (``envs.backends``) and the scenario file's hostile cases.

Each simulator owns its piece of the scenario schema and registers itself; the scenario schema is
the common part plus every registered piece. The built-in scenarios resolve and hash to the values
pinned here (datasets and RunResults record the hash).
"""

from __future__ import annotations

import hashlib
import json
import re

import pytest

from roadmimic import envs
from roadmimic.bench.cli import main
from roadmimic.core.userinput import Field

# Computed on main before the schema was split by backend: Scenario.hash; per split, the resolved
# configuration (key order included) and what `scenarios show` prints; the hash with each of the
# backend's opt-in observation blocks switched on.
PINNED = {
    "grid": ("72b9e514e565e6b0",
             {"train": "8c6be18e041fe8ef", "rush": "473b27f8569492f1",
              "short_cycle": "d813187de054fbe2"},
             {"train": "9e42bb27314f2533", "rush": "366b0f362d026b56",
              "short_cycle": "e231c830935408aa"},
             {"lane_neighbours": "9324a8de29a59a26", "lane_end": "5f51fa3b14185124",
              "route": "72b9e514e565e6b0", "signals": "72b9e514e565e6b0"}),
    "highway": ("39ab6ea3f08b7a84",
                {"train": "ad300a1f81c493c3", "dense": "97efd0df8b428a89",
                 "aggressive": "d0d0697b96e262c2", "long": "30ad681ef5903b26"},
                {"train": "ad300a1f81c493c3", "dense": "97efd0df8b428a89",
                 "aggressive": "d0d0697b96e262c2", "long": "30ad681ef5903b26"},
                {"lane_neighbours": "39ab6ea3f08b7a84", "lane_end": "0c88cd6a9e3fe98b",
                 "route": "0f85e838414d45b4", "junction": "0865ee0c91aefaa0",
                 "target_lane": "edf65541d71a5065"}),
    "intersection": ("f026f283e4fb2d58",
                     {"train": "0ccec11d17d67e52", "busy": "a00a472ce16b169e",
                      "bold": "f8e2bfaaab0da89b"},
                     {"train": "02c9d11b49d13eb4", "busy": "3dd07d891d2f8cfb",
                      "bold": "b2ec77d9785f74e7"},
                     {"lane_neighbours": "f026f283e4fb2d58", "lane_end": "138b0128723abbfe",
                      "route": "f026f283e4fb2d58", "junction": "f026f283e4fb2d58",
                      "target_lane": "02a540acfc1ea593"}),
    "merge": ("30c18d719d901846",
              {"train": "4b1ef18ffa2007e7", "dense": "5f8af6a14f993eb1",
               "polite": "38365fecaec98f1f"},
              {"train": "6541077321d8ecf3", "dense": "1a4c70bbc4757d41",
               "polite": "14adf31e3b72f673"},
              {"lane_neighbours": "fd7081c90427ed53", "lane_end": "9dbece13d52293be",
               "route": "644cebc16d75c0e1", "junction": "24812f306e05d6a6",
               "target_lane": "130f6ad5067f39cd"}),
    "onramp": ("a7ea68662735ff2d",
               {"train": "8a1df4e3e2457fd5", "rush": "cfe99fd7103e0882",
                "trucks": "89c8fed57b61fc9e"},
               {"train": "4cd49633f4512cf1", "rush": "24cc21296f1cabf6",
                "trucks": "d8edd0cb972c164f"},
               {"lane_neighbours": "a7ea68662735ff2d", "lane_end": "45738589ef4b45c2",
                "route": "231f5cf9bf81ee45", "signals": "01bf7371abd777aa"}),
    "ring": ("80033082a3c2265f",
             {"train": "1652dbb8f2ecb355", "crowded": "f552d5fd7162bc17",
              "dawdlers": "4dbe912c8ea79c2d"},
             {"train": "144e9d1129088a68", "crowded": "17b1c6e4818aca9b",
              "dawdlers": "d9e738bd661de612"},
             {"lane_neighbours": "10bc488601c50a03", "lane_end": "0fee8c0888a75992",
              "route": "58007f880bdb12cd", "signals": "f7cf112f6e7e2cb7"}),
    "roundabout": ("42320e778dd1c81d",
                   {"train": "f2a749d15af77cc7", "busy": "8691ee79e036b391",
                    "long": "8102e2584a87b6b4"},
                   {"train": "0539ccffaaba06aa", "busy": "f8516e865718ab24",
                    "long": "58b2ae9866c78e56"},
                   {"lane_neighbours": "42320e778dd1c81d", "lane_end": "294cb5cb7b4e903f",
                    "route": "42320e778dd1c81d", "junction": "42320e778dd1c81d",
                    "target_lane": "42320e778dd1c81d"}),
}


def _fingerprint(value: object) -> str:
    return hashlib.sha256(json.dumps(value).encode()).hexdigest()[:16]


def test_builtin_scenarios_resolve_and_hash_as_before():
    scenarios = {s.name: s for s in envs.iter_scenarios()}
    assert set(scenarios) == set(PINNED)
    for name, (digest, configs, shown, options) in PINNED.items():
        scenario = scenarios[name]
        assert scenario.hash == digest, name
        assert {k: _fingerprint(v) for k, v in scenario.splits.items()} == configs, name
        assert {k: _fingerprint(envs.scenario.applicable(v))
                for k, v in scenario.splits.items()} == shown, name
        for option, value in options.items():
            assert envs.load_scenario(name, observation={option: True}).hash == value, (
                name, option)


def test_the_engine_is_not_part_of_the_hash():
    for name in ("highway", "merge", "roundabout", "intersection"):
        assert envs.load_scenario(name, engine="stock").hash == PINNED[name][0]


NET = """<net>
  <edge id="ab" from="a" to="b"><lane id="ab_0" index="0" speed="25" length="400"/></edge>
  <edge id="bc" from="b" to="c"><lane id="bc_0" index="0" speed="25" length="400"/></edge>
  <connection from="ab" to="bc" fromLane="0" toLane="0"/>
</net>
"""
OWN = """name: own
backend: sumo
road:
  type: net
  net_file: mini.net.xml
  routes:
    main: {edges: [ab, bc], flow: 1200}
traffic:
  drivers:
    - {name: car, share: 1.0, params: {length: 12}}
controlled: {count: 2}
action: {mode: accel_lane}
timing: {horizon: 20}
splits:
  train: {}
  busy: {road: {routes: {main: {edges: [ab, bc], flow: 2000}}}}
"""


def test_an_own_network_scenario_hashes_as_before(tmp_path):
    (tmp_path / "mini.net.xml").write_text(NET)
    (tmp_path / "own.yaml").write_text(OWN)
    assert envs.load_scenario(tmp_path / "own.yaml").hash == "d23f730fde91471d"


# The field reference as main listed it: every field path, with the backend(s) that alone have it.
FIELDS = (
    "name version description backend engine:highway road road.type road.lanes road.length "
    "road.speed_limit road.ramp_length:sumo road.grid_size:sumo road.block_length:sumo "
    "road.signal_cycle:sumo road.net_file:sumo road.routes:sumo traffic traffic.vehicles "
    "traffic.density:highway traffic.flow:sumo traffic.ramp_flow:sumo traffic.drivers "
    "traffic.drivers[].name traffic.drivers[].share traffic.drivers[].params "
    "traffic.drivers[].params.target_speed traffic.drivers[].params.time_gap "
    "traffic.drivers[].params.min_gap traffic.drivers[].params.accel_max "
    "traffic.drivers[].params.decel_comfort traffic.drivers[].params.delta "
    "traffic.drivers[].params.politeness traffic.drivers[].params.lane_change_threshold "
    "traffic.drivers[].params.sigma:sumo traffic.drivers[].params.model:sumo "
    "traffic.drivers[].params.length:sumo traffic.drivers[].params.width:sumo controlled "
    "controlled.count controlled.fraction:sumo controlled.max_agents expert expert.target_speed "
    "expert.time_gap expert.min_gap expert.accel_max expert.decel_comfort expert.delta "
    "expert.politeness expert.lane_change_threshold expert.sigma:sumo expert.model:sumo "
    "expert.length:sumo expert.width:sumo observation observation.neighbours observation.radius "
    "observation.ego_features observation.neighbour_features observation.distance_scale "
    "observation.speed_scale observation.lane_neighbours observation.lane_end observation.route "
    "observation.signals:sumo observation.junction:highway observation.target_lane:highway "
    "action action.mode action.accel_bins action.accel_range action.steer_max:highway timing "
    "timing.sim_step timing.policy_step timing.horizon reward reward.speed_weight "
    "reward.collision_penalty reward.off_road_penalty splits").split()


def _paths(schema, prefix=""):
    for key, spec in schema.items():
        yield f"{prefix}{key}" + (f":{','.join(spec.only)}" if spec.only else "")
        if spec.schema:
            yield from _paths(spec.schema, f"{prefix}{key}.")
        if spec.items is not None and spec.items.schema:
            yield from _paths(spec.items.schema, f"{prefix}{key}[].")


def test_the_schema_has_main_s_fields_each_of_the_same_backend():
    from roadmimic.envs.scenario import schema, schema_markdown

    assert sorted(_paths(schema())) == sorted(FIELDS)
    table = schema_markdown()
    for path in FIELDS:
        name, _, only = path.partition(":")
        row = next(line for line in table.splitlines() if line.startswith(f"| `{name}` |"))
        assert row.endswith(f"({only} only) |") == bool(only) or name == "action.mode", path


def test_each_backend_owns_its_piece_and_offers_its_roads_and_start_method():
    from roadmimic.envs import backends

    assert backends.names() == ("highway", "sumo")
    highway, sumo = backends.get("highway"), backends.get("sumo")
    assert highway.road_types == ("highway", "merge", "roundabout", "intersection")
    assert sumo.road_types == ("ring", "onramp", "grid", "net")
    assert backends.start_method("highway", "linux") == "fork"
    assert backends.start_method("sumo", "linux") == "spawn"
    assert backends.start_method("highway", "darwin") == "spawn"
    assert "engine" in highway.fields[""] and "net_file" in sumo.fields["road"]
    assert not set(highway.fields.get("road", {})) & set(sumo.fields.get("road", {}))


def test_the_cli_option_list_reads_the_registry():
    from roadmimic.bench import cli
    from roadmimic.envs import backends

    assert backends.option_backends() == {
        "lane_neighbours": None, "lane_end": None, "route": None, "signals": ("sumo",),
        "junction": ("highway",), "target_lane": ("highway",)}
    learnability = next(a for a in cli.build_parser()._subparsers._group_actions[0].choices[
        "scenarios"]._subparsers._group_actions[0].choices["learnability"]._actions
        if "--options" in a.option_strings)
    assert "signals (sumo)" in learnability.help and "junction (highway)" in learnability.help


def test_importing_envs_and_loading_every_scenario_imports_no_simulator():
    import subprocess
    import sys

    code = ("import sys; from roadmimic import envs; from roadmimic.envs import highway, sumo\n"
            "[s.hash for s in envs.iter_scenarios()]; envs.scenario.schema_markdown()\n"
            "print(sorted(m for m in ('highway_env', 'libsumo', 'traci', 'sumolib') "
            "if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "[]"


def test_a_backend_registered_by_its_package_is_part_of_the_schema(monkeypatch):
    """Adding a simulator is one package that registers itself: its fields, roads and factories
    reach validation, envs.make's class lookup, perf and the start method; the other backends'
    scenarios refuse its fields by name, and theirs are unchanged."""
    from roadmimic.envs import backends

    monkeypatch.setattr(backends, "_REGISTRY", dict(backends._REGISTRY))
    monkeypatch.setitem(backends._STATE, "generation", backends.generation())

    class ToyBackend:
        pass

    def raw(cfg, scenario, steps, seed):
        return {"agent_steps": steps, "seconds": 1.0}

    backends.register(backends.Backend(
        name="toy", title="Toy", road_types=("loop",), env_class=lambda cfg: ToyBackend,
        raw_benchmark=raw, start_method="spawn",
        fields={"road": {"radius": backends.number("loop radius [m]", 40.0, 10, 500)}}))
    toy = envs.scenario_from_text(
        "name: toy\nbackend: toy\nroad: {type: loop}\ntraffic: {drivers: [{name: a, share: 1}]}\n"
        "controlled: {count: 1}\naction: {mode: accel_lane}\ntiming: {}\n"
        "splits: {train: {}, big: {road: {radius: 400}}}\n", "toy.yaml")
    assert toy.config("train")["road"]["radius"] == 40.0
    assert toy.config("big")["road"]["radius"] == 400.0
    assert backends.env_class(toy.config()) is ToyBackend
    assert backends.raw_benchmark("toy") is raw and backends.start_method("toy", "linux") == "spawn"
    assert envs.scenario.schema()["backend"].choices == ("highway", "sumo", "toy")
    assert isinstance(envs.scenario.schema()["road"].schema["radius"], Field)
    assert envs.load_scenario("ring").hash == PINNED["ring"][0]
    text = (envs.scenario.SCENARIO_DIR / "ring.yaml").read_text()
    try:
        envs.scenario_from_text(text.replace("  length: 260\n", "  length: 260\n  radius: 50\n"),
                                "ring.yaml")
    except envs.ScenarioError as err:
        assert err.problems == ["ring.yaml:11: road.radius: not used by the sumo backend "
                                "(only toy)"]
    else:
        raise AssertionError("a toy field was accepted on SUMO")


# --- hostile scenario files: exit 2, one line naming the file and the field ----------------------

HIGHWAY = (envs.scenario.SCENARIO_DIR / "highway.yaml").read_text()
RING = (envs.scenario.SCENARIO_DIR / "ring.yaml").read_text()
LONG = "  long:                   # shift: twice the horizon\n"
CROWDED = "  crowded:\n"
NET_RING = RING.replace("  type: ring\n", "  type: net\n  routes: {main: {edges: [ab, bc], "
                        "flow: 100}}\n").replace("  length: 260\n", "  net_file: mini.net.xml\n")

HOSTILE = [
    ("split changes the backend", HIGHWAY.replace(LONG, LONG + "    backend: sumo\n"),
     "splits.long.backend", "a split cannot change this field"),
    ("split changes the backend to a bad one", HIGHWAY.replace(LONG, LONG + "    backend: x\n"),
     "splits.long.backend", "a split cannot change this field"),
    ("split sets engine on sumo", RING.replace(CROWDED, CROWDED + "    engine: stock\n"),
     "splits.crowded.engine", "not used by the sumo backend (only highway)"),
    ("split adds a sumo field to highway",
     HIGHWAY.replace(LONG, LONG + "    road: {grid_size: 3}\n"),
     "splits.long.road.grid_size", "not used by the highway backend (only sumo)"),
    ("split adds a highway option to sumo",
     RING.replace(CROWDED, CROWDED + "    observation: {junction: true}\n"),
     "splits.crowded.observation.junction", "not used by the sumo backend (only highway)"),
    ("split adds a sumo driver parameter to highway",
     HIGHWAY.replace(LONG, LONG + "    expert: {sigma: 0.5}\n"),
     "splits.long.expert.sigma", "not used by the highway backend (only sumo)"),
    ("NUL in net_file", NET_RING.replace("net_file: mini.net.xml", 'net_file: "my\\0.net.xml"'),
     "road.net_file", "without control characters"),
    ("NUL in net_file of a ring", RING.replace("  length: 260\n", '  net_file: "a\\0b"\n'),
     "road.net_file", "without control characters"),
    ("newline in net_file", NET_RING.replace("net_file: mini.net.xml", 'net_file: "my\\n.xml"'),
     "road.net_file", "without control characters"),
    ("escape in net_file", NET_RING.replace("net_file: mini.net.xml", 'net_file: "\\e[2J.xml"'),
     "road.net_file", "without control characters"),
    ("empty net_file", NET_RING.replace("net_file: mini.net.xml", 'net_file: ""'),
     "road.net_file", "without control characters"),
    ("NUL in a split's net_file",
     NET_RING.replace(CROWDED, CROWDED + '    road: {net_file: "x\\0.xml"}\n'),
     "splits.crowded.road.net_file", "without control characters"),
    ("NUL in a route name", NET_RING.replace("{main: {edges", '{"ma\\0in": {edges'),
     "road.routes.ma\x00in", "without control characters"),
    ("control character in an edge id", NET_RING.replace("[ab, bc]", '[ab, "b\\x07c"]'),
     "road.routes.main.edges[1]", "without control characters"),
    ("NUL in a driver type name", RING.replace("{name: dawdler,", '{name: "daw\\0dler",', 1),
     "traffic.drivers[0].name", "without control characters"),
    ("escape in the description",
     RING.replace("description: Single-lane", 'description: "\\e[31mred"\n# Single-lane'),
     "description", "without control characters"),
]


@pytest.mark.parametrize("text, field, what", [c[1:] for c in HOSTILE],
                         ids=[c[0] for c in HOSTILE])
def test_a_hostile_scenario_is_one_line_naming_file_and_field(tmp_path, capsys, text, field,
                                                               what):
    (tmp_path / "mini.net.xml").write_text(NET)
    file = tmp_path / "bad.yaml"
    file.write_text(text)
    assert main(["scenarios", "validate", str(file)]) == 2
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(f"roadmimic: error: {file}:"), lines[0]
    assert f": {field}: " in lines[0] and what in lines[0], lines[0]


def test_a_symlink_loop_as_net_file_is_one_line(tmp_path, capsys):
    (tmp_path / "loop.net.xml").symlink_to(tmp_path / "loop.net.xml")
    file = tmp_path / "bad.yaml"
    file.write_text(NET_RING.replace("mini.net.xml", "loop.net.xml"))
    assert main(["scenarios", "validate", str(file)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and ": road.net_file: loop.net.xml: " in lines[0], lines


# --- a bare name is the suite's scenario, never a file of that name ------------------------------


def test_a_file_named_like_a_builtin_does_not_shadow_it(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    mine = RING.replace("vehicles: 18", "vehicles: 3")
    for name in ("ring", "highway"):
        (tmp_path / name).write_text(mine)
    assert envs.load_scenario("ring").hash == PINNED["ring"][0]
    assert envs.load_scenario("highway").hash == PINNED["highway"][0]
    assert main(["scenarios", "show", "ring", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["traffic"]["vehicles"] == 18
    # a path form names the file: ./ring, dir/ring, an absolute path
    for form in ("./ring", f"../{tmp_path.name}/ring", str(tmp_path / "ring")):
        assert main(["scenarios", "show", form, "--json"]) == 0, form
        assert json.loads(capsys.readouterr().out)["traffic"]["vehicles"] == 3, form
    assert main(["scenarios", "validate", "./ring", "ring", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert rows[0]["hash"] != PINNED["ring"][0] and rows[1]["hash"] == PINNED["ring"][0]
    # and a scenario loaded by ./ring stays that file when its path is passed on
    scenario = envs.load_scenario("./ring")
    assert envs.load_scenario(scenario.file).hash == scenario.hash != PINNED["ring"][0]
    assert envs.load_scenario(str(scenario.file)).hash == scenario.hash


def test_a_suite_naming_a_builtin_ignores_a_file_of_that_name(tmp_path, monkeypatch):
    from roadmimic.bench.runs import suites

    monkeypatch.chdir(tmp_path)
    (tmp_path / "ring").write_text("name: ring\nbackend: sumo\n")  # would be refused
    suite = suites.load_suite("smoke")
    assert "ring" in [s.name for s in suite.scenarios]


@pytest.mark.parametrize("file, hint", [("my_ring", "./my_ring"), ("my_ring.yaml", "my_ring.yaml"),
                                        ("my_ring.yml", "my_ring.yml")])
def test_a_bare_name_of_ones_own_file_says_which_path_to_use(tmp_path, monkeypatch, capsys,
                                                             file, hint):
    monkeypatch.chdir(tmp_path)
    (tmp_path / file).write_text(RING.replace("name: ring", "name: my_ring"))
    assert main(["scenarios", "show", "my_ring"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and f"did you mean your file {hint}?" in lines[0], lines
    assert main(["scenarios", "show", f"./{file}"]) == 0
    assert "name: my_ring" in capsys.readouterr().out


@pytest.mark.parametrize("fields, needle", [
    ({"roads": {"radius": Field(int, "r")}}, "no scenario section 'roads'"),
    ({"road": {"lanes": Field(int, "lanes")}}, "['lanes'] of 'road' are common fields"),
    ({"driver": {"delta": Field(int, "delta")}}, "['delta'] of 'driver' are common fields"),
])
def test_a_backend_piece_that_would_be_left_out_is_an_error(monkeypatch, fields, needle):
    from roadmimic.envs import backends

    monkeypatch.setattr(backends, "_REGISTRY", dict(backends._REGISTRY))
    monkeypatch.setitem(backends._STATE, "generation", backends.generation())
    backends.register(backends.Backend(
        name="toy", title="Toy", road_types=("loop",), env_class=lambda cfg: object,
        raw_benchmark=lambda *a: {}, start_method="spawn", fields=fields))
    with pytest.raises(ValueError, match=re.escape(needle)):
        envs.scenario.schema()
