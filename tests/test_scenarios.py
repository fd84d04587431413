"""Scenario files: the suite loads; bad files are refused naming file, field and line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from roadmimic import envs
from roadmimic.bench.cli import main
from roadmimic.envs.scenario import SCENARIO_DIR

SUITE = {"highway": "highway", "merge": "highway", "roundabout": "highway",
         "intersection": "highway", "ring": "sumo", "onramp": "sumo", "grid": "sumo"}


def test_default_suite_is_complete_and_valid():
    scenarios = {s.name: s for s in envs.iter_scenarios()}
    assert {n: s.backend for n, s in scenarios.items()} == SUITE
    for s in scenarios.values():
        assert "train" in s.splits and len(s.splits) >= 2, s.name
    assert any(s.action_mode == "accel_steer" for s in scenarios.values() if s.backend == "highway")
    assert all(s.action_mode == "accel_lane" for s in scenarios.values() if s.backend == "sumo")


def test_hash_ignores_formatting_but_not_content(tmp_path):
    text = (SCENARIO_DIR / "ring.yaml").read_text()
    reformatted = tmp_path / "ring.yaml"
    reformatted.write_text("# a comment\n" + text.replace("horizon: 60", "horizon:   60.0"))
    assert envs.load_scenario(reformatted).hash == envs.load_scenario("ring").hash
    changed = tmp_path / "ring2.yaml"
    changed.write_text(text.replace("horizon: 60", "horizon: 50"))
    assert envs.load_scenario(changed).hash != envs.load_scenario("ring").hash


def test_splits_override_and_keep_the_rest():
    s = envs.load_scenario("highway")
    train, dense = s.config("train"), s.config("dense")
    assert dense["traffic"]["vehicles"] > train["traffic"]["vehicles"]
    assert dense["traffic"]["drivers"] == train["traffic"]["drivers"]
    assert dense["timing"] == train["timing"]
    with pytest.raises(envs.ScenarioError, match="unknown split 'nope'"):
        s.config("nope")


def test_overrides_are_validated():
    s = envs.load_scenario("ring", timing={"horizon": 5})
    assert s.config("train")["timing"]["horizon"] == 5
    with pytest.raises(envs.ScenarioError, match=r"timing\.horizon: must be >= 1"):
        envs.load_scenario("ring", timing={"horizon": 0})


def test_unknown_scenario_suggests_a_name():
    with pytest.raises(envs.ScenarioError, match="did you mean 'highway'"):
        envs.load_scenario("higway")


BASE = (SCENARIO_DIR / "ring.yaml").read_text()

# (name, transformation of the valid ring file, the field path the error must name, text in it)
BAD = [
    ("unknown key", lambda t: t.replace("  lanes: 1", "  lane: 1"), "road.lane", "did you mean 'lanes'"),
    ("unknown top-level key", lambda t: t + "extra: 1\n", "extra", "unknown field"),
    ("wrong type", lambda t: t.replace("vehicles: 18", "vehicles: many"), "traffic.vehicles",
     "expected an integer"),
    ("bool is not a number", lambda t: t.replace("horizon: 60", "horizon: yes"), "timing.horizon",
     "expected a number"),
    ("out of range", lambda t: t.replace("length: 260", "length: 5"), "road.length", ">= 50"),
    ("unknown backend", lambda t: t.replace("backend: sumo", "backend: carla"), "backend",
     "not one of"),
    ("missing required", lambda t: t.replace("backend: sumo\n", ""), "backend",
     "missing required field"),
    ("missing train split", lambda t: t.replace("  train: {}\n", ""), "splits", "train"),
    ("wrong road for backend", lambda t: t.replace("type: ring", "type: roundabout"), "road.type",
     "not a sumo road"),
    ("accel_steer on sumo", lambda t: t.replace("mode: accel_lane", "mode: accel_steer"),
     "action.mode", "accel_steer needs highway-env"),
    ("highway-only field on sumo", lambda t: t.replace("  vehicles: 18", "  vehicles: 18\n  density: 2"),
     "traffic.density", "not used by the sumo backend"),
    ("highway-only observation block on sumo", lambda t: t.replace("observation:\n", "observation:\n  junction: true\n"),
     "observation.junction", "not used by the sumo backend"),
    ("observation block not a flag", lambda t: t.replace("observation:\n", "observation:\n  route: maybe\n"),
     "observation.route", "expected"),
    ("shares do not sum to 1", lambda t: t.replace("share: 0.5, params: {model: IDM", "share: 0.3, params: {model: IDM"),
     "traffic.drivers", "sum to 1"),
    ("policy step not a multiple", lambda t: t.replace("policy_step: 0.5", "policy_step: 0.25"),
     "timing.policy_step", "whole multiple"),
    ("bad split override", lambda t: t.replace("traffic: {vehicles: 24}", "traffic: {vehicle: 24}"),
     "splits.crowded.traffic.vehicle", "did you mean 'vehicles'"),
    ("split out of range", lambda t: t.replace("traffic: {vehicles: 24}", "traffic: {vehicles: -3}"),
     "splits.crowded.traffic.vehicles", ">= 0"),
    ("split changes backend", lambda t: t.replace("  train: {}", "  train: {backend: highway}"),
     "splits.train.backend", "cannot change"),
    ("count and fraction", lambda t: t.replace("  count: 4", "  count: 4\n  fraction: 0.5"),
     "controlled", "exactly one of count or fraction"),
    ("duplicate key", lambda t: t.replace("  lanes: 1", "  lanes: 1\n  lanes: 2"), "road.lanes",
     "duplicate key"),
    ("accel range sign", lambda t: t.replace("accel_range: [-6, 3]", "accel_range: [1, 3]"),
     "action.accel_range", "min < 0 < max"),
]


@pytest.mark.parametrize("name,transform,path,text", BAD, ids=[b[0] for b in BAD])
def test_bad_field_is_named_with_file_and_line(tmp_path, name, transform, path, text):
    bad = transform(BASE)
    assert bad != BASE, "the transformation must change the file"
    file = tmp_path / "bad.yaml"
    file.write_text(bad)
    with pytest.raises(envs.ScenarioError) as info:
        envs.load_scenario(file)
    message = str(info.value)
    line = next(p for p in info.value.problems if f": {path}: " in p)
    assert line.startswith(f"{file}:"), line
    assert text in line, message
    assert line.split(":")[1].isdigit(), f"no line number in {line!r}"


@pytest.mark.parametrize("text,what", [
    ("name: [unclosed\n", "YAML syntax error"),
    ("- just\n- a list\n", "must be a mapping"),
    ("!!python/object/apply:os.system ['echo pwned']\n", "not allowed"),
    ("name: x\nbackend: !!python/name:os.system\n", "not allowed"),
    ("a: &a [1,1,1,1,1,1,1,1,1]\nb: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a]\nc: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b]\n"
     "d: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c]\ne: &e [*d,*d,*d,*d,*d,*d,*d,*d,*d]\n", "alias bomb"),
    ("", "exactly one YAML document"),
    ("a: 1\n---\nb: 2\n", "exactly one YAML document"),
])
def test_unsafe_or_malformed_yaml_is_refused(tmp_path, text, what):
    file = tmp_path / "bad.yaml"
    file.write_text(text)
    with pytest.raises(envs.ScenarioError, match=what) as info:
        envs.load_scenario(file)
    assert str(file) in str(info.value)


def test_cli_validate_exits_2_with_one_line_per_problem(tmp_path, capsys):
    file = tmp_path / "bad.yaml"
    file.write_text(BASE.replace("  lanes: 1", "  lane: 1").replace("vehicles: 18", "vehicles: x"))
    good = SCENARIO_DIR / "ring.yaml"
    assert main(["scenarios", "validate", str(good), str(file)]) == 2
    out, err = capsys.readouterr()
    assert "ring.yaml: ok" in out
    lines = err.strip().splitlines()
    assert len(lines) == 2 and all(line.startswith("roadmimic: error: ") for line in lines)
    assert "Traceback" not in err
    assert any("road.lane" in line for line in lines)
    assert any("traffic.vehicles" in line for line in lines)


def test_cli_list_json_fields(capsys):
    assert main(["scenarios", "list", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert {r["name"] for r in rows} == set(SUITE)
    for r in rows:
        assert {"name", "backend", "splits", "action", "max_agents", "file"} <= set(r)
        assert r["backend"] in ("highway", "sumo") and Path(r["file"]).exists()


def test_cli_show_resolves_split(capsys):
    assert main(["scenarios", "show", "ring", "--split", "crowded", "--json"]) == 0
    cfg = json.loads(capsys.readouterr().out)
    assert cfg["traffic"]["vehicles"] == 24 and cfg["split"] == "crowded"


@pytest.mark.parametrize("name, shown, hidden", [
    ("onramp", {"road": ["ramp_length", "length"], "traffic": ["flow", "ramp_flow"]},
     {"road": ["grid_size", "signal_cycle", "net_file", "routes"], "traffic": ["vehicles"]}),
    ("grid", {"road": ["grid_size", "block_length", "signal_cycle"], "traffic": ["flow"]},
     {"road": ["ramp_length", "length", "net_file"], "traffic": ["vehicles", "ramp_flow"]}),
    ("merge", {"road": ["speed_limit"], "traffic": ["vehicles", "density"]},
     {"road": ["lanes", "length"], "traffic": []}),
])
def test_cli_show_prints_only_the_fields_its_road_reads(name, shown, hidden, capsys):
    assert main(["scenarios", "show", name, "--json"]) == 0
    cfg = json.loads(capsys.readouterr().out)
    for section, keys in shown.items():
        assert set(keys) <= set(cfg[section]), (section, keys)
    for section, keys in hidden.items():
        assert not set(keys) & set(cfg[section]), (section, keys)
    for params in [cfg["expert"], *(d["params"] for d in cfg["traffic"]["drivers"])]:
        assert "length" not in params  # unset: the simulator's own car


@pytest.mark.parametrize("argv,needle", [
    (["scenarios", "show", "nope"], "unknown scenario"),
    (["scenarios", "show", "ring", "--split", "x"], "--split"),
    (["demos", "generate", "ring", "--episodes", "0", "--seed", "1", "--out", "x"], "--episodes"),
    (["demos", "generate", "ring", "--episodes", "2", "--seed", "-1", "--out", "x"], "--seed"),
    (["scenarios", "preview", "ring", "--out", "x.png"], ".gif"),
    (["frobnicate"], "roadmimic: error: argument command: invalid choice"),
    (["scenarios", "list", "--colour"], "roadmimic: error: unrecognized arguments: --colour"),
    (["scenarios", "show", "ring", "--split"],
     "roadmimic: error: scenarios show: argument --split: expected one argument"),
])
def test_cli_bad_arguments_exit_2_without_traceback(argv, needle, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_unknown_scenario_says_a_file_of_ones_own_works_by_path(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["scenarios", "show", "my_ring"]) == 2
    assert "a scenario file of your own works by its path" in capsys.readouterr().err
    (tmp_path / "my_ring.yaml").write_text((SCENARIO_DIR / "ring.yaml").read_text()
                                           .replace("name: ring", "name: my_ring"))
    assert main(["scenarios", "show", "my_ring"]) == 2
    assert "did you mean your file my_ring.yaml?" in capsys.readouterr().err
    assert main(["scenarios", "show", "my_ring.yaml"]) == 0
    assert "name: my_ring" in capsys.readouterr().out


def test_validate_reports_base_and_split_problems_in_one_pass(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nbackend: highway\nroad: {type: highway, lanes: 9}\n"
                   "traffic: {vehicles: -1, drivers: [{name: a, share: 1.0}]}\n"
                   "controlled: {count: 2}\naction: {mode: accel_lane}\ntiming: {}\n"
                   "splits:\n  train: {}\n  dense: {traffic: {vehicles: many}}\n"
                   "  fast: {colour: red}\n")
    assert main(["scenarios", "validate", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert [line.split(": ")[3] for line in err] == [
        "road.lanes", "traffic.vehicles", "splits.dense.traffic.vehicles", "splits.fast.colour"]


def test_validate_explains_a_name_that_is_not_the_file_name(tmp_path, capsys):
    file = tmp_path / "my_ring.yaml"
    file.write_text((SCENARIO_DIR / "ring.yaml").read_text())
    assert main(["scenarios", "validate", str(file)]) == 0
    assert ("note: its name is 'ring', not the file's 'my_ring': datasets, runs and boards call "
            "it 'ring'") in capsys.readouterr().out


def test_scenario_readme_field_reference_is_current():
    from roadmimic.envs.scenario import schema_markdown

    readme = (SCENARIO_DIR / "README.md").read_text()
    block = readme.split("<!-- schema:start -->\n")[1].split("<!-- schema:end -->")[0]
    assert block == schema_markdown(), "run scripts/schema-doc"


@pytest.mark.parametrize("sensors", [{}, {"lane_neighbours": True}])
def test_accel_lane_scenarios_share_spaces_across_simulators(sensors):
    """A policy trained on one simulator can be run on the other: with the same observation
    options (a transfer keeps the policy's: bench.runs.suites.transfer_scenario), the same
    observation and action spaces for every accel_lane scenario of the suite."""
    from roadmimic.envs.actions import ActionCodec
    from roadmimic.envs.observation import ObservationBuilder
    from roadmimic.envs.scenario import OBSERVATION_OPTIONS

    spaces = {}
    for s in envs.iter_scenarios():
        if s.action_mode == "accel_lane":
            cfg = s.config("train")
            codec = ActionCodec(cfg["action"])
            observation = {**cfg["observation"], **dict.fromkeys(OBSERVATION_OPTIONS, False),
                           **sensors}
            observer = ObservationBuilder(observation, codec.accel_range)
            spaces[s.name] = (observer.space, codec.space, observer.feature_names())
    assert {"highway", "ring"} <= set(spaces)
    first = next(iter(spaces.values()))
    for name, value in spaces.items():
        assert value[0] == first[0] and value[1] == first[1] and value[2] == first[2], name
    # and the envs of both simulators say so themselves (one at a time: one libsumo per process)
    from roadmimic.envs.scenario import SCHEMA

    fields = SCHEMA["observation"].schema
    for name in ("highway", "ring"):
        backend = envs.load_scenario(name).backend
        options = {o: sensors.get(o, False) for o in OBSERVATION_OPTIONS  # the backend's own
                   if backend in (fields[o].only or (backend,))}
        env = envs.make(envs.load_scenario(name, observation=options))
        try:
            assert env.observation_space("agent_0") == first[0], name
            assert env.action_space("agent_0") == first[1], name
            assert env.observer.feature_names() == first[2], name
        finally:
            env.close()
