"""Hostile budgets, settings, networks, policies and RunResults (round 2): each refused before any
work starts, exit 2 and one line naming the file (or option) and the field, never a traceback;
and the bounds of every setting live in one place (agents/settings.py), so Python, the command
line and a file accept exactly the same values."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from gymnasium import spaces
from safetensors.torch import load_file, save_file

from roadmimic import agents
from roadmimic.agents import nets
from roadmimic.agents import settings as method_settings
from roadmimic.bench.cli import main
from roadmimic.bench.runs import results
from roadmimic.bench.runs.training import MAX_BUDGET
from tests.helpers import SUBMISSION, edit_config

ROOT = Path(__file__).resolve().parent.parent
# the smoke suite under a name of its own (a suite file may not take a built-in suite's name)
SMOKE = (ROOT / "bench" / "suites" / "smoke.yaml").read_text().replace("name: smoke",
                                                                       "name: hostile")
QUICK_RUNS = ROOT / "leaderboards" / "quick" / "runs"


def _refused(argv: list[str], capsys, *needles: str) -> str:
    """Exit 2 and exactly one ``roadmimic: error:`` line holding every needle."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("roadmimic: error: "), err
    assert "Traceback" not in err
    assert all(needle in lines[0] for needle in needles), (needles, lines[0])
    return lines[0]


def _sub(old: str, new: str):
    def change(text: str) -> str:
        assert old in text, old
        return text.replace(old, new, 1)
    return change


# --- budgets and tiers of a suite ------------------------------------------------------------

TIERS = "tiers:\n  - {name: t1, env_steps: 1000, expert_queries: 1000}\n"
SUITE_CASES = [
    ("tier of 10^12 env steps", lambda t: t + TIERS.replace("env_steps: 1000", "env_steps: "
                                                             "1000000000000"),
     "tiers[0].env_steps: must be <= 1000000000"),
    ("tier of 10^12 expert queries", lambda t: t + TIERS.replace("expert_queries: 1000",
                                                                 "expert_queries: 1.0e+12"),
     "tiers[0].expert_queries: expected an integer, got a number"),
    ("tier env steps that are a boolean", lambda t: t + TIERS.replace("env_steps: 1000",
                                                                      "env_steps: true"),
     "tiers[0].env_steps: expected an integer, got a boolean"),
    ("budget of 10^12", _sub("budget: {env_steps: 2000", "budget: {env_steps: 1000000000000"),
     "budget.env_steps: must be <= 1000000000"),
    ("budget just past the cap", _sub("budget: {env_steps: 2000", f"budget: {{env_steps: "
                                                                  f"{MAX_BUDGET + 1}"),
     "budget.env_steps: must be <= 1000000000"),
    ("budget of .inf", _sub("budget: {env_steps: 2000", "budget: {env_steps: .inf"),
     "budget.env_steps: expected an integer, got a number"),
    ("negative budget", _sub("expert_queries: 2000}", "expert_queries: -1}"),
     "budget.expert_queries: must be >= 0"),
    ("gail with no env-step budget",
     lambda t: _sub("budget: {env_steps: 2000, ", "budget: {env_steps: null, ")(
         _sub("methods: [expert, random,", "methods: [expert, random, gail,")(t)),
     "budget.env_steps: gail trains until its env_steps are spent"),
    ("huge settings list", _sub("bc: {epochs: 4, hidden: [32, 32]}",
                                "bc: {epochs: 4, hidden: [" + ", ".join(["32"] * 1000) + "]}"),
     "settings.bc.hidden: at most 8 items"),
    ("setting past its bound", _sub("bc: {epochs: 4,", "bc: {epochs: 1000000000,"),
     "settings.bc.epochs: must be <= 100000"),
]


@pytest.mark.parametrize("change, needle", [c[1:] for c in SUITE_CASES],
                         ids=[c[0] for c in SUITE_CASES])
def test_a_suite_past_what_a_run_can_do_is_refused_before_any_work(tmp_path, capsys, change,
                                                                   needle):
    suite = tmp_path / "bad.yaml"
    suite.write_text(change(SMOKE))
    _refused(["run", "--suite", str(suite), "--out", str(tmp_path / "out"), "--no-board"],
             capsys, str(suite), needle)
    assert not (tmp_path / "out").exists()  # no demonstrations, no reference runs


