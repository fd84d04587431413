"""The main job end to end on the `smoke` suite: grid → RunResults → board, resuming after
kill -9, the Ray executor, verify, and refusals of bad input (exit 2, one line); submissions and
suites are in tests/test_suites_submissions.py."""

from __future__ import annotations

import itertools
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from roadmimic.bench.boards import leaderboard, scores
from roadmimic.bench.cli import main
from roadmimic.bench.grid import provenance, resume, specs, time_budget
from roadmimic.bench.runs.suites import load_suite

CHROMIUM = "/usr/bin/chromium"
SMOKE = load_suite("smoke")
SMOKE_RUNS = len(specs.plan(SMOKE, Path("out")))  # scenarios x methods x seeds
# the smoke grid itself: the session fixture ``smoke`` (tests/conftest.py)


def _results(runs: Path) -> dict[str, dict]:
    """RunResults by file name, without what measures the machine rather than the method."""
    out = {}
    for f in sorted(runs.glob("*.json")):
        data = json.loads(f.read_text())
        out[f.name] = {split: s["metrics"] for split, s in data["splits"].items()}
    return out


def test_grid_writes_one_result_per_run_with_provenance(smoke):
    runs = sorted((smoke / "out" / "runs").glob("*.json"))
    assert len(runs) == SMOKE_RUNS
    r = json.loads((smoke / "out" / "runs" / "ring__bc__s1.json").read_text())
    assert r["scenario"]["name"] == "ring" and len(r["scenario"]["hash"]) == 16
    assert r["seed"] == 1 and r["budget"]["env_steps"] == 2000
    prov = r["provenance"]
    # the commit when run from a git checkout, "unknown" from a source archive
    in_git = (provenance.REPO / ".git").exists()
    assert (len(prov["git_commit"]) == 40) if in_git else prov["git_commit"] == "unknown"
    assert "torch" in prov["packages"]
    assert prov["dataset_sha256"] and all(len(v) == 64 for v in prov["dataset_sha256"].values())
    assert set(r["splits"]) == {"train", "crowded"}
    # evaluation seeds are per split, disjoint from the demonstrations'
    assert r["splits"]["train"]["seed"] != r["splits"]["crowded"]["seed"]
    m = r["splits"]["train"]["metrics"]
    for key in ("error_on_policy", "error_expert_states", "shift_ratio", "position_rmse_4s",
                "mistakes_alpha", "mmd2", "energy_distance", "c2st_auc", "realism_meta",
                "collision_rate", "hard_brake_rate", "lane_change_rate", "progress"):
        assert key in m
    assert r["resources"]["demo_transitions"] > 0


def test_expert_scored_against_itself_is_at_the_ceiling(smoke):
    m = json.loads((smoke / "out" / "runs" / "ring__expert__s0.json").read_text())
    m = m["splits"]["train"]["metrics"]
    assert m["error_on_policy"] == 0 and m["error_expert_states"] == 0
    assert m["position_rmse_4s"] == 0 and m["mmd2"] == 0 and m["c2st_auc"] == 0.5
    assert m["realism_meta"] == pytest.approx(1.0)


def test_rerun_skips_finished_runs(smoke, capsys):
    before = {f.name: f.stat().st_mtime_ns for f in (smoke / "out" / "runs").glob("*.json")}
    assert main(["run", "--suite", "smoke", "--out", str(smoke / "out"), "--no-board"]) == 0
    assert f"0 runs done, {SMOKE_RUNS} skipped" in capsys.readouterr().out
    after = {f.name: f.stat().st_mtime_ns for f in (smoke / "out" / "runs").glob("*.json")}
    assert after == before


def test_runs_moved_from_another_output_directory_are_finished(smoke, tmp_path, capsys):
    """A suite run in parts and gathered into one directory resumes there: a result's spec
    names the directory it was made in, which does not make it another run."""
    shutil.copytree(smoke / "out" / "runs", tmp_path / "out" / "runs")
    before = {f.name: f.read_bytes() for f in (tmp_path / "out" / "runs").glob("*.json")}
    assert main(["run", "--suite", "smoke", "--out", str(tmp_path / "out"), "--no-board"]) == 0
    assert f"0 runs done, {SMOKE_RUNS} skipped" in capsys.readouterr().out
    assert {f.name: f.read_bytes() for f in (tmp_path / "out" / "runs").glob("*.json")} == before


