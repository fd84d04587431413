"""Submissions (built-in methods and entry points) and suites: conformance, bad files exit 2
naming the field, packaged suites, transfer splits and budget tiers on the `smoke` suite."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from roadmimic.bench.boards import pages
from roadmimic.bench.cli import main
from roadmimic.bench.runs.suites import SuiteError, load_suite
from roadmimic.core import seeding
from tests.helpers import SUBMISSION


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path




@pytest.mark.slow
def test_validity_probes_reproduce_a_runs_own_figures(smoke):
    """scripts/validity-probes re-runs a run's train-split evaluation: its figures are the run's
    (the board's write-up of why an ordering fails rests on them), and a bad run id is one line.
    Its Python runs here as the script runs it, without the script's environment set-up (which
    may install into .venv)."""
    scripts = Path(__file__).resolve().parents[1] / "scripts"
    assert (scripts / "validity-probes").read_text().rstrip().endswith(
        'exec python scripts/tools/validity_probes.py "$@"')
    runs = smoke / "out" / "runs"
    stored = {r: json.loads((runs / f"{r}.json").read_text())["splits"]["train"]["metrics"]
              for r in ("ring__bc__s0", "ring__dagger__s1")}

    def probe(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "scripts/tools/validity_probes.py", *args],
                              cwd=scripts.parent, capture_output=True, text=True, timeout=300)

    done = probe("growth", str(runs), *stored)
    assert done.returncode == 0, done.stderr
    for run_id, m in stored.items():
        line = next(x for x in done.stdout.splitlines() if x.startswith(f"{run_id}:"))
        assert f"error own {m['error_on_policy']:.3f}" in line
        assert f"error expert's {m['error_expert_states']:.3f}" in line
    assert "| ring | bc | 1 |" in done.stdout and "| ring | dagger | 1 |" in done.stdout
    done = probe("divergence", str(runs), "ring__bc__s0", "--at", "1,4")
    assert done.returncode == 0, done.stderr
    m, line = stored["ring__bc__s0"], done.stdout.splitlines()[0]
    figures = dict(f.rsplit(" ", 1) for f in line.split(": ", 1)[1].split(", "))
    assert figures["rmse 1s"] == f"{m['position_rmse_1s']:.3f}"
    assert figures["beta"] == ("nan" if m["rmse_beta"] is None else f"{m['rmse_beta']:.3f}")
    # the control slips as often as the run erred, and each slip is a mistake
    assert abs(float(figures["error control"]) - m["error_on_policy"]) <= max(
        0.5 * m["error_on_policy"], 0.02), (figures, m["error_on_policy"])
    assert figures["started apart"] == "0"  # the ring's cars are all placed before the start
    done = probe("failures", str(runs), "ring__bc__s0", "--edges", "100")
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith(f"ring__bc__s0: {stored['ring__bc__s0']['vehicles']} vehicles")
    for bad in (["growth", str(runs), "ring__nope__s0"],
                ["failures", str(runs), "ring__bc__s0", "--edges", "1,x"],
                ["divergence", str(runs), "ring__bc__s0", "--at", "16"]):
        done = probe(*bad)
        assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1, done.stderr
        assert "Traceback" not in done.stderr


@pytest.mark.slow
def test_submission_runs_and_joins_the_board(smoke, tmp_path, monkeypatch, capsys):
    board_root = tmp_path / "leaderboards"
    shutil.copytree(smoke / "board", board_root / "smoke")
    monkeypatch.chdir(tmp_path)
    sub = _write(tmp_path / "bc-small.yaml", SUBMISSION)
    assert main(["submit", str(sub), "--out", str(tmp_path / "out")]) == 0
    assert "conformance check passed" in capsys.readouterr().out
    results = json.loads((board_root / "smoke" / "results.json").read_text())
    assert "bc-small" in results["methods"] and "expert" in results["methods"]
    assert results["methods"]["bc-small"]["submission"] == "bc-small"
    assert (board_root / "smoke" / "submissions" / "bc-small.yaml").read_text() == SUBMISSION
    assert (board_root / "smoke" / "runs" / "ring__bc-small__s0.json").is_file()
    readme = (board_root / "smoke" / "README.md").read_text()
    assert "| bc-small | Test Author | bc |" in readme  # the submission's authors are shown
    assert "<td>Test Author</td>" in (board_root / "smoke" / "index.html").read_text()


@pytest.mark.slow
def test_a_first_submission_gets_a_learner_to_compare_against(tmp_path, monkeypatch, capsys):
    """Issue 15: on a board that did not exist, a submission was ranked against the expert and
    random alone."""
    monkeypatch.chdir(tmp_path)
    sub = _write(tmp_path / "bc-small.yaml", SUBMISSION)
    assert main(["submit", str(sub), "--out", str(tmp_path / "out")]) == 0
    capsys.readouterr()
    results = json.loads((tmp_path / "leaderboards" / "smoke" / "results.json").read_text())
    assert {"expert", "random", "bc", "bc-small"} <= set(results["methods"])


AGENT_MODULE = '''
from roadmimic.agents.bc import BC


class TinyClone(BC):
    """A submitted agent: behavioural cloning under another name."""

    name = "tiny_clone"
'''


@pytest.mark.slow
def test_entry_point_submission_passes_conformance(tmp_path, monkeypatch):
    from roadmimic.bench.grid import submissions

    _write(tmp_path / "my_agent.py", AGENT_MODULE)
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    sub = submissions.load_submission(_write(tmp_path / "tiny.yaml", SUBMISSION.replace(
        "method: bc", "entry_point: my_agent:TinyClone").replace("bc-small", "tiny")))
    assert sub.agent == "my_agent:TinyClone"
    report = submissions.conformance(sub)  # in the sandbox, which imports my_agent
    assert report["method"] == "tiny_clone" and report["steps_checked"] > 0
    assert "my_agent" not in sys.modules  # never imported by the process checking it


@pytest.mark.parametrize("text, message", [
    ("name: Bad Name\nauthors: [a]\nagent: {method: bc}\nsuite: smoke\n", "name: expected"),
    ("name: bc\nauthors: [a]\nagent: {method: bc}\nsuite: smoke\n", "name: 'bc' is a built-in"),
    ("name: x\nauthors: []\nagent: {method: bc}\nsuite: smoke\n", "authors: needs at least 1 item"),
    ("name: x\nauthors: [a]\nagent: {method: bc, entry_point: 'a:B'}\nsuite: smoke\n",
     "agent: give exactly one"),
    ("name: x\nauthors: [a]\nagent: {entry_point: 'os:path'}\nsuite: smoke\n",
     "agent: conformance check failed: conformance: entry_point: os:path: path is not an agents.Agent subclass"),
    ("name: x\nauthors: [a]\nagent: {method: bc, settings: {wings: 2}}\nsuite: smoke\n",
     "agent.settings.wings: unknown field 'wings'"),
    ("name: x\nauthors: [a]\nagent: {method: bc}\nsuite: nope\n", "suite: suite 'nope'"),
    ("name: x\nauthors: [a]\nagent: {method: bc}\nsuite: smoke\nseeds: 0\n", "seeds: must be >= 1"),
    ("name: x\nauthors: [a]\nagent: {method: bc}\nsuite: smoke\nrun: rm -rf /\n",
     "run: unknown field"),
    ("name: !!python/object/apply:os.system ['echo hacked']\n", "is not allowed (plain YAML only)"),
])
def test_bad_submissions_exit_2_naming_the_field(tmp_path, capsys, text, message):
    sub = _write(tmp_path / "sub.yaml", text)
    assert main(["submit", str(sub), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("change, message", [
    (("methods: [expert, random, constant_velocity, bc, dagger]", "methods: [expert, bc]"),
     "methods: must include 'random'"),
    (("methods: [expert, random", "methods: [expert, random, wizard"), "'wizard' is not one of"),
    (("splits: [train, crowded]", "splits: [train, rainy]"), "ring has no split 'rainy'"),
    (("seeds: 2", "seeds: two"), "seeds: expected an integer, got a string ('two')"),
    (("seeds: 2", "seeds: 2\ncolour: blue"), "colour: unknown field"),
    (("bc: {epochs: 4", "bc: {epochs: 4, wings: 1"), "settings.bc.wings: unknown field"),
    (("episodes: 1, seed: 1000", "episodes: 1, seed: -1"), "evaluation.seed: must be >= 0"),
    (("budget: {", "tiers: [{name: a, env_steps: 10, expert_queries: 1}, {name: a, env_steps: 20, "
      "expert_queries: 1}]\nbudget: {"), "tiers[1].name: 'a' appears twice"),
    (("budget: {", "tiers: [{name: a, env_steps: 20, expert_queries: 1}, {name: b, env_steps: 10, "
      "expert_queries: 1}]\nbudget: {"), "tiers[1].env_steps: tiers are listed from the smallest"),
    (("budget: {", "tiers: [{name: A/b, env_steps: 20, expert_queries: 1}]\nbudget: {"),
     "tiers[0].name"),
    (("budget: {", "tiers: [{name: a, env_steps: 0, expert_queries: 1}]\nbudget: {"),
     "tiers[0].env_steps"),
    (("splits: [train, crowded]", "splits: [train, crowded], transfer: [merge]"),
     "scenarios[0].transfer[0]: merge/train has another action.mode than ring"),
    (("splits: [train, crowded]", "splits: [train, crowded], transfer: [highwya]"),
     "scenarios[0].transfer[0]: unknown scenario"),
    (("splits: [train, crowded]", "splits: [train, crowded], transfer: [ring]"),
     "transfer[0]: ring is this entry's own scenario"),
    (("splits: [train, crowded]", "splits: [train, crowded], transfer: [highway/rainy]"),
     "transfer[0]: highway has no split 'rainy'"),
])
def test_bad_suites_are_refused_naming_the_field(tmp_path, capsys, change, message):
    text = (Path(__file__).parent.parent / "bench" / "suites" / "smoke.yaml").read_text()
    assert change[0] in text
    bad = _write(tmp_path / "bad.yaml", text.replace(change[0], change[1]))
    with pytest.raises(SuiteError, match=re.escape(message)):
        load_suite(bad)
    assert main(["run", "--suite", str(bad), "--out", str(tmp_path / "out")]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    # one line per problem, each naming the file, the line and the field
    assert any(message in line for line in lines), lines
    assert all(re.match(rf"roadmimic: error: {re.escape(str(bad))}:\d+: \w", line) for line in lines)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("name", ["smoke", "quick", "standard"])
def test_packaged_suites_load_with_disjoint_seeds(name):
    suite = load_suite(name)  # refuses evaluation seeds that meet demonstration seeds
    assert {"expert", "random"} <= set(suite.methods)
    seeds = {suite.eval_seed_for(sc.name, split) for sc in suite.scenarios for split in sc.splits}
    assert len(seeds) == sum(len(sc.splits) for sc in suite.scenarios)  # one per scenario/split
    demo = set(seeding.dataset_episode_seeds(suite.demo_seed, suite.demo_episodes))
    for sc in suite.scenarios:
        for scenario, split in [(sc.name, split) for split in sc.splits] + list(sc.transfers):
            episodes = seeding.rollout_episode_seeds(suite.eval_seed_for(scenario, split),
                                                     suite.eval_episodes)
            assert not demo & set(episodes), (scenario, split)


def test_a_policy_keeps_its_sensors_on_the_transfer_target():
    """highway's policies see lane-structured neighbours; on the SUMO target they still do, and
    a SUMO policy without them drives highway without them: only the simulator changes."""
    from roadmimic import envs
    from roadmimic.bench.runs.suites import transfer_scenario

    highway, ring = envs.load_scenario("highway"), envs.load_scenario("ring")
    assert highway.config()["observation"]["lane_neighbours"]
    assert not ring.config()["observation"]["lane_neighbours"]
    on_ring = transfer_scenario(highway, "ring")
    assert on_ring.config()["observation"] == {**ring.config()["observation"],
                                                "lane_neighbours": True}
    assert on_ring.config()["traffic"] == ring.config()["traffic"]  # the target's own traffic
    on_highway = transfer_scenario(ring, "highway")
    assert not on_highway.config()["observation"]["lane_neighbours"]
    # the same sensors on both sides: the target as it is (onramp has lane_neighbours too)
    assert transfer_scenario(highway, "onramp").hash == envs.load_scenario("onramp").hash
    assert not transfer_scenario(ring, "onramp").config()["observation"]["lane_neighbours"]


@pytest.mark.slow
def test_a_transfer_split_drives_the_other_simulator_and_shows_on_the_board(tmp_path, capsys):
    """Trained on the SUMO ring, driven on highway-env's highway: the transfer split's metrics
    are the highway's (the expert there is the highway expert, so it scores 1). A run whose
    transfer target has changed since is made again, as one whose own scenario has."""
    from roadmimic import envs
    from roadmimic.bench.runs.suites import transfer_scenario

    text = (Path(__file__).parent.parent / "bench" / "suites" / "smoke.yaml").read_text()
    text = (text.replace("name: smoke", "name: transfer")
            .replace("splits: [train, crowded]", "splits: [train], transfer: [highway]")
            .replace("methods: [expert, random, constant_velocity, bc, dagger]",
                     "methods: [expert, random, bc]").replace("seeds: 2", "seeds: 1")
            .replace("episodes: 2, seed: 0", "episodes: 1, seed: 0"))
    text = "\n".join(line for line in text.splitlines() if "dagger: {" not in line)
    suite = _write(tmp_path / "transfer.yaml", text)
    assert main(["run", "--suite", str(suite), "--out", str(tmp_path / "out"),
                 "--board", str(tmp_path / "board")]) == 0
    run = json.loads((tmp_path / "out" / "runs" / "ring__expert__s0.json").read_text())
    assert set(run["splits"]) == {"train", "transfer:highway"}
    moved = run["splits"]["transfer:highway"]
    assert moved["scenario"] == "highway" and moved["split"] == "train"
    assert moved["metrics"]["error_on_policy"] == 0 and moved["metrics"]["vehicles"] == 8
    bc = json.loads((tmp_path / "out" / "runs" / "ring__bc__s0.json").read_text())
    assert bc["splits"]["transfer:highway"]["metrics"]["vehicles"] == 8  # it drove highway-env
    board = json.loads((tmp_path / "board" / "results.json").read_text())
    assert board["methods"]["expert"]["transfer"][0] == pytest.approx(1.0)
    assert "ring/transfer:highway" in board["methods"]["bc"]["per_split"]
    assert board["methods"]["bc"]["shift"][0] is None  # transfer is not a shift split
    assert "ring → highway" in (tmp_path / "board" / "README.md").read_text()

    ring = envs.load_scenario("ring")
    assert moved["scenario_hash"] == transfer_scenario(ring, "highway").hash
    older = dict(run)  # as if made on another version of highway, or before hashes were kept
    older["splits"] = {**run["splits"], "transfer:highway": {**moved, "scenario_hash": "0" * 16}}
    expert = tmp_path / "out" / "runs" / "ring__expert__s0.json"
    expert.write_text(json.dumps(older))
    del bc["splits"]["transfer:highway"]["scenario_hash"]
    (tmp_path / "out" / "runs" / "ring__bc__s0.json").write_text(json.dumps(bc))
    capsys.readouterr()
    assert main(["run", "--suite", str(suite), "--out", str(tmp_path / "out"), "--no-board"]) == 0
    assert "1 already finished, 2 to run" in capsys.readouterr().out
    again = json.loads(expert.read_text())["splits"]  # made again, the same
    assert again["transfer:highway"]["scenario_hash"] == moved["scenario_hash"]
    assert {s: r["metrics"] for s, r in again.items()} == {
        s: r["metrics"] for s, r in run["splits"].items()}


def test_sample_efficiency_says_which_methods_did_not_spend_the_smaller_budget():
    # DAgger's default rounds stop at ~15k env steps, so its 1e5 and 1e6 runs are alike; the
    # board says so rather than show a flat curve unexplained
    def point(tier, used, most=None):
        return {"tier": tier, "env_steps_used": used, "env_steps_most": most or used,
                "headline": (0.5,) * 3}

    board = {"tiers": {"1e5": {"env_steps": 100_000}, "1e6": {"env_steps": 1_000_000}},
             "sample_efficiency": {"dagger": [point("1e5", 14_590.0), point("1e6", 14_590.0)],
                                   "gail": [point("1e5", 98_343.0), point("1e6", 998_254.0)]}}
    note = pages._unspent(board)
    assert "dagger 14,590" in note and "gail" not in note and "100,000" in note
    assert "DAgger's rounds" in note
    board["sample_efficiency"]["dagger"][1].update(env_steps_used=150_000.0,
                                                   env_steps_most=150_000.0)
    assert pages._unspent(board) == ""
    # a mean within the smaller budget is not enough: the standard board's DAgger used 85,711
    # on average at 1e6, but its highway, merge and onramp runs up to 166,500: those differ
    board["sample_efficiency"]["dagger"][1].update(env_steps_used=85_711.0,
                                                   env_steps_most=166_500.0)
    assert pages._unspent(board) == ""
    # another method that stops early is named without DAgger's reason
    board["sample_efficiency"]["gail"][1].update(env_steps_used=50_000.0, env_steps_most=50_000.0)
    note = pages._unspent(board)
    assert "gail 50,000" in note and "DAgger" not in note


@pytest.mark.slow
def test_tiers_run_env_methods_per_tier_and_rank_within_each(tmp_path, capsys):
    """DAgger (it uses the env) runs at each tier, BC and the baselines once; the board ranks
    each tier with the untiered runs counted in it, and shows DAgger's sample efficiency."""
    text = (Path(__file__).parent.parent / "bench" / "suites" / "smoke.yaml").read_text()
    text = (text.replace("name: smoke", "name: tiers")
            .replace("splits: [train, crowded]", "splits: [train]")
            .replace("seeds: 2", "seeds: 1")
            + "tiers:\n  - {name: t300, env_steps: 300, expert_queries: 300}\n"
              "  - {name: t1k, env_steps: 1000, expert_queries: 1000}\n")
    suite = _write(tmp_path / "tiers.yaml", text)
    assert main(["run", "--suite", str(suite), "--out", str(tmp_path / "out"),
                 "--board", str(tmp_path / "board")]) == 0
    files = sorted(p.name for p in (tmp_path / "out" / "runs").glob("*.json"))
    assert files == sorted(["ring__expert__s0.json", "ring__random__s0.json",
                            "ring__constant_velocity__s0.json", "ring__bc__s0.json",
                            "ring__dagger__t300__s0.json", "ring__dagger__t1k__s0.json"])
    for tier, limit in (("t300", 300), ("t1k", 1000)):
        run = json.loads((tmp_path / "out" / "runs" / f"ring__dagger__{tier}__s0.json")
                         .read_text())
        assert run["spec"]["tier"] == tier and run["budget"]["env_steps"] == limit
        assert 0 < run["resources"]["env_steps"] <= limit
    board = json.loads((tmp_path / "board" / "results.json").read_text())
    assert board["tier"] == "t1k" and list(board["tiers"]) == ["t300", "t1k"]
    for tier in ("t300", "t1k"):
        ranked = board["tiers"][tier]["board"]["methods"]
        assert set(ranked) == {"expert", "random", "constant_velocity", "bc", "dagger"}
        assert ranked["bc"]["headline"] == board["methods"]["bc"]["headline"]  # the same runs
    assert [p["tier"] for p in board["sample_efficiency"]["dagger"]] == ["t300", "t1k"]
    assert "bc" not in board["sample_efficiency"]
    readme = (tmp_path / "board" / "README.md").read_text()
    assert "budget tier **t1k**" in readme and "## Tier t300" in readme
    assert (tmp_path / "board" / "plots" / "sample_efficiency.png").is_file()
    tables = [line for line in readme.splitlines() if line.startswith("|")]
    for head, rule in zip(tables, tables[1:]):  # every table renders: as many cells as rules
        if set(rule) <= set("|-"):
            assert len(re.findall(r"(?<!\\)\|", head)) == rule.count("|"), head
    # resuming a tiered grid reruns nothing; --tiers picks tiers (the untiered always run)
    # (--no-board: without it the board of suite "tiers" would go to ./leaderboards/tiers)
    made = {p: p.stat().st_mtime_ns for p in (tmp_path / "out" / "runs").glob("*.json")}
    capsys.readouterr()
    assert main(["run", "--suite", str(suite), "--out", str(tmp_path / "out"),
                 "--no-board"]) == 0
    assert f"0 runs done, {len(made)} skipped" in capsys.readouterr().out
    assert {p: p.stat().st_mtime_ns for p in made} == made
    # (in a directory holding the untiered runs already: they are planned, found finished)
    o2 = tmp_path / "o2"
    shutil.copytree(tmp_path / "out" / "demos", o2 / "demos")
    shutil.copytree(tmp_path / "out" / "runs", o2 / "runs",
                    ignore=shutil.ignore_patterns("*__dagger__*"))
    assert main(["run", "--suite", str(suite), "--tiers", "t300", "--out", str(o2),
                 "--no-board"]) == 0
    assert ": 5 runs, 4 already finished, 1 to run" in capsys.readouterr().out
    assert not list((o2 / "runs").glob("*__t1k__*"))
    assert len(list((o2 / "runs").glob("*.json"))) == 5