def test_a_tier_gives_the_env_steps_a_null_budget_leaves_out(tmp_path):
    from roadmimic.bench.runs.suites import load_suite

    suite = tmp_path / "tiered.yaml"
    suite.write_text(SMOKE.replace("methods: [expert, random,", "methods: [expert, random, gail,")
                     .replace("budget: {env_steps: 2000, ", "budget: {env_steps: null, ") + TIERS)
    loaded = load_suite(suite)
    assert loaded.budget.env_steps is None
    assert loaded.budget_at(loaded.tiers[0]).env_steps == 1000


# --- command-line budgets ---------------------------------------------------------------------

@pytest.mark.parametrize("budget, needle", [
    ("env_steps=1000000000000", "--budget env_steps: must be <= 1000000000"),
    ("env_steps=-5", "--budget env_steps: must be >= 0"),
    ("env_steps=.inf", "--budget env_steps: expected an integer"),
    ("env_steps=true", "--budget env_steps: expected an integer, got a boolean"),
    ("env_steps=null", "--budget env_steps: gail trains until its env_steps are spent"),
])
def test_train_refuses_a_budget_a_run_cannot_spend(tmp_path, capsys, budget, needle):
    _refused(["train", "gail", "ring", "--demos", str(tmp_path / "none"), "--out",
              str(tmp_path / "p"), "--seed", "0", "--budget", budget], capsys, needle)
    assert not (tmp_path / "p").exists()


# --- RunResults: ranges of every metric, shapes of the curves, the spec verify trains ---------

@pytest.fixture
def quick_runs(tmp_path) -> Path:
    """The committed quick board's RunResults, to change one of."""
    shutil.copytree(QUICK_RUNS, tmp_path / "runs")
    return tmp_path / "runs"


def _edit(path: Path, change) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def _train(data):
    return data["splits"]["train"]


RUN_CASES = [
    ("progress 1e300", lambda d: _train(d)["metrics"].update(progress=1e300),
     "splits.train.metrics.progress: must be in [-100, 100]"),
    ("collision rate 1e308", lambda d: _train(d)["metrics"].update(collision_rate=1e308),
     "splits.train.metrics.collision_rate: must be in [0, 1]"),
    ("collision rate -5", lambda d: _train(d)["metrics"].update(collision_rate=-5),
     "splits.train.metrics.collision_rate: must be in [0, 1]"),
    ("a crowded split's rate past 1", lambda d: d["splits"]["crowded"]["metrics"].update(
        off_road_rate=1.5), "splits.crowded.metrics.off_road_rate: must be in [0, 1]"),
    ("negative RMSE", lambda d: _train(d)["metrics"].update(position_rmse_4s=-1.0),
     "splits.train.metrics.position_rmse_4s: must be in [0, 3.6e+06]"),
    ("AUC of 2", lambda d: _train(d)["metrics"].update(c2st_auc=2.0),
     "splits.train.metrics.c2st_auc: must be in [0, 1]"),
    ("metric of no such name", lambda d: _train(d)["metrics"].update(score=1e300),
     "splits.train.metrics.score: not a metric"),
    ("train seconds 1e308", lambda d: d["resources"].update(train_seconds=1e308),
     "resources.train_seconds: must be <= 2592000"),
    ("split wall seconds 1e308", lambda d: _train(d).update(wall_seconds=1e308),
     "splits.train.wall_seconds: must be <= 2592000"),
    ("env steps used past the cap", lambda d: d["resources"].update(env_steps=10**12),
     "resources.env_steps: must be <= 1000000000"),
    ("resources of no such kind", lambda d: d["resources"].update(gpu_hours=1),
     "resources.gpu_hours: unknown field"),
    ("realism histogram of another shape", lambda d: _train(d)["curves"]["realism_histograms"][
        "speed"].update(counts=[1, 2, 3]),
     "splits.train.curves.realism_histograms.speed.counts: has 3 bins, not 40"),
    ("realism histogram of nested counts", lambda d: _train(d)["curves"]["realism_histograms"][
        "speed"].update(counts=[[1, 2]] + [0] * 39),
     "splits.train.curves.realism_histograms.speed.counts[0]: expected an integer"),
    ("realism histogram of another range", lambda d: _train(d)["curves"]["realism_histograms"][
        "speed"].update(range=[0, 1e300]),
     "splits.train.curves.realism_histograms.speed.range: differs from"),
    ("realism histogram of no such feature", lambda d: _train(d)["curves"][
        "realism_histograms"].update(colour={"range": [0, 1], "counts": [1]}),
     "splits.train.curves.realism_histograms.colour: not a realism feature"),
    ("position RMSE longer than the horizons", lambda d: _train(d)["curves"].update(
        position_rmse=[1.0] * 9), "splits.train.curves.position_rmse: has 9 values for"),
    ("horizons other than the spec's", lambda d: _train(d)["curves"].update(
        horizons_s=[1, 2, 3, 4, 5]), "splits.train.curves.horizons_s: differs from spec.horizons"),
    ("J(t) without its times", lambda d: _train(d)["curves"]["mistakes_so_far"].update(t=[1.0]),
     "splits.train.curves.mistakes_so_far: needs one j per t"),
]


