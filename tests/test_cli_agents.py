"""`roadmimic methods list`, `train` and `evaluate` as a user runs them, bad input included."""

from __future__ import annotations

import dataclasses
import json
import pickle

import pytest

from roadmimic.bench.cli import main
from roadmimic.core.userinput import parse_json, read_json


@pytest.fixture(scope="module")
def ring(tmp_path_factory, scenario_copy):
    """A 20 s ring with 6 episodes of demonstrations, shared by the tests of this module."""
    root = tmp_path_factory.mktemp("ring")
    path = scenario_copy(root, "ring", 20)
    demos = root / "demos"
    assert main(["demos", "generate", str(path), "--episodes", "6", "--seed", "0",
                 "--out", str(demos)]) == 0
    return path, demos


def test_methods_list_json(capsys):
    assert main(["methods", "list", "--json"]) == 0
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)}
    assert {"bc", "dagger", "apprenticeship", "airl", "gail", "gaifo", "expert", "random",
            "constant_velocity"} <= set(rows)
    assert rows["bc"]["needs"] == ["demonstrations"]
    assert rows["dagger"]["needs"] == ["demonstrations", "env_access", "expert_queries"]
    assert all(r["summary"] and r["action_modes"] for r in rows.values())
    assert main(["methods", "list"]) == 0
    text = capsys.readouterr().out
    assert "action modes" in text.splitlines()[0] and "accel_lane, accel_steer" in text


@pytest.mark.parametrize("method", ["bc", "dagger", "apprenticeship", "maxent", "airl", "gail",
                                    "gaifo"])