@pytest.mark.slow
def test_a_grid_given_minutes_starts_only_the_runs_expected_to_end_in_them(smoke, tmp_path,
                                                                          capsys):
    """`run --within` for a grid run in parts: a run whose kind (scenario, method, tier) took
    longer than the minutes given is left unstarted, nothing of it written, while a later one
    that fits is made; the next `run` makes what was left."""
    out = tmp_path / "out"
    for sub in ("runs", "demos"):
        shutil.copytree(smoke / "out" / sub, out / sub)
    slow = json.loads((out / "runs" / "ring__bc__s0.json").read_text())
    # as if BC had trained for days on ring: past 30 minutes at any pace this machine shows
    # against the records (made by the session's smoke grid, maybe under another load)
    slow["resources"]["train_seconds"] = 10.0**6
    (out / "runs" / "ring__bc__s0.json").write_text(json.dumps(slow))
    for run in ("ring__bc__s1", "ring__dagger__s1"):
        (out / "runs" / f"{run}.json").unlink()
    argv = ["run", "--suite", "smoke", "--out", str(out), "--no-board", "--json"]
    assert main([*argv, "--within", "30"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["left"] == ["ring__bc__s1"] and summary["ran"] == 1
    assert summary["pace"] > 0  # ring__dagger__s1 against ring__dagger__s0, on record
    assert (out / "runs" / "ring__dagger__s1.json").is_file()
    assert not (out / "runs" / "ring__bc__s1.json").exists()
    assert not (out / "policies" / "ring__bc__s1").exists()
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["left"] == [] and summary["ran"] == 1
    assert (out / "runs" / "ring__bc__s1.json").is_file()


def _timed(scenario, method, tier, seconds):
    return {"resources": {"train_seconds": seconds, "eval_seconds": 1.0},
            "spec": {"scenario": scenario, "method": method, "tier": tier}}


def _task(scenario, method, tier):
    return {"spec": {"scenario": scenario, "method": method, "tier": tier}}


def test_a_run_of_a_kind_not_made_yet_is_expected_to_take_what_its_scenario_takes_at_its_tier():
    """The estimate behind `--within`: a run's own kind; else its scenario at its tier (the
    simulator's steps dominate, and scenarios differ most); else its method at its tier; else
    nothing is known and it is started. The feed takes a later run that fits before one that
    does not."""
    estimates = time_budget.Estimates()
    for run in (("ring", "gail", "1e6", 100.0), ("ring", "gail", "1e6", 60.0),
                ("intersection", "airl", "1e6", 1800.0), ("ring", "bc", None, 5.0)):
        estimates.record(_timed(*run))

    assert estimates.seconds(_task("ring", "gail", "1e6")) == 101.0  # the longest: a margin
    assert estimates.seconds(_task("intersection", "gail", "1e6")) == 1801.0
    assert estimates.seconds(_task("merge", "gail", "1e6")) == 101.0
    assert estimates.seconds(_task("merge", "dagger", "1e5")) == 0.0
    tasks = [_task("intersection", "gail", "1e6"), _task("ring", "bc", None)]
    left: list = []
    assert list(time_budget.feed(tasks, estimates, time.perf_counter() + 60, left)) == [tasks[1]]
    assert left == [tasks[0]]
    assert list(time_budget.feed(tasks, estimates, None, [])) == tasks


def test_a_slower_machine_than_the_records_is_expected_to_take_longer_by_its_own_pace():
    """Runs on record were timed on the machine that made them. Once this grid has made runs
    of a kind on record, the median of its time ÷ the record's (its pace) scales every time on
    record, so a grid on a machine twice as slow stops starting runs that would no longer
    fit; its own times count as measured."""
    estimates = time_budget.Estimates()
    for run in (("highway", "gail", "1e6", 599.0), ("highway", "gail", "1e6", 799.0),
                ("merge", "airl", "1e6", 899.0)):
        estimates.record(_timed(*run))
    assert estimates.pace == 1.0 and estimates.seconds(_task("merge", "airl", "1e6")) == 900.0
    estimates.finished(_timed("highway", "gail", "1e6", 1399.0))  # 2x the record's median
    estimates.finished(_timed("ring", "bc", None, 9.0))  # nothing like it on record: no pace
    assert estimates.pace == 2.0
    assert estimates.seconds(_task("merge", "airl", "1e6")) == 1800.0
    assert estimates.seconds(_task("highway", "gail", "1e6")) == 1600.0  # 2 x the longest
    assert estimates.seconds(_task("ring", "bc", None)) == 10.0  # its own time, unscaled
    tasks = [_task("merge", "airl", "1e6"), _task("ring", "bc", None)]
    left: list = []
    assert list(time_budget.feed(tasks, estimates, time.perf_counter() + 1500, left)) == [tasks[1]]
    assert left == [tasks[0]]


@pytest.mark.slow
def test_runs_and_demos_of_another_scenario_version_are_made_again(tmp_path, short_scenario,
                                                                    capsys):
    """A resumed grid re-runs what an older version of a scenario made (another content hash),
    demonstrations included, and a board of runs from two versions is refused, naming the
    field."""
    from roadmimic.data import datasets

    text = (Path(__file__).parent.parent / "bench" / "suites" / "smoke.yaml").read_text()
    text = (text.replace("name: smoke", "name: mine")
            .replace("splits: [train, crowded]", "splits: [train]")
            .replace("methods: [expert, random, constant_velocity, bc, dagger]",
                     "methods: [expert, random]").replace("seeds: 2", "seeds: 1"))
    text = "\n".join(line for line in text.splitlines() if ": {epochs" not in line)
    suite, out, old_runs = _write(tmp_path / "mine.yaml", text), tmp_path / "out", tmp_path / "old"
    assert main(["run", "--suite", str(suite), "--out", str(out), "--no-board"]) == 0
    # what an older ring (a shorter horizon) would have left: its demonstrations and a run
    older = datasets.generate(short_scenario("ring", 10), split="train", episodes=2, seed=0,
                              out=out / "demos" / "ring", force=True).metadata["scenario"]["hash"]
    expert = out / "runs" / "ring__expert__s0.json"
    current = json.loads(expert.read_text())["scenario"]["hash"]
    assert older != current
    expert.write_text(expert.read_text().replace(current, older))
    old_runs.mkdir()
    shutil.copy(expert, old_runs)
    capsys.readouterr()
    assert main(["run", "--suite", str(suite), "--out", str(out), "--no-board"]) == 0
    assert "1 already finished, 1 to run" in capsys.readouterr().out
    assert json.loads(expert.read_text())["scenario"]["hash"] == current
    assert json.loads((out / "demos" / "ring" / "metadata.json").read_text()
                      )["scenario"]["hash"] == current
    expert.unlink()  # the board: the old version's expert beside the current random
    assert main(["leaderboard", "build", "--suite", str(suite), "--runs", str(old_runs),
                 "--runs", str(out / "runs"), "--out", str(tmp_path / "board")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "scenario.hash" in err[0] and "the scenario changed" in err[0], err
    assert not (tmp_path / "board").exists()


def test_a_run_made_by_another_version_of_its_method_is_not_finished(smoke, tmp_path):
    """A built-in method whose version or defaults changed since a run was made re-runs it; a
    setting added since (absent from the recorded config) keeps what came before, so it does
    not."""
    from roadmimic import agents, envs

    path = smoke / "out" / "runs" / "ring__bc__s0.json"
    data = json.loads(path.read_text())
    spec = specs.RunSpec.from_dict(data["spec"])
    ring = envs.load_scenario("ring")
    version = agents.METHODS["bc"].version
    assert resume.finished(path, spec, ring) and data["method_version"] == version
    changed = tmp_path / path.name
    changed.write_text(json.dumps({**data, "method_version": version - 1}))
    assert not resume.finished(changed, spec, ring)
    changed = tmp_path / path.name
    data["config"]["learning_rate"] *= 2  # as if the default had been another
    changed.write_text(json.dumps(data))
    assert not resume.finished(changed, spec, ring)
    del data["config"]["learning_rate"]  # a run from before the setting existed
    changed.write_text(json.dumps(data))
    assert resume.finished(changed, spec, ring)


def test_a_run_an_older_evaluation_measured_otherwise_is_not_finished(smoke, tmp_path):
    """A RunResult of an older evaluation (version 1 paired cars by their order of appearance,
    2 counted a lane change toward no lane a mistake), or of one made before the version was
    recorded, is measured again."""
    from roadmimic import envs
    from roadmimic.bench.scoring import evaluation

    path = smoke / "out" / "runs" / "ring__bc__s0.json"
    data = json.loads(path.read_text())
    assert data["evaluation_version"] == evaluation.VERSION == 3
    spec = specs.RunSpec.from_dict(data["spec"])
    assert resume.finished(path, spec, envs.load_scenario("ring"))
    for older in (2, 1, None):
        if older is None:
            del data["evaluation_version"]
        else:
            data["evaluation_version"] = older
        (tmp_path / path.name).write_text(json.dumps(data))
        assert not resume.finished(tmp_path / path.name, spec, envs.load_scenario("ring"))


@pytest.mark.slow
def test_a_run_an_older_evaluation_measured_is_measured_again_from_its_kept_policy(
        smoke, tmp_path, capsys):
    """A new evaluation version need not train again what the same training would make again:
    a run whose policy is still where its training wrote it is measured again from it (figures
    of this evaluation, training resources and commit kept), while a run whose policy is gone,
    or newer than its RunResult (a later training cut off before it wrote one), or of another
    configuration, is trained again."""
    import os

    out = tmp_path / "out"
    for sub in ("runs", "demos", "policies"):
        shutil.copytree(smoke / "out" / sub, out / sub)
    ids = ("ring__bc__s0", "ring__bc__s1", "ring__dagger__s0", "ring__dagger__s1")
    before = {}
    for run in ids:
        path = out / "runs" / f"{run}.json"
        data = json.loads(path.read_text())
        data["evaluation_version"] = 2
        data["splits"]["train"]["metrics"]["error_on_policy"] = 0.999  # as version 2 measured
        data["resources"]["train_seconds"] = 1234.5
        data["provenance"]["git_commit"] = "0" * 40
        path.write_text(json.dumps(data))
        before[run] = data
    shutil.rmtree(out / "policies" / "ring__bc__s1")  # gone
    later = out / "policies" / "ring__dagger__s0" / "config.json"
    stamp = (out / "runs" / "ring__dagger__s0.json").stat().st_mtime + 60
    os.utime(later, (stamp, stamp))  # trained again after its RunResult was written
    other = out / "policies" / "ring__dagger__s1" / "config.json"
    saved = json.loads(other.read_text())
    saved["config"]["epochs"] += 1  # not the configuration its RunResult names
    other.write_text(json.dumps(saved))
    os.utime(other, (stamp - 3600, stamp - 3600))
    weights = (out / "policies" / "ring__bc__s0" / "weights.safetensors").read_bytes()

    capsys.readouterr()
    assert main(["run", "--suite", "smoke", "--out", str(out), "--no-board", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["ran"] == 4 and summary["measured_again"] == 1
    after = {run: json.loads((out / "runs" / f"{run}.json").read_text()) for run in ids}
    kept = after["ring__bc__s0"]
    assert kept["evaluation_version"] == 3 and kept["resources"]["train_seconds"] == 1234.5
    assert kept["provenance"]["trained_by"]["git_commit"] == "0" * 40
    fresh = json.loads((smoke / "out" / "runs" / "ring__bc__s0.json").read_text())
    assert kept["splits"] == {**kept["splits"], **{
        split: {**fresh["splits"][split], "wall_seconds": kept["splits"][split]["wall_seconds"]}
        for split in fresh["splits"]}}  # the figures a full run makes
    assert (out / "policies" / "ring__bc__s0" / "weights.safetensors").read_bytes() == weights
    for run in ("ring__bc__s1", "ring__dagger__s0", "ring__dagger__s1"):  # trained again
        assert after[run]["resources"]["train_seconds"] != 1234.5, run
        assert "trained_by" not in after[run]["provenance"], run
        assert after[run]["splits"]["train"]["metrics"]["error_on_policy"] != 0.999, run


def test_a_board_of_runs_two_evaluation_versions_measured_is_refused(smoke, tmp_path, capsys):
    """Figures of two evaluations are not comparable (version 2 counted a lane change toward no
    lane a mistake): a board mixing them is refused with one line naming the field, and the
    board directory is not made."""
    runs = tmp_path / "runs"
    shutil.copytree(smoke / "out" / "runs", runs)
    older = json.loads((runs / "ring__bc__s1.json").read_text())
    older["evaluation_version"] = 2
    (runs / "ring__bc__s1.json").write_text(json.dumps(older))
    capsys.readouterr()
    assert main(["leaderboard", "build", "--suite", "smoke", "--runs", str(runs), "--out",
                 str(tmp_path / "board")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "evaluation_version" in err[0] and "version 2" in err[0], err
    assert not (tmp_path / "board").exists()


def test_a_run_made_on_another_numeric_platform_is_not_finished(smoke, tmp_path):
    """Kernels chosen for another CPU round otherwise (core/numerics.py): such a run, or one made
    before the platform was recorded, is made again."""
    from roadmimic import envs
    from roadmimic.core import numerics

    path = smoke / "out" / "runs" / "ring__bc__s0.json"
    data = json.loads(path.read_text())
    spec = specs.RunSpec.from_dict(data["spec"])
    assert data["provenance"]["numerics"] == numerics.platform()
    assert resume.finished(path, spec, envs.load_scenario("ring"))
    for made_on in ({**numerics.platform(), "openblas_core": "SkylakeX"}, None):
        data["provenance"]["numerics"] = made_on
        other = tmp_path / path.name
        other.write_text(json.dumps(data))
        assert not resume.finished(other, spec, envs.load_scenario("ring"))


KILL_AFTER = 3
# the grid's driver, killed with SIGKILL by itself right after its third result is written (so
# the test does not race the grid); first it notes its worker processes
KILLED_GRID = """
import os, signal, sys
from pathlib import Path
from roadmimic.bench.grid import runner, specs
from roadmimic.bench.runs.suites import load_suite

out, pids = Path(sys.argv[1]), Path(sys.argv[2])
suite = load_suite("smoke")

def log(line):
    if line.startswith("[%d/" % int(sys.argv[3])):
        me = os.getpid()
        children = open(f"/proc/{me}/task/{me}/children").read().split()
        pids.write_text(" ".join(children))
        os.kill(me, signal.SIGKILL)

runner.run_grid(suite, specs.plan(suite, out), out, workers=2, log=log)
"""


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, IndexError):
        return False
    return state != "Z"


@pytest.mark.slow
def test_kill_9_then_resume_loses_and_duplicates_nothing(smoke, tmp_path):
    out, pids = tmp_path / "out", tmp_path / "pids"
    proc = subprocess.run([sys.executable, "-c", KILLED_GRID, str(out), str(pids),
                           str(KILL_AFTER)], capture_output=True, timeout=600)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()[-2000:]
    assert len(list((out / "runs").glob("*.json"))) == KILL_AFTER
    workers = [int(p) for p in pids.read_text().split()]
    assert workers, "the grid had worker processes"
    deadline = time.monotonic() + 30  # the kernel kills them at once; reaping takes a moment
    while any(_alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [p for p in workers if _alive(p)], "workers outlived the killed driver"
    assert main(["run", "--suite", "smoke", "--out", str(out), "--no-board"]) == 0
    files = sorted(p.name for p in (out / "runs").iterdir())
    assert files == sorted(p.name for p in (smoke / "out" / "runs").glob("*.json"))
    assert _results(out / "runs") == _results(smoke / "out" / "runs")
    # nothing half-written is left, and nothing of the killed run outside the output directory
    assert not [p for p in out.rglob(".*.tmp-*")]


@pytest.mark.slow
def test_ray_executor_gives_the_same_result_files(smoke, tmp_path):
    out = tmp_path / "ray"
    ray_sessions = Path(tempfile.gettempdir()) / "ray"  # Ray's own default: not used
    before = set(ray_sessions.iterdir()) if ray_sessions.is_dir() else set()
    code = main(["run", "--suite", "smoke", "--methods", "expert,random,bc", "--seeds", "1",
                 "--executor", "ray", "--workers", "2", "--out", str(out), "--no-board"])
    assert code == 0
    assert (set(ray_sessions.iterdir()) if ray_sessions.is_dir() else set()) == before
    ray_results = _results(out / "runs")
    local = _results(smoke / "out" / "runs")
    assert set(ray_results) == {"ring__expert__s0.json", "ring__random__s0.json",
                                "ring__bc__s0.json"}
    assert all(ray_results[k] == local[k] for k in ray_results)


def test_board_ranks_the_references_and_is_complete(smoke):
    board = smoke / "board"
    results = json.loads((board / "results.json").read_text())
    assert results["ranks"]["expert"] == 1 and results["order"][0] == "expert"
    assert results["references"]["ring/train"]["expert"]["error_on_policy"] == 0
    assert set(results["methods"]) == {"expert", "random", "constant_velocity", "bc", "dagger"}
    point, lower, upper = results["methods"]["expert"]["headline"]
    assert point == pytest.approx(1.0) and lower <= point <= upper
    assert results["methods"]["random"]["headline"][0] == pytest.approx(0.0, abs=1e-9)
    assert len(list((board / "runs").glob("*.json"))) == SMOKE_RUNS
    readme = (board / "README.md").read_text()
    assert "| 1 | expert |" in readme and "commit" in readme
    cost = results["cost"]  # what the board took, stated on it
    assert cost["runs"] == SMOKE_RUNS and 0 < cost["core_hours"] < 1
    assert f"All {SMOKE_RUNS} runs of every tier took" in readme
    assert results["commits"][0][:12] in readme
    assert set(results["methods"]["bc"]["metric_scores"]) >= {"error_on_policy", "c2st_auc",
                                                               "realism_meta", "position_rmse_4s"}
    for plot in ("families.png", "metrics.png", "position_rmse.png", "mistakes_so_far.png", "realism_ring.png",
                 "probability_of_improvement.png"):
        assert (board / "plots" / plot).stat().st_size > 5000


def _gfm_cells(line: str) -> list[str]:
    """The cells of a GitHub-flavoured Markdown table row (``\\|`` is a pipe inside a cell)."""
    return re.split(r"(?<!\\)\|", line.strip().removeprefix("|").removesuffix("|"))


def test_board_readme_tables_are_valid_gfm(smoke):
    """Issue 15: the ranked table had 13 header and 14 separator cells; GitHub rendered none."""
    lines = (smoke / "board" / "README.md").read_text().splitlines()
    tables = 0
    for i, line in enumerate(lines):
        if line.startswith("|") and (i == 0 or not lines[i - 1].startswith("|")):
            header, separator = _gfm_cells(line), _gfm_cells(lines[i + 1])
            assert all(re.fullmatch(r"-{3,}", c) for c in separator), lines[i + 1]
            assert len(separator) == len(header), (line, lines[i + 1])
            for row in itertools.takewhile(lambda r: r.startswith("|"), lines[i + 2:]):
                assert len(_gfm_cells(row)) == len(header), (line, row)
            tables += 1
    assert tables == 3  # ranked, per scenario, shift robustness
    text = "\n".join(lines)
    assert "**shift** is the headline on the scenario's shift splits" in text


def test_board_page_renders_in_headless_chromium(smoke, tmp_path):
    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} missing: scripts/test installs Debian's chromium package")
    from playwright.sync_api import sync_playwright

    errors: list[str] = []
    # chromium's own files (dconf's settings, its caches) go to the test's folder, not ~/.cache
    home = {k: str(tmp_path / "browser-home" / k.lower()) for k in
            ("HOME", "XDG_CACHE_HOME", "XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_RUNTIME_DIR")}
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, env={**os.environ, **home}, args=[
            "--no-sandbox", "--disable-gpu", "--disable-background-networking",
            "--disable-component-update", "--disable-sync", "--no-first-run"])
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto((smoke / "board" / "index.html").as_uri())
        page.wait_for_load_state("load")
        rows = page.locator("#board tbody tr").count()
        loaded = page.evaluate("[...document.images].every(i => i.complete && i.naturalWidth > 0)")
        images = page.evaluate("document.images.length")
        # every column of every table on the page, within the 1400 px window
        tables = page.evaluate("""[...document.querySelectorAll('table')].map(t => ({
            id: t.id, right: Math.max(...[...t.querySelectorAll('th')].map(
                c => c.getBoundingClientRect().right)), columns: t.rows[0].cells.length}))""")
        overflow = page.evaluate("document.documentElement.scrollWidth")
        headings = page.locator("h2").all_inner_texts()
        captions = page.locator("figcaption").all_inner_texts()
        shot = tmp_path / "board.png"
        page.screenshot(path=str(shot), full_page=True)
        browser.close()
    assert errors == []
    assert rows == 5 and loaded and images == 6  # 5 methods; 6 plots for one scenario
    assert [t["id"] for t in tables] == ["board", "per-scenario", "shift"]
    assert all(t["right"] <= 1400 for t in tables) and overflow <= 1400, tables
    assert tables[0]["columns"] == 13
    assert headings == ["Per scenario (train split, mean over seeds)",
                        "Shift robustness (headline per split, mean over seeds)",
                        "Validity checks (reported as measured)", "Figures"]
    assert len(captions) == 6 and all(len(c) > 80 for c in captions), captions
    assert shot.stat().st_size > 20_000
    assert (tmp_path / "browser-home" / "xdg_config_home" / "chromium").is_dir()  # its files went here


def test_bad_run_file_is_refused_and_the_board_is_kept(smoke, tmp_path, capsys):
    runs = tmp_path / "runs"
    shutil.copytree(smoke / "out" / "runs", runs)
    (runs / "ring__bc__s0.json").write_text('{"schema_version": 1, "run_id": ')
    board = tmp_path / "board"
    shutil.copytree(smoke / "board", board)
    before = (board / "results.json").read_bytes()
    code = main(["leaderboard", "build", "--suite", "smoke", "--runs", str(runs),
                 "--out", str(board)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "ring__bc__s0.json: not valid JSON" in err[0]
    assert (board / "results.json").read_bytes() == before


def test_verify_reproduces_and_catches_a_tampered_result(smoke, tmp_path, capsys):
    run = json.loads((smoke / "out" / "runs" / "ring__bc__s0.json").read_text())
    assert run["splits"]["train"]["curves"]["position_rmse"][-1] is None  # past the horizon
    assert main(["verify", str(smoke / "board"), "--sample", "2", "--seed", "3"]) == 0
    assert "2 of 2 runs reproduced" in capsys.readouterr().out
    runs = tmp_path / "runs"
    runs.mkdir()
    shutil.copy(smoke / "out" / "runs" / "ring__bc__s0.json", runs)
    data = json.loads((runs / "ring__bc__s0.json").read_text())
    data["splits"]["train"]["metrics"]["collision_rate"] += 0.25
    (runs / "ring__bc__s0.json").write_text(json.dumps(data))
    assert main(["verify", str(runs), "--sample", "1"]) == 1
    assert "DIFFERS at splits.train.metrics.collision_rate" in capsys.readouterr().out


def test_verify_compares_figures_not_what_a_result_records_of_its_scenario():
    """A transfer split made before its scenario's hash was recorded (the quick board's) still
    reproduces on its figures; a figure that differs is still caught."""
    from roadmimic.bench.grid.submissions import _close

    before = {"transfer:ring": {"scenario": "ring", "metrics": {"collision_rate": 0.1},
                                "wall_seconds": 3.0}}
    again = {"transfer:ring": {"scenario": "ring", "scenario_hash": "0123456789abcdef",
                               "metrics": {"collision_rate": 0.1}, "wall_seconds": 4.0}}
    assert _close(before, again, "splits.") is None
    again["transfer:ring"]["metrics"]["collision_rate"] = 0.2
    assert _close(before, again, "splits.") == "splits.transfer:ring.metrics.collision_rate"


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_cli_refuses_bad_arguments(tmp_path, capsys):
    assert main(["run", "--suite", "smoke", "--methods", "bc,wizard", "--out",
                 str(tmp_path / "o")]) == 2
    assert "--methods: 'wizard' is not a method of suite smoke" in capsys.readouterr().err
    assert main(["run", "--suite", "smoke", "--executor", "slurm"]) == 2
    assert "--executor" in capsys.readouterr().err
    assert main(["run", "--suite", "quick", "--tiers", "1e9", "--out", str(tmp_path / "o")]) == 2
    assert "--tiers: '1e9' is not a tier of suite quick (has: 1e5)" in capsys.readouterr().err
    assert main(["run", "--suite", "quick", "--scenarios", "ring,moon", "--out",
                 str(tmp_path / "o")]) == 2
    assert "--scenarios: 'moon' is not a scenario of suite quick" in capsys.readouterr().err
    for within, message in (("0", "must be in [1, 1000000], got 0"),
                            ("2h", "must be a whole number, got '2h'")):
        assert main(["run", "--suite", "smoke", "--within", within, "--out",
                     str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err
        assert f"--within {message}" in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o").exists()
    assert main(["leaderboard", "build", "--suite", "smoke", "--runs",
                 str(tmp_path / "none")]) == 2
    assert "no such directory" in capsys.readouterr().err


def test_board_needs_reference_runs(smoke, tmp_path):
    runs = tmp_path / "runs"
    runs.mkdir()
    for f in (smoke / "out" / "runs").glob("ring__bc__*.json"):
        shutil.copy(f, runs)
    with pytest.raises(scores.LeaderboardError, match="no expert and random runs"):
        leaderboard.build("smoke", [runs], tmp_path / "board")


@pytest.mark.slow
def test_perf_grid_reports_wall_time_per_worker_count(capsys):
    assert main(["perf", "grid", "--suite", "smoke", "--methods", "expert,random", "--seeds",
                 "1", "--workers", "1,2", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["workers"] for r in rows] == [1, 2]
    assert all(r["runs"] == 2 and r["seconds"] > 0 for r in rows)
    assert rows[0]["speedup"] == 1.0
    assert rows[1]["speedup"] == pytest.approx(rows[0]["seconds"] / rows[1]["seconds"])


@pytest.mark.slow
def test_board_files_are_the_same_whatever_the_hash_seed(smoke, tmp_path):
    built = []
    for hash_seed in ("1", "2"):
        out = tmp_path / f"board{hash_seed}"
        subprocess.run([sys.executable, "-m", "roadmimic.bench.cli", "leaderboard", "build", "--suite",
                        "smoke", "--runs", str(smoke / "out" / "runs"), "--out", str(out),
                        "--reps", "200"], check=True, capture_output=True,
                       env={**os.environ, "PYTHONHASHSEED": hash_seed})
        built.append(((out / "results.json").read_bytes(), (out / "README.md").read_bytes()))
    assert built[0] == built[1]


def test_board_of_a_suite_run_in_parts_takes_the_scenarios_asked_for(smoke, tmp_path, capsys):
    """``leaderboard build --scenarios``: a standard grid run in parts is put on the board
    scenario by scenario, as each completes; runs of the others in the same directory are left
    out, and the README says which. Here a second scenario's runs are the ring's renamed."""
    runs = tmp_path / "runs"
    runs.mkdir()
    for f in (smoke / "out" / "runs").glob("*.json"):
        shutil.copy(f, runs)
        data = json.loads(f.read_text())
        data["scenario"]["name"] = data["spec"]["scenario"] = "half_done"
        data["run_id"] = data["run_id"].replace("ring__", "half_done__")
        (runs / f.name.replace("ring__", "half_done__")).write_text(json.dumps(data))
    board = tmp_path / "board"
    assert main(["leaderboard", "build", "--suite", "smoke", "--runs", str(runs), "--out",
                 str(board), "--reps", "200", "--scenarios", "ring", "--json"]) == 0
    capsys.readouterr()
    built = json.loads((board / "results.json").read_text())
    assert {r["scenario"]["name"] for r in built["runs"]} == {"ring"}
    assert len(built["runs"]) == SMOKE_RUNS and built["scenarios"] == ["ring"]
    assert ("Left out of this board (`leaderboard build --scenarios`), though runs exist: "
            "half_done.") in (board / "README.md").read_text()
    assert ("<p>Left out of this board (<code>leaderboard build --scenarios</code>), though runs "
            "exist: half_done.</p>") in (board / "index.html").read_text()
    before = (board / "results.json").read_bytes()
    assert main(["leaderboard", "build", "--suite", "smoke", "--runs", str(runs), "--out",
                 str(board), "--scenarios", "ring,moon"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["roadmimic: error: --scenarios: 'moon' is not a scenario of suite smoke (has: ring)"]
    assert (board / "results.json").read_bytes() == before


def test_a_method_short_of_a_scenario_or_a_seed_is_not_ranked(smoke, tmp_path):
    """The IQM over scenario x seed weighs scenarios by their runs: a method with one seed where
    the others have two, or without a scenario, would be ranked on other terms than the rest.
    It is listed as not ranked, with what is missing."""
    runs = tmp_path / "runs"
    runs.mkdir()
    for f in (smoke / "out" / "runs").glob("*.json"):
        shutil.copy(f, runs)
        if f.name.startswith(("ring__dagger__", "ring__bc__s1")):
            continue  # the second scenario has no dagger and only seed 0 of bc
        data = json.loads(f.read_text())
        data["scenario"]["name"] = data["spec"]["scenario"] = "other"
        data["run_id"] = data["run_id"].replace("ring__", "other__")
        (runs / f.name.replace("ring__", "other__")).write_text(json.dumps(data))
    board = leaderboard.build("smoke", [runs], tmp_path / "board", reps=200)
    assert board["incomplete"] == {"bc": ["other: seed 1"], "dagger": ["other"]}
    assert set(board["ranks"]) == {"expert", "random", "constant_velocity"}
    note = ("Not ranked (runs missing: a scenario, or a seed its other scenarios have): "
            "bc (other: seed 1), dagger (other)")
    assert note in (tmp_path / "board" / "README.md").read_text()
    assert f"<p>{note}</p>" in (tmp_path / "board" / "index.html").read_text()  # the page too