@pytest.mark.parametrize("change, needle", [c[1:] for c in RUN_CASES],
                         ids=[c[0] for c in RUN_CASES])
def test_a_run_result_outside_its_documented_ranges_is_refused(quick_runs, tmp_path, capsys,
                                                               change, needle):
    target = quick_runs / "ring__bc__s0.json"
    _edit(target, change)
    _refused(["leaderboard", "build", "--suite", "quick", "--runs", str(quick_runs), "--out",
              str(tmp_path / "board")], capsys, str(target), needle)
    assert not (tmp_path / "board").exists()
    alone = tmp_path / "alone"
    alone.mkdir()
    shutil.copy(target, alone)
    _refused(["verify", str(alone), "--sample", "1"], capsys, str(alone / target.name), needle)


SPEC_CASES = [
    ("hidden [1e9]", "ring__bc__s0.json", lambda d: d["spec"]["settings"].update(
        hidden=[10**9]), "spec.settings.hidden[0]: must be <= 4096"),
    ("epochs a boolean", "ring__bc__s0.json", lambda d: d["spec"]["settings"].update(
        epochs=True), "spec.settings.epochs: expected an integer, got a boolean"),
    ("huge hidden list", "ring__bc__s0.json", lambda d: d["spec"]["settings"].update(
        hidden=[8] * 10_000), "spec.settings.hidden: at most 8 items"),
    ("a setting the method lacks", "ring__bc__s0.json", lambda d: d["spec"]["settings"].update(
        wings=2), "spec.settings.wings: unknown field"),
    ("rollout of 10^12 steps", "ring__gail__1e5__s0.json", lambda d: d["spec"]["settings"].update(
        rollout_steps=10**12), "spec.settings.rollout_steps: must be <= 10000000"),
    ("budget of 10^12", "ring__gail__1e5__s0.json", lambda d: d["spec"]["budget"].update(
        env_steps=10**12), "spec.budget.env_steps: must be <= 1000000000"),
    ("gail with a null budget", "ring__gail__1e5__s0.json", lambda d: d["spec"]["budget"].update(
        env_steps=None), "spec.budget.env_steps: gail trains until its env_steps are spent"),
    ("label smoothing of 0.5", "ring__gail__1e5__s0.json", lambda d: d["spec"][
        "settings"].update(disc_label_smoothing=0.5),
     "spec.settings.disc_label_smoothing: must be < 0.5"),
]


@pytest.mark.parametrize("name, change, needle", [c[1:] for c in SPEC_CASES],
                         ids=[c[0] for c in SPEC_CASES])
def test_verify_names_the_run_result_and_its_field_for_a_spec_it_cannot_run(
        tmp_path, capsys, name, change, needle):
    runs = tmp_path / "runs"
    runs.mkdir()
    target = runs / name
    shutil.copy(QUICK_RUNS / name, target)
    _edit(target, change)
    line = _refused(["verify", str(runs), "--sample", "1"], capsys, str(target), needle)
    assert "--set" not in line and "--budget" not in line