def test_methods_show_lists_every_setting_with_type_default_and_meaning(method, capsys):
    from roadmimic import agents

    assert main(["methods", "show", method, "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)["settings"]
    fields = dataclasses.fields(agents.METHODS[method].Config)
    assert [s["name"] for s in shown] == [f.name for f in fields]
    for s in shown:
        assert s["type"] in ("integer", "number", "string", "boolean", "list"), s
        assert s["meaning"], f"{method}: --set {s['name']} has no meaning to show"
    assert main(["methods", "show", method]) == 0
    assert f"{method}: " in capsys.readouterr().out


def test_methods_show_refuses_an_unknown_method(capsys):
    assert main(["methods", "show", "nope"]) == 2
    assert "METHOD: unknown method 'nope'" in capsys.readouterr().err


def test_train_then_evaluate_bc_on_the_ring(ring, tmp_path, capsys):
    path, demos = ring
    out = tmp_path / "bc"
    args = ["train", "bc", str(path), "--demos", str(demos), "--out", str(out), "--seed", "0",
            "--set", "hidden=[64,64]", "--set", "epochs=40"]
    assert main(args) == 0
    saved = json.loads((out / "config.json").read_text())
    assert saved["method"] == "bc" and saved["config"]["hidden"] == [64, 64]
    assert saved["usage"]["demo_transitions"] > 0 and saved["usage"]["env_steps"] == 0
    assert saved["curve"] and "val_loss" in saved["curve"][0]
    # same seed, same weights
    assert main([*args[:6], str(tmp_path / "bc2"), *args[7:]]) == 0
    assert (out / "weights.safetensors").read_bytes() == (
        tmp_path / "bc2" / "weights.safetensors").read_bytes()

    result_file = tmp_path / "eval.json"
    assert main(["evaluate", str(out), str(path), "--episodes", "2", "--seed", "1000",
                 "--out", str(result_file)]) == 0
    # our own strict reader takes it: an undefined figure is null, not NaN (which is not JSON)
    metrics = read_json(result_file)["metrics"]
    assert None in metrics.values()  # this policy makes no mistake for J(t)'s growth to fit
    # and so does --json on stdout; an earlier evaluation result is this command's to replace
    capsys.readouterr()
    assert main(["evaluate", str(out), str(path), "--episodes", "2", "--seed", "1000",
                 "--out", str(result_file), "--json"]) == 0
    assert parse_json(capsys.readouterr().out, "stdout")["metrics"] == metrics
    assert read_json(result_file)["metrics"] == metrics
    for key in ("collision_rate", "off_road_rate", "progress", "agreement_on_policy",
                "agreement_expert_states"):
        assert key in metrics
    # BC learns the expert from 960 transitions (random agrees on ~4%; 20 episodes give ~96%)
    assert metrics["agreement_expert_states"] >= 0.75
    assert metrics["collision_rate"] == 0.0 and metrics["progress"] > 0.8


@pytest.mark.parametrize("select, budget", [("validation", 322), ("on_policy", 500)])
def test_dagger_ends_cleanly_when_the_budget_runs_out_mid_round(ring, tmp_path, select, budget,
                                                                capsys):
    """Issue 15: a budget that ran out mid-round ended in "the rollout took no steps". An episode
    of the 20 s ring is 160 agent-steps (4 vehicles x 40 steps). ``validation``: round 2 takes
    320, leaving 2 — not one step of 4 vehicles. ``on_policy``: pi_hat_1's selection episode
    takes up to 160, round 2 what is left but the 160 kept back to score pi_hat_2, whose
    selection episode then ends the budget."""
    path, demos = ring
    out = tmp_path / "dagger"
    assert main(["train", "dagger", str(path), "--demos", str(demos), "--out", str(out),
                 "--seed", "0", "--set", "hidden=[32,32]", "--set", "epochs=3",
                 "--set", "rounds=4", "--set", "episodes_per_round=2",
                 "--set", f"select={select}", "--budget", f"env_steps={budget}",
                 "--budget", f"expert_queries={budget}"]) == 0
    assert "dagger on ring/train: 2 rounds (6 epochs)," in capsys.readouterr().out
    saved = json.loads((out / "config.json").read_text())
    usage, extra = saved["usage"], saved["extra"]
    assert 0 < usage["env_steps"] == usage["expert_queries"] <= budget
    assert extra["selected_by"] == select and len(extra["round_agreement"]) == 2
    if select == "on_policy":
        errors = extra["round_on_policy_error"]
        assert all(e is not None for e in errors)  # both rounds scored on their own rollouts
        assert extra["best_round"] == 1 + min(range(2), key=lambda i: (errors[i], i))


@pytest.mark.parametrize("extra, message", [
    (["--set", "head=bogus"], "head must be one of"),
    (["--set", "epochs=many"], "--set epochs: expected an integer"),
    (["--set", "rounds=3"], "--set rounds: unknown field 'rounds'"),
    (["--budget", "env_steps=-1"], "--budget env_steps: must be >= 0"),
    (["--budget", "gpu_hours=3"], "--budget gpu_hours: unknown field"),
])
def test_train_refuses_bad_settings(ring, tmp_path, capsys, extra, message):
    path, demos = ring
    code = main(["train", "bc", str(path), "--demos", str(demos), "--out",
                 str(tmp_path / "p"), "--seed", "0", *extra])
    err = capsys.readouterr().err
    assert code == 2 and message in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "p").exists()


def test_train_never_overwrites_without_force(ring, tmp_path, capsys):
    path, demos = ring
    out = tmp_path / "p"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    code = main(["train", "random", str(path), "--demos", str(demos), "--out", str(out),
                 "--seed", "0"])
    assert code == 2 and "already exists" in capsys.readouterr().err
    assert (out / "keep.txt").read_text() == "mine"


def test_train_refuses_demos_of_another_scenario(ring, tmp_path, capsys):
    _, demos = ring
    code = main(["train", "bc", "highway", "--demos", str(demos), "--out", str(tmp_path / "p"),
                 "--seed", "0"])
    assert code == 2 and "not highway" in capsys.readouterr().err


def test_unknown_method_is_a_usage_error(ring, tmp_path, capsys):
    path, demos = ring
    code = main(["train", "bcc", str(path), "--demos", str(demos), "--out", str(tmp_path / "p"),
                 "--seed", "0"])
    assert code == 2 and "unknown method 'bcc'" in capsys.readouterr().err


@pytest.mark.parametrize("files, message", [
    ({"model.pkl": pickle.dumps({"weights": 1})}, "no config.json"),
    ({"config.json": b"{not json"}, "not valid JSON"),
    ({"config.json": b'{"method": "sac"}'}, "method: unknown method 'sac'"),
    ({"config.json": b'{"method": "bc", "observation_space": {"type": "Box", "shape": [3],'
                     b' "low": [0,0,0], "high": [1,1,1]}, "action_space": {"type": "Discrete",'
                     b' "n": 2}}'}, "no weights.safetensors"),
])
def test_evaluate_refuses_bad_policy_directories(tmp_path, capsys, files, message):
    policy = tmp_path / "policy"
    policy.mkdir()
    for name, data in files.items():
        (policy / name).write_bytes(data)
    code = main(["evaluate", str(policy), "ring", "--episodes", "1", "--seed", "0",
                 "--out", str(tmp_path / "r.json")])
    err = capsys.readouterr().err
    assert code == 2 and message in err and "Traceback" not in err
    assert not (tmp_path / "r.json").exists()