def test_every_committed_run_result_still_loads():
    """The ranges are of what the metrics can be, so every board's runs pass them."""
    files = sorted(ROOT.glob("leaderboards/*/runs/*.json"))
    assert len(files) >= 600
    for path in files:
        results.load_run(path)


def test_verify_trains_a_built_in_method_within_its_wall_clock_limit(tmp_path, capsys):
    """A RunResult's settings inside their bounds can still take days: verify makes the run
    again in the sandbox, so its time limit stops it (one demonstration episode here)."""
    runs = tmp_path / "runs"
    runs.mkdir()
    target = runs / "ring__bc__s0.json"
    shutil.copy(QUICK_RUNS / target.name, target)
    _edit(target, lambda d: (d["spec"].update(demo_episodes=1),
                             d["spec"]["settings"].update(epochs=100_000, patience=100_000)))
    start = time.perf_counter()
    assert main(["verify", str(runs), "--sample", "1", "--time-limit", "2"]) == 1
    assert time.perf_counter() - start < 120
    out = capsys.readouterr().out
    assert "exceeded the wall-clock limit of 2 s" in out, out


# --- policies: networks too large to allocate, weights that are not numbers -----------------

@pytest.fixture(scope="module")
def policy(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("hostile_runs_policy")
    agent = agents.make_agent("bc", hidden=(8,))
    agent.observation_space = spaces.Box(-10, 10, (4,), np.float32)
    agent.action_space = spaces.MultiDiscrete([10, 3])
    agent._build()
    agent.save(root / "policy")
    return root / "policy"


def _huge_network(config: dict) -> None:
    n = 100_000
    config["observation_space"] = {"type": "Box", "shape": [n], "low": [-1.0] * n,
                                   "high": [1.0] * n}
    config["config"].update(history=64, hidden=[4096])


def _weights(change):
    def apply(target: Path) -> None:
        file = target / "weights.safetensors"
        tensors = load_file(str(file))
        change(tensors)
        save_file(tensors, str(file))
    return apply


POLICY_CASES = [
    ("100 GB network", edit_config(_huge_network), "config.json",
     "config.hidden: the network (6400000 -> 4096) would have 2.62e+10 parameters"),
    ("training seconds 1e308", edit_config(lambda c: c["usage"].update(wall_seconds=1e308)),
     "config.json", "usage.wall_seconds: must be <= 2592000"),
    ("all-NaN weights", _weights(lambda t: t["policy.trunk.0.weight"].fill_(math.nan)),
     "weights.safetensors", "policy.trunk.0.weight: has values that are not finite"),
    ("an infinite bias", _weights(lambda t: t["policy.out.bias"].__setitem__(0, math.inf)),
     "weights.safetensors", "policy.out.bias: has values that are not finite"),
    ("std 0", _weights(lambda t: t["policy.norm.std"].fill_(0.0)), "weights.safetensors",
     "policy.norm.std: a standard deviation must be > 0"),
    ("negative std", _weights(lambda t: t["policy.norm.std"].__setitem__(1, -1.0)),
     "weights.safetensors", "policy.norm.std: a standard deviation must be > 0"),
]


@pytest.mark.parametrize("change, file, needle", [c[1:] for c in POLICY_CASES],
                         ids=[c[0] for c in POLICY_CASES])
def test_a_policy_that_cannot_act_is_refused_when_loaded(policy, tmp_path, capsys, change, file,
                                                         needle):
    target = tmp_path / "policy"
    shutil.copytree(policy, target)
    change(target)
    with pytest.raises(agents.AgentFileError) as info:
        agents.load_agent(target)
    assert needle in str(info.value)
    _refused(["evaluate", str(target), "ring", "--episodes", "1", "--seed", "0", "--out",
              str(tmp_path / "r.json")], capsys, str(target / file), needle)
    assert not (tmp_path / "r.json").exists()


@pytest.mark.parametrize("method, setting, field", [
    ("gail", {"net_arch": (4096,) * 8}, "net_arch"),
    ("gail", {"disc_hidden": (4096,) * 8}, "disc_hidden"),
    ("bc", {"hidden": (4096,) * 8}, "hidden"),
])
def test_every_network_is_counted_before_it_is_allocated(method, setting, field):
    agent = agents.make_agent(method, **setting)
    agent.observation_space = spaces.Box(-1, 1, (4,), np.float32)
    agent.action_space = spaces.MultiDiscrete([5, 3])
    with pytest.raises(method_settings.SettingsError) as info:
        agent._build()
    assert info.value.entries[0].field == field
    assert f"more than {nets.MAX_PARAMETERS:.0e}" in str(info.value)


def test_the_parameter_count_is_the_networks_own():
    """The count checked is what torch then allocates (so the limit is the one documented)."""
    net = nets.PolicyNet(7, spaces.MultiDiscrete([5, 3]), head="categorical", hidden=(16, 9),
                         history=3)
    counted = nets.mlp_parameters([21, 16, 9]) + (9 + 1) * 8
    assert counted == sum(p.numel() for p in net.parameters())
    box = spaces.Box(-1, 1, (2,), np.float32)
    net = nets.PolicyNet(7, box, head="mixture", hidden=(16,), components=3)
    assert sum(p.numel() for p in net.parameters()) == (
        nets.mlp_parameters([7, 16]) + (16 + 1) * (3 * 2 + 3) + 3 * 2)


# --- submissions ------------------------------------------------------------------------------



@pytest.mark.parametrize("agent, needle", [
    ("  method: null\n", "agent: give exactly one of method or entry_point"),
    ("  method: null\n  entry_point: null\n", "agent: give exactly one of method or entry_point"),
    ("  method: 5\n", "agent.method: expected a string"),
    ("  method: [bc]\n", "agent.method: expected a string"),
])
def test_a_submission_without_a_method_is_one_line(tmp_path, capsys, monkeypatch, agent, needle):
    monkeypatch.chdir(tmp_path)
    sub = tmp_path / "sub.yaml"
    sub.write_text(SUBMISSION.replace("  method: bc\n", agent))
    _refused(["submit", str(sub), "--out", str(tmp_path / "out")], capsys, str(sub), needle)
    assert not (tmp_path / "out").exists()


def test_a_submission_that_would_train_without_end_is_refused(tmp_path, capsys, monkeypatch):
    from roadmimic.bench.runs import suites

    monkeypatch.setattr(suites, "SUITES_DIR", tmp_path)
    (tmp_path / "open.yaml").write_text(SMOKE.replace("name: hostile", "name: open").replace(
        "budget: {env_steps: 2000, ", "budget: {env_steps: null, "))
    monkeypatch.chdir(tmp_path)
    sub = tmp_path / "sub.yaml"
    sub.write_text(SUBMISSION.replace("method: bc", "method: gail").replace(
        "{epochs: 3, hidden: [16, 16]}", "{}").replace("suite: smoke", "suite: open"))
    _refused(["submit", str(sub), "--out", str(tmp_path / "out")], capsys, str(sub),
             "agent.method: gail trains until its env_steps are spent")
    assert not (tmp_path / "out").exists()


# --- settings: one home for every bound --------------------------------------------------------

def _bounded_fields() -> list[tuple[str, str, method_settings.Field]]:
    out = []
    for name, cls in sorted(agents.METHODS.items()):
        for f in dataclasses.fields(cls.Config):
            spec = method_settings.schema(cls.Config)[f.name]
            out.append((name, f.name, spec))
    return out


def test_every_setting_of_a_built_in_method_has_its_own_bounds():
    """Each numeric setting is bounded by the shared vocabulary or its field, never by the
    generic fallback, and each string setting has its choices: one definition each."""
    missing = []
    for method, name, spec in _bounded_fields():
        kinds = spec.kind if isinstance(spec.kind, tuple) else (spec.kind,)
        if bool in kinds:
            continue
        if list in kinds:
            spec = spec.items
        bounded = spec.choices is not None if str in kinds else (
            (spec.min is not None or spec.above is not None)
            and (spec.max is not None or spec.below is not None))
        if not bounded or spec in method_settings.GENERIC.values():
            missing.append(f"{method}.{name}")
    assert not missing, missing


def _boundaries(spec: method_settings.Field) -> list[tuple[object, bool]]:
    """Values at and just past each end of ``spec``, each with whether it is inside."""
    out: list[tuple[object, bool]] = []
    integer = spec.kind is int
    step = 1 if integer else 1e-6
    if spec.min is not None:
        out += [(spec.min, True), (spec.min - step, False)]
    if spec.above is not None:
        out += [(spec.above, False), (spec.above + step, True)]
    if spec.max is not None:
        out += [(spec.max, True), (spec.max + step, False)]
    if spec.below is not None:
        out += [(spec.below, False), (spec.below - step, True)]
    return [(int(v) if integer else float(v), ok) for v, ok in out]


def _text(value: object) -> str:
    """``value`` as ``--set`` reads it (YAML 1.1 takes 1e-06 for a string: written out)."""
    if isinstance(value, float) and not isinstance(value, bool):
        return ".inf" if value == math.inf else np.format_float_positional(value)
    return json.dumps(value)


def _cli_accepts(method: str, key: str, value: object, capsys) -> bool:
    """Does ``train --set key=value`` get past the settings? (A bad budget then stops it.)"""
    assert main(["train", method, "ring", "--demos", "none", "--out", "none", "--seed", "0",
                 "--set", f"{key}={_text(value)}", "--budget", "env_steps=-1"]) == 2
    err = capsys.readouterr().err
    assert "--budget env_steps" in err or f"--set {key}" in err, err  # stopped by one of them
    return f"--set {key}" not in err


def test_a_boundary_value_is_taken_or_refused_alike_from_python_and_the_command_line(capsys):
    """``make_agent``, the Config built directly and ``--set`` agree at every end of every
    numeric setting (agents/settings.py alone decides)."""
    disagree = []
    checked, on_cli = set(), set()
    for method, name, spec in _bounded_fields():
        if spec.kind not in (int, (int, float)):
            continue
        for value, inside in _boundaries(spec):
            config_cls = agents.METHODS[method].Config
            if (config_cls, name, value) in checked:
                continue
            checked.add((config_cls, name, value))
            # the command line once per setting and value: its check is the Python one's
            hows = ("make_agent", "Config") + (("cli",) if (name, value) not in on_cli else ())
            on_cli.add((name, value))
            verdicts = {}
            for how in hows:
                try:
                    if how == "make_agent":
                        agents.make_agent(method, **{name: value})
                    elif how == "Config":
                        config_cls(**{name: value})
                    else:
                        verdicts[how] = _cli_accepts(method, name, value, capsys)
                        continue
                    verdicts[how] = True
                except ValueError:  # SettingsError, or a rule across fields (GAIfO's)
                    verdicts[how] = False
            if set(verdicts.values()) != {inside}:
                if not (method == "gaifo" and name == "bc_epochs"):  # 0 only: its own rule
                    disagree.append((method, name, value, inside, verdicts))
    assert not disagree, disagree
    assert len(checked) > 100


@pytest.mark.parametrize("method, key, value, ok", [
    ("gail", "disc_label_smoothing", 0.5, False),
    ("gail", "disc_label_smoothing", 0.49, True),
    ("bc", "validation", 1, False),
    ("bc", "validation", 0, True),
    ("gail", "learner_share", 1.0, False),
    ("gail", "gamma", 0, False),
    ("gail", "gamma", 1, True),
    ("dagger", "selection_episodes", 0, False),
    ("bc", "epochs", math.inf, False),
    ("bc", "epochs", True, False),
    ("bc", "learning_rate", -1e-3, False),
    ("bc", "head", "bogus", False),
    ("dagger", "select", "validation", True),
    ("apprenticeship", "algorithm", "max_margin", True),
    ("airl", "reward_form", "tanh", False),
])
def test_the_bounds_that_disagreed_now_agree(capsys, method, key, value, ok):
    try:
        agents.make_agent(method, **{key: value})
        python = True
    except method_settings.SettingsError:
        python = False
    cli = _cli_accepts(method, key, value, capsys)
    assert python == cli == ok


def test_no_default_moved():
    """Every built-in method's defaults are inside their own bounds (and build)."""
    for name in agents.METHODS:
        agent = agents.make_agent(name)
        method_settings.check_config(agent.config)
