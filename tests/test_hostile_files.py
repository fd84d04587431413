"""The corpus of hostile files and arguments: every bad value is refused before any work starts,
with exit 2 and one line per problem naming the field (or the option), never a traceback, and
nothing written. Each table is one area; ``AREAS`` counts the cases of each."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from gymnasium import spaces

from roadmimic import agents
from roadmimic.bench.cli import main
from roadmimic.bench.grid.submissions import SubmissionError, load_submission
from roadmimic.bench.runs.suites import SuiteError, load_suite
from roadmimic.core.userinput import InputError
from roadmimic.data import datasets
from roadmimic.envs import ScenarioError, load_scenario
from roadmimic.envs.scenario import SCENARIO_DIR
from tests.helpers import SUBMISSION, edit_config

ROOT = Path(__file__).resolve().parent.parent
SMOKE = (ROOT / "bench" / "suites" / "smoke.yaml").read_text()
RING = (SCENARIO_DIR / "ring.yaml").read_text()
BOMB = ("  a: &a [1,1,1,1,1,1,1,1,1]\n  b: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a]\n"
        "  c: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b]\n  d: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c]\n"
        "  e: &e [*d,*d,*d,*d,*d,*d,*d,*d,*d]\n  f: [*e,*e,*e,*e,*e,*e,*e,*e,*e]\n")
DEEP = "[" * 5000 + "]" * 5000


def _refused_by_cli(argv: list[str], capsys, needle: str) -> list[str]:
    """Exit 2, one ``roadmimic: error:`` line per problem, ``needle`` in one of them."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert lines and all(line.startswith("roadmimic: error: ") for line in lines), err
    assert "Traceback" not in err
    assert any(needle in line for line in lines), lines
    return lines


def _sub(old: str, new: str, count: int = 1):
    def change(text: str) -> str:
        assert old in text, old
        return text.replace(old, new, count)
    return change


# --- suites --------------------------------------------------------------------------------------

SUITE_CASES = [
    ("duplicate key", lambda t: t + "seeds: 3\n", "seeds: duplicate key"),
    ("unknown key, evaluation", _sub("horizons: [1, 2, 4, 900]}", "horizons: [1, 2, 4, 900], colour: red}"),
     "evaluation.colour: unknown field"),
    ("unknown key, scenario item", _sub("splits: [train, crowded]}", "splits: [train, crowded], weather: rain}"),
     "scenarios[0].weather: unknown field"),
    ("unknown key, demonstrations", _sub("{episodes: 2, seed: 0}", "{episodes: 2, seed: 0, extra: 1}"),
     "demonstrations.extra: unknown field"),
    ("unknown key, budget", _sub("budget: {env_steps", "budget: {gpu_hours: 1, env_steps"),
     "budget.gpu_hours: unknown field"),
    ("unknown key, settings", _sub("bc: {epochs: 4", "bc: {wings: 2, epochs: 4"), "settings.bc.wings: unknown field"),
    ("duplicate method", _sub("methods: [expert, random,", "methods: [expert, expert, random,"),
     "methods: 'expert' appears twice"),
    ("duplicate scenario", _sub("  - {name: ring, splits: [train, crowded]}\n",
                                "  - {name: ring, splits: [train, crowded]}\n  - ring\n"),
     "scenarios[1].name: 'ring' appears twice"),
    ("duplicate split", _sub("splits: [train, crowded]", "splits: [train, crowded, train]"),
     "scenarios[0].splits: 'train' appears twice"),
    ("name with a trailing newline", _sub("name: smoke", 'name: "smoke\\n"'), "name: expected a plain name"),
    ("name climbing out", _sub("name: smoke", "name: ../../evil"), "name: expected a plain name"),
    ("scenario as a path", _sub("{name: ring,", "{name: ../envs/scenarios/ring,"),
     "scenarios[0].name: expected a plain name"),
    ("split as a path", _sub("splits: [train, crowded]", "splits: [train, ../x]"),
     "scenarios[0].splits[1]: expected a plain name"),
    ("alias bomb in settings", _sub("settings:\n", "settings:\n" + BOMB), "alias bomb"),
    ("over the size cap", lambda t: t + "# " + "x" * 1_100_000 + "\n", "more than 1000000"),
    ("nested thousands deep", _sub("description: Seconds-long", f"description: {DEEP}\nx: "),
     "nested more than"),
    ("hidden: []", _sub("hidden: [32, 32]}", "hidden: []}"), "settings.bc.hidden: needs at least 1 item"),
    ("hidden: [10^18]", _sub("hidden: [32, 32]}", "hidden: [1000000000000000000]}"),
     "settings.bc.hidden[0]: must be <= 4096"),
    ("hidden: [1e18] as a float", _sub("hidden: [32, 32]}", "hidden: [1.0e+18]}"),
     "settings.bc.hidden[0]: expected an integer, got a number"),
    ("hidden width not whole", _sub("hidden: [32, 32]}", "hidden: [32, 32.5]}"),
     "settings.bc.hidden[1]: expected an integer"),
    ("batch_size: 10^18", _sub("bc: {epochs: 4", "bc: {batch_size: 1000000000000000000, epochs: 4"),
     "settings.bc.batch_size: must be <= 65536"),
    ("bins: 10^12", _sub("bc: {epochs: 4", "bc: {bins: 1000000000000, epochs: 4"),
     "settings.bc.bins: must be <= 1001"),
    ("patience: -3", _sub("bc: {epochs: 4", "bc: {patience: -3, epochs: 4"), "settings.bc.patience: must be >= 0"),
    ("learning_rate: .nan", _sub("bc: {epochs: 4", "bc: {learning_rate: .nan, epochs: 4"),
     "settings.bc.learning_rate: must be a finite number"),
    ("learning_rate negative", _sub("bc: {epochs: 4", "bc: {learning_rate: -0.1, epochs: 4"),
     "settings.bc.learning_rate: must be > 0"),
    ("epochs: true", _sub("bc: {epochs: 4", "bc: {epochs: true"), "settings.bc.epochs: expected an integer, got a boolean"),
    ("settings not a mapping", _sub("bc: {epochs: 4, hidden: [32, 32]}", "bc: 5"), "settings.bc: expected a mapping"),
    ("settings of a method not in the suite", _sub("settings:\n", "settings:\n  gail: {}\n"),
     "settings.gail: not one of this suite's methods"),
    ("demonstration episodes 10^9", _sub("{episodes: 2, seed: 0}", "{episodes: 1000000000, seed: 0}"),
     "demonstrations.episodes: must be <= 10000"),
    ("seeds 10^12", _sub("seeds: 2", "seeds: 1000000000000"), "seeds: must be <= 100"),
    ("evaluation episodes 10^9", _sub("{episodes: 1, seed: 1000", "{episodes: 1000000000, seed: 1000"),
     "evaluation.episodes: must be <= 10000"),
    ("horizons: [.inf]", _sub("horizons: [1, 2, 4, 900]", "horizons: [.inf]"),
     "evaluation.horizons[0]: must be a finite number"),
    ("horizons: [0]", _sub("horizons: [1, 2, 4, 900]", "horizons: [0]"), "evaluation.horizons[0]: must be > 0"),
    ("evaluation.seed 1e20", _sub("seed: 1000", "seed: 100000000000000000000"), "evaluation.seed: must be <="),
    ("budget negative", _sub("env_steps: 2000", "env_steps: -5"), "budget.env_steps: must be >= 0"),
    ("version 0", _sub("version: 1", "version: 0"), "version: must be >= 1"),
    ("description too long", _sub("description: Seconds-long", "description: " + "x" * 5000), "longer than 1000"),
    ("python tag", _sub("seeds: 2", "seeds: !!python/object/apply:os.system ['echo pwned']"), "is not allowed"),
    ("local tag", _sub("seeds: 2", "seeds: !include /etc/passwd"), "is not allowed"),
    ("merge key", _sub("evaluation: {episodes", "evaluation: {<<: {seed: 1}, episodes"), "merge keys (<<) are not supported"),
    ("non-string key", lambda t: t + "3: three\n", "keys must be strings"),
    ("a list, not a mapping", lambda t: "- a\n- b\n", "must be a mapping"),
    ("two documents", lambda t: t + "---\nname: other\n", "exactly one YAML document"),
    ("empty", lambda t: "", "exactly one YAML document"),
]


@pytest.mark.parametrize("change, needle", [c[1:] for c in SUITE_CASES], ids=[c[0] for c in SUITE_CASES])
def test_hostile_suite_is_refused(tmp_path, capsys, change, needle):
    bad = tmp_path / "bad.yaml"
    bad.write_text(change(SMOKE))
    with pytest.raises(SuiteError) as info:
        load_suite(bad)
    assert needle in str(info.value)
    _refused_by_cli(["run", "--suite", str(bad), "--out", str(tmp_path / "out")], capsys, needle)
    assert not (tmp_path / "out").exists()


def test_suite_that_is_not_utf8_or_not_a_file(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_bytes(b"name: \xff\xfe\n")
    _refused_by_cli(["run", "--suite", str(bad)], capsys, "cannot read as UTF-8")
    (tmp_path / "dir.yaml").mkdir()
    _refused_by_cli(["run", "--suite", str(tmp_path / "dir.yaml")], capsys, "is a directory")
    _refused_by_cli(["run", "--suite", "../smoke"], capsys, "no such suite")


# --- submissions ---------------------------------------------------------------------------------


SUBMISSION_CASES = [
    ("duplicate key", lambda t: t + "name: other\n", "name: duplicate key"),
    ("unknown key, agent", _sub("  method: bc\n", "  method: bc\n  colour: red\n"), "agent.colour: unknown field"),
    ("unknown top key", lambda t: t + "run: rm -rf /\n", "run: unknown field"),
    ("name with a trailing newline", _sub("name: bc-small", 'name: "bc-small\\n"'), "name: expected a plain name"),
    ("name climbing out", _sub("name: bc-small", "name: ../../evil"), "name: expected a plain name"),
    ("over the size cap (50 MB)", lambda t: t + "# " + "x" * 1_100_000 + "\n", "more than 1000000"),
    ("alias bomb in settings", _sub("  settings: {epochs: 3, hidden: [16, 16]}\n", "  settings:\n" + BOMB.replace("  ", "    ")),
     "alias bomb"),
    ("nested thousands deep", lambda t: t + f"description: {DEEP}\n", "nested more than"),
    ("hidden: [0]", _sub("hidden: [16, 16]", "hidden: [0]"), "agent.settings.hidden[0]: must be >= 1"),
    ("learning_rate: .inf", _sub("epochs: 3", "epochs: 3, learning_rate: .inf"),
     "agent.settings.learning_rate: must be a finite number"),
    ("settings not a mapping", _sub("settings: {epochs: 3, hidden: [16, 16]}", "settings: 5"),
     "agent.settings: expected a mapping"),
    ("seeds 10^9", _sub("seeds: 1", "seeds: 1000000000"), "seeds: must be <= 100"),
    ("blank author", _sub("[Test Author]", "['  ']"), "authors[0]: expected a name"),
    ("entry point without a class", _sub("method: bc", "entry_point: os.system"), "agent.entry_point: expected module:Class"),
    ("entry point with two colons", _sub("method: bc", "entry_point: 'a:b:c'"), "agent.entry_point: expected module:Class"),
    ("entry point climbing out", _sub("method: bc", "entry_point: '../x:Y'"), "agent.entry_point: expected module:Class"),
    ("suite as a path", _sub("suite: smoke", "suite: ../smoke"), "suite: expected a plain name"),
    ("python tag in settings", _sub("epochs: 3", "epochs: !!python/object/apply:os.system ['id']"), "is not allowed"),
    ("description too long", lambda t: t + "description: " + "x" * 3000 + "\n", "longer than 2000"),
    ("empty", lambda t: "", "exactly one YAML document"),
]


@pytest.mark.parametrize("change, needle", [c[1:] for c in SUBMISSION_CASES],
                         ids=[c[0] for c in SUBMISSION_CASES])
def test_hostile_submission_is_refused(tmp_path, capsys, monkeypatch, change, needle):
    monkeypatch.chdir(tmp_path)
    sub = tmp_path / "sub.yaml"
    sub.write_text(change(SUBMISSION))
    with pytest.raises(SubmissionError) as info:
        load_submission(sub)
    assert needle in str(info.value)
    _refused_by_cli(["submit", str(sub), "--out", str(tmp_path / "out")], capsys, needle)
    assert not (tmp_path / "out").exists() and not (tmp_path / "leaderboards").exists()


def test_submission_that_is_not_a_yaml_file(tmp_path, capsys):
    (tmp_path / "sub.txt").write_text(SUBMISSION)
    _refused_by_cli(["submit", str(tmp_path / "sub.txt")], capsys, "expected a .yaml submission file")
    (tmp_path / "dir.yaml").mkdir()
    _refused_by_cli(["submit", str(tmp_path / "dir.yaml")], capsys, "is a directory")


# --- scenarios ----------------------------------------------------------------------------------

SCENARIO_CASES = [
    ("name climbing out", _sub("name: ring", "name: ../evil"), "name: expected a plain name"),
    ("name with a trailing newline", _sub("name: ring", 'name: "ring\\n"'), "name: expected a plain name"),
    ("nested thousands deep", lambda t: t + f"extra: {DEEP}\n", "nested more than"),
    ("over the size cap", lambda t: t + "# " + "x" * 1_100_000 + "\n", "more than 1000000"),
    ("merge key", _sub("road:\n", "road:\n  <<: {lanes: 2}\n"), "merge keys (<<) are not supported"),
    ("non-string key", lambda t: t + "7: seven\n", "keys must be strings"),
    ("infinite number", _sub("length: 260", "length: .inf"), "road.length: must be a finite number"),
    ("text too long", _sub("description: Single-lane", "description: " + "x" * 20_000), "longer than 10000"),
]


@pytest.mark.parametrize("change, needle", [c[1:] for c in SCENARIO_CASES], ids=[c[0] for c in SCENARIO_CASES])
def test_hostile_scenario_is_refused(tmp_path, capsys, change, needle):
    bad = tmp_path / "bad.yaml"
    bad.write_text(change(RING))
    with pytest.raises(ScenarioError) as info:
        load_scenario(bad)
    assert needle in str(info.value)
    _refused_by_cli(["scenarios", "validate", str(bad)], capsys, needle)


def test_scenario_that_is_not_utf8(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_bytes(RING.encode() + b"\nx: \xff\n")
    _refused_by_cli(["scenarios", "validate", str(bad)], capsys, "cannot read as UTF-8")


# --- datasets -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, scenario_copy):
    root = tmp_path_factory.mktemp("hostile_dataset")
    scenario = scenario_copy(root, "ring", 5)
    out = root / "demos"
    datasets.generate(scenario, split="train", episodes=1, seed=3, out=out)
    return out


def _meta(change):
    def apply(target: Path) -> None:
        file = target / datasets.META_FILE
        meta = json.loads(file.read_text())
        change(meta)
        file.write_text(json.dumps(meta))
    return apply


def _data(column: str, change):
    """Rewrite one column of the data, then make the checksums match again."""
    def apply(target: Path) -> None:
        file = target / datasets.DATA_FILE
        parquet = pq.ParquetFile(file)
        schema = parquet.schema_arrow
        with pq.ParquetWriter(file.with_suffix(".new"), schema) as writer:
            for group in range(parquet.metadata.num_row_groups):
                table = parquet.read_row_group(group)
                values = table.column(column).to_pylist()
                change(values)
                index = schema.get_field_index(column)
                table = table.set_column(index, schema.field(index),
                                         pa.array(values, type=schema.field(index).type))
                writer.write_table(table)
        file.with_suffix(".new").replace(file)
        meta_file = target / datasets.META_FILE
        meta = json.loads(meta_file.read_text())
        meta["files"][datasets.DATA_FILE] = {"sha256": datasets._sha256(file),
                                             "bytes": file.stat().st_size}
        meta_file.write_text(json.dumps(meta))
    return apply


def _set(values, row, item, value):
    values[row] = list(values[row])
    values[row][item] = value


def _text(old: str, new: str):
    def apply(target: Path) -> None:
        file = target / datasets.META_FILE
        text = file.read_text()
        assert old in text, old
        file.write_text(text.replace(old, new, 1))
    return apply


DATASET_CASES = [
    ("NaN observation", _data("obs", lambda v: _set(v, 0, 0, float("nan"))), "obs: holds NaN or infinite values"),
    ("infinite next observation", _data("next_obs", lambda v: _set(v, 1, 2, float("inf"))),
     "next_obs: holds NaN or infinite values"),
    ("NaN reward", _data("reward", lambda v: v.__setitem__(0, float("nan"))), "reward: holds NaN"),
    ("action outside the space", _data("action", lambda v: _set(v, 0, 0, 99)), "action: [99, "),
    ("negative action", _data("action", lambda v: _set(v, 2, 1, -1)), "is not in MultiDiscrete"),
    ("rows of another episode", _data("episode", lambda v: v.__setitem__(0, 5)), "rows of another episode"),
    ("scenario name that does not match", _meta(lambda m: m["scenario"].update(name="merge")),
     "scenario.name: says 'merge'"),
    ("scenario name climbing out", _meta(lambda m: m["scenario"].update(name="../../x")),
     "scenario.name: expected a plain name"),
    ("files entry outside the directory", _meta(lambda m: m["files"].update({"../../etc/passwd": m["files"]["transitions.parquet"]})),
     "is not one of transitions.parquet"),
    ("spaces missing", _meta(lambda m: m.pop("spaces")), "spaces: missing required field"),
    ("observation shape not a list", _meta(lambda m: m["spaces"]["observation"].update(shape="ten")),
     "spaces.observation.shape: expected a list"),
    ("observation shape zero", _meta(lambda m: m["spaces"]["observation"].update(shape=[0])),
     "spaces.observation.shape[0]: must be >= 1"),
    ("observation shape of another scenario", _meta(lambda m: m["spaces"]["observation"].update(shape=[99])),
     "spaces.observation.shape: [99], but scenario ring observes"),
    ("action space of 10^12 categories", _meta(lambda m: m["spaces"]["action"].update(nvec=[10**12, 3])),
     "spaces.action.nvec[0]: must be <= 10000"),
    ("episode seed not a number", _meta(lambda m: m.update(episode_seeds=["a"])), "episode_seeds[0]: expected an integer"),
    ("episode seed not whole", _meta(lambda m: m.update(episode_seeds=[1.5])), "episode_seeds[0]: expected an integer"),
    ("episode seeds that do not match the count", _meta(lambda m: m.update(episode_seeds=[1, 2])),
     "episode_seeds: 2 seeds for 1 episodes"),
    ("negative count", _meta(lambda m: m["counts"].update(transitions=-1)), "counts.transitions: must be >= 0"),
    ("unknown schema version", _meta(lambda m: m.update(schema_version=99)), "schema_version: 99 is not one of 1"),
    ("kind of another file", _meta(lambda m: m.update(kind="roadmimic.policy")), "kind: 'roadmimic.policy' is not one of"),
    ("unknown field", _meta(lambda m: m.update(command="rm -rf /")), "command: unknown field"),
    ("NaN token", _text('"seed": 3', '"seed": NaN'), "not valid JSON (NaN is not a JSON number)"),
    ("duplicate key", _text('"seed": 3', '"seed": 3, "seed": 4'), "duplicate key 'seed'"),
    ("nested thousands deep", _meta(lambda m: m["summary"].update(deep=json.loads("[" * 100 + "]" * 100))),
     "nested more than"),
]


@pytest.mark.parametrize("change, needle", [c[1:] for c in DATASET_CASES], ids=[c[0] for c in DATASET_CASES])
def test_hostile_dataset_is_refused(dataset, tmp_path, capsys, change, needle):
    import shutil

    target = tmp_path / "demos"
    shutil.copytree(dataset, target)
    change(target)
    with pytest.raises(datasets.DatasetError) as info:
        datasets.check(target)
    assert needle in str(info.value)
    _refused_by_cli(["demos", "check", str(target)], capsys, needle)


def test_dataset_files_that_are_not_regular_files(dataset, tmp_path, capsys):
    import shutil

    target = tmp_path / "demos"
    shutil.copytree(dataset, target)
    (target / datasets.DATA_FILE).unlink()
    (target / datasets.DATA_FILE).symlink_to("/dev/zero")
    _refused_by_cli(["demos", "check", str(target)], capsys, "not a regular file")
    (target / datasets.META_FILE).unlink()
    (target / datasets.META_FILE).mkdir()
    _refused_by_cli(["demos", "check", str(target)], capsys, "is a directory")


# --- RunResults ----------------------------------------------------------------------------------


@pytest.fixture
def runs(smoke, tmp_path):
    """The references of the smoke grid, seed 0 (so that ``verify --sample 2`` reads both
    files), in ``out/runs``, and the grid's board in ``board``."""
    import shutil

    root = tmp_path / "references"
    (root / "out" / "runs").mkdir(parents=True)
    for run in ("ring__expert__s0", "ring__random__s0"):
        shutil.copy(smoke / "out" / "runs" / f"{run}.json", root / "out" / "runs")
    shutil.copytree(smoke / "board", root / "board")
    return root


def _result(change):
    def apply(path: Path) -> None:
        data = json.loads(path.read_text())
        change(data)
        path.write_text(json.dumps(data))
    return apply


def _result_text(old: str, new: str):
    def apply(path: Path) -> None:
        text = path.read_text()
        assert old in text, old
        path.write_text(text.replace(old, new, 1))
    return apply


def _metrics(data):
    return data["splits"]["train"]["metrics"]


RESULT_CASES = [
    ("NaN metric", _result_text('"collision_rate": 0.0', '"collision_rate": NaN'), "not valid JSON (NaN"),
    ("-Infinity metric", _result_text('"collision_rate": 0.0', '"collision_rate": -Infinity'), "not valid JSON (-Infinity"),
    ("1e999 metric", _result_text('"collision_rate": 0.0', '"collision_rate": 1e999'),
     "splits.train.metrics.collision_rate: must be a finite number"),
    ("metric that is text", _result(lambda d: _metrics(d).update(progress="high")),
     "splits.train.metrics.progress: expected a number"),
    ("metric that is a boolean", _result(lambda d: _metrics(d).update(progress=True)), "expected a number, got a boolean"),
    ("unknown schema version", _result(lambda d: d.update(schema_version=2)), "schema_version: 2 is not one of 1"),
    ("method that is a list", _result(lambda d: d.update(method=["expert"])), "method: expected a string"),
    ("method climbing out", _result(lambda d: d.update(method="../evil")), "method: expected a plain name"),
    ("suite with a newline", _result(lambda d: d.update(suite="smoke\n")), "suite: expected a plain name"),
    ("missing curves", _result(lambda d: d["splits"]["train"].pop("curves")), "splits.train.curves: missing required field"),
    ("curve of the wrong type", _result(lambda d: d["splits"]["train"]["curves"].update(position_rmse="x")),
     "splits.train.curves.position_rmse: expected a list"),
    ("missing train split", _result(lambda d: d["splits"].pop("train")), "splits.train: missing"),
    ("run id of another run", _result(lambda d: d.update(run_id="ring__expert__s7")), "run_id: 'ring__expert__s7' does not match"),
    ("spec of another run", _result(lambda d: d["spec"].update(method="bc")), "spec.method: 'bc' differs"),
    ("agent that is neither", _result(lambda d: d["spec"].update(agent="os.system")),
     "spec.agent: 'os.system' is neither a method nor an entry point"),
    ("missing spec", _result(lambda d: d.pop("spec")), "spec: missing required field"),
    ("negative resources", _result(lambda d: d["resources"].update(env_steps=-1)), "resources.env_steps: must be >= 0"),
    ("checksum that is not one", _result(lambda d: d["provenance"].update(dataset_sha256={"x": "zz"})),
     "provenance.dataset_sha256.x: expected 64 hexadecimal digits"),
    ("scenario hash that is not one", _result(lambda d: d["splits"]["train"].update(scenario_hash="../x")),
     "splits.train.scenario_hash: expected 16 hexadecimal digits"),
    ("duplicate key", _result_text('"seed": 0,', '"seed": 0, "seed": 1,'), "duplicate key 'seed'"),
    ("nested thousands deep", _result(lambda d: d.update(extra=json.loads("[" * 100 + "]" * 100))), "nested more than"),
    ("over the size cap", lambda path: path.write_text(path.read_text() + " " * 21_000_000), "more than 20000000"),
    ("not an object", lambda path: path.write_text("[1, 2]"), "<root>: expected a mapping"),
]


@pytest.mark.parametrize("change, needle", [c[1:] for c in RESULT_CASES], ids=[c[0] for c in RESULT_CASES])
def test_hostile_run_result_is_refused_and_the_board_kept(runs, tmp_path, capsys, change, needle):
    import shutil

    shutil.copytree(runs / "out" / "runs", tmp_path / "runs")
    board = tmp_path / "board"
    shutil.copytree(runs / "board", board)
    before = {p.relative_to(board): p.read_bytes() for p in board.rglob("*") if p.is_file()}
    change(tmp_path / "runs" / "ring__expert__s0.json")
    _refused_by_cli(["leaderboard", "build", "--suite", "smoke", "--runs", str(tmp_path / "runs"),
                     "--out", str(board)], capsys, needle)
    after = {p.relative_to(board): p.read_bytes() for p in board.rglob("*") if p.is_file()}
    assert after == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    _refused_by_cli(["verify", str(tmp_path / "runs"), "--sample", "2"], capsys, needle)


@pytest.mark.parametrize("entry_point", ["this:Zen", "adv_pwn:PwnAgent"])
def test_verify_never_imports_code_a_run_result_names(runs, tmp_path, capsys, monkeypatch,
                                                      entry_point):
    import shutil

    (tmp_path / "adv_pwn.py").write_text(f"open({str(tmp_path / 'pwned')!r}, 'w').write('x')\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    shutil.copytree(runs / "out" / "runs", tmp_path / "runs")
    _result(lambda d: d["spec"].update(agent=entry_point))(tmp_path / "runs" / "ring__expert__s0.json")
    _result(lambda d: d["spec"].update(agent=entry_point))(tmp_path / "runs" / "ring__random__s0.json")
    lines = _refused_by_cli(["verify", str(tmp_path / "runs"), "--sample", "1"], capsys,
                            f"spec.agent: names code to run ({entry_point})")
    assert "--agent module:Class" in lines[0]
    assert not (tmp_path / "pwned").exists() and "adv_pwn" not in sys.modules
    assert "Beautiful is better" not in capsys.readouterr().out
    _refused_by_cli(["verify", str(tmp_path / "runs"), "--agent", "not an entry point"], capsys,
                    "--agent: expected module:Class")


# --- policy directories --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    root = tmp_path_factory.mktemp("hostile_policy")
    agent = agents.make_agent("bc", hidden=(8,))
    agent.observation_space = spaces.Box(-10, 10, (4,), np.float32)
    agent.action_space = spaces.MultiDiscrete([10, 3])
    agent._build()
    agent.save(root / "policy")
    return root / "policy"


POLICY_CASES = [
    ("hidden: [10^12]", edit_config(lambda c: c["config"].update(hidden=[10**12])), "config.hidden[0]: must be <= 4096"),
    ("history: 10^9", edit_config(lambda c: c["config"].update(history=10**9)), "config.history: must be <= 64"),
    ("nvec: [10^12, 3]", edit_config(lambda c: c["action_space"].update(nvec=[10**12, 3])),
     "action_space.nvec[0]: must be <= 10000"),
    ("Discrete of 10^9", edit_config(lambda c: c.update(action_space={"type": "Discrete", "n": 10**9})),
     "action_space.n: must be <= 10000"),
    ("Box of 10^9 elements", edit_config(lambda c: c["observation_space"].update(shape=[10**9])),
     "observation_space.shape[0]: must be <= 100000"),
    ("Box bounds that do not fit the shape", edit_config(lambda c: c["observation_space"].update(shape=[7])),
     "observation_space: a Box of shape [7] needs 7 low and high bounds"),
    ("space of an unknown type", edit_config(lambda c: c["observation_space"].update(type="Tuple")),
     "observation_space.type: 'Tuple' is not one of"),
    ("method that is a list", edit_config(lambda c: c.update(method=["bc"])), "method: expected a string"),
    ("unknown method", edit_config(lambda c: c.update(method="sac")), "method: unknown method 'sac'"),
    ("negative seed", edit_config(lambda c: c.update(seed=-1)), "seed: must be >= 0"),
    ("unknown field", edit_config(lambda c: c.update(run="rm -rf /")), "run: unknown field"),
    ("usage of the wrong type", edit_config(lambda c: c["usage"].update(env_steps="many")), "usage.env_steps: expected an integer"),
    ("curve that is not a list", edit_config(lambda c: c.update(curve={"loss": 1})), "curve: expected a list"),
    ("config that is not a mapping", edit_config(lambda c: c.update(config=[1])), "config: expected a mapping"),
    ("setting the method refuses", edit_config(lambda c: c["config"].update(head="bogus")), "head must be one of"),
    ("nested thousands deep", edit_config(lambda c: c["extra"].update(deep=json.loads("[" * 100 + "]" * 100))),
     "nested more than"),
    ("NaN token", lambda t: (t / "config.json").write_text((t / "config.json").read_text().replace('"seed": 0', '"seed": NaN')),
     "not valid JSON (NaN"),
    ("weights that are not safetensors", lambda t: (t / "weights.safetensors").write_bytes(b"\x80\x04pickle"),
     "weights.safetensors"),
]


@pytest.mark.parametrize("change, needle", [c[1:] for c in POLICY_CASES], ids=[c[0] for c in POLICY_CASES])
def test_hostile_policy_directory_is_refused(policy, tmp_path, capsys, change, needle):
    import shutil

    target = tmp_path / "policy"
    shutil.copytree(policy, target)
    change(target)
    with pytest.raises(agents.AgentFileError) as info:
        agents.load_agent(target)
    assert needle in str(info.value)
    _refused_by_cli(["evaluate", str(target), "ring", "--episodes", "1", "--seed", "0", "--out",
                     str(tmp_path / "r.json")], capsys, needle)
    assert not (tmp_path / "r.json").exists()


# --- command-line values -------------------------------------------------------------------------

CLI_CASES = [
    (["demos", "generate", "ring", "--episodes", "1e9", "--seed", "0", "--out", "x"], "--episodes must be a whole number"),
    (["demos", "generate", "ring", "--episodes", "1000000000", "--seed", "0", "--out", "x"], "--episodes must be in [1, 10000]"),
    (["demos", "generate", "ring", "--episodes", "1", "--seed", "2147483648", "--out", "x"], "--seed must be in"),
    (["run", "--suite", "smoke", "--seeds", "1000000000000"], "--seeds must be in [1, 100]"),
    (["leaderboard", "build", "--suite", "smoke", "--reps", "1000000000000"], "--reps must be in [1, 100000]"),
    (["run", "--suite", "smoke", "--workers", "100000"], "--workers must be in [1, 256]"),
    (["submit", "x.yaml", "--time-limit", "nan"], "--time-limit must be in"),
    (["submit", "x.yaml", "--time-limit", "-1"], "--time-limit must be in"),
    (["submit", "x.yaml", "--memory-limit", "0"], "--memory-limit must be in"),
    (["verify", "x", "--sample", "0"], "--sample must be in"),
    (["scenarios", "preview", "ring", "--out", "x.gif", "--steps", "100000000"], "--steps must be in"),
    (["perf", "grid", "--workers", "0,1"], "--workers must be whole numbers"),
    (["train", "bc", "ring", "--demos", "d", "--out", "p", "--seed", "0", "--set", "hidden=&a [*a]"],
     "--set hidden: cannot read value"),
    (["train", "bc", "ring", "--demos", "d", "--out", "p", "--seed", "0", "--set", "hidden=!!python/name:os.system"],
     "--set hidden: cannot read value"),
    (["train", "bc", "ring", "--demos", "d", "--out", "p", "--seed", "0", "--set", "epochs=1e18"],
     "--set epochs: expected an integer"),
    (["train", "bc", "ring", "--demos", "d", "--out", "p", "--seed", "0", "--set", "noequals"],
     "--set: expected key=value"),
    (["train", "bc", "ring", "--demos", "d", "--out", "p", "--seed", "0", "--budget", "env_steps=1e999"],
     "--budget env_steps: expected an integer"),
    (["train", "bc", "ring", "--demos", "d", "--out", "p", "--seed", "0", "--budget", "env_steps=10000000000000"],
     "--budget env_steps: must be <="),
    (["scenarios", "show", "../../etc/passwd"], "cannot read"),
    (["scenarios", "show", "ring", "--split", "../x"], "--split: scenario ring has no split"),
]


@pytest.mark.parametrize("argv, needle", CLI_CASES, ids=[" ".join(c[0][:2]) + f" {i}" for i, c in enumerate(CLI_CASES)])
def test_hostile_command_line_value_is_refused(tmp_path, capsys, monkeypatch, argv, needle):
    monkeypatch.chdir(tmp_path)
    _refused_by_cli(argv, capsys, needle)
    assert not [p for p in tmp_path.iterdir()]  # nothing written


# --- outputs that must not be replaced -----------------------------------------------------------


def _precious(directory: Path) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "thesis.tex").write_text("years of work")
    return directory


def _kept(directory: Path) -> bool:
    return (directory / "thesis.tex").read_text() == "years of work"


def test_train_force_never_deletes_a_user_directory_or_its_own_inputs(dataset, tmp_path, capsys):
    import shutil

    demos = tmp_path / "demos"
    shutil.copytree(dataset, demos)
    before = (demos / datasets.DATA_FILE).read_bytes()
    scenario = json.loads((demos / datasets.META_FILE).read_text())["scenario"]["file"]
    base = ["train", "random", scenario, "--demos", str(demos), "--seed", "0", "--force"]
    mine = _precious(tmp_path / "mine")
    _refused_by_cli([*base, "--out", str(mine)], capsys, "is not a policy directory")
    assert _kept(mine)
    _refused_by_cli([*base, "--out", str(demos)], capsys, "an input of this command")
    _refused_by_cli([*base, "--out", str(demos / "inside")], capsys, "an input of this command")
    assert (demos / datasets.DATA_FILE).read_bytes() == before
    (tmp_path / "link").symlink_to(mine)
    _refused_by_cli([*base, "--out", str(tmp_path / "link")], capsys, "is not a directory")
    assert _kept(mine)


def test_board_build_never_replaces_a_directory_that_is_not_a_board(runs, tmp_path, capsys):
    mine = _precious(tmp_path / "mine")
    for extra in ([], ["--reps", "10"]):
        _refused_by_cli(["leaderboard", "build", "--suite", "smoke", "--runs",
                         str(runs / "out" / "runs"), "--out", str(mine), *extra], capsys,
                        "is not a board directory")
    assert _kept(mine) and len(list(mine.iterdir())) == 1


def test_evaluate_out_replaces_only_an_earlier_result(tmp_path, capsys):
    policy = tmp_path / "policy"
    base = ["evaluate", str(policy), "ring", "--episodes", "1", "--seed", "0", "--out"]
    _refused_by_cli([*base, "/dev/null"], capsys, "is not a regular file")
    _refused_by_cli([*base, str(_precious(tmp_path / "dir"))], capsys, "is a directory")
    notes = tmp_path / "notes.json"
    notes.write_text('{"mine": true}')
    _refused_by_cli([*base, str(notes)], capsys, "is not this command's output")
    assert notes.read_text() == '{"mine": true}'
    _refused_by_cli([*base, str(policy / "config.json")], capsys, "an input of this command")


def test_demos_and_preview_refuse_what_they_did_not_make(policy, tmp_path, capsys):
    file = tmp_path / "file"
    file.write_text("mine")
    base = ["demos", "generate", "ring", "--episodes", "1", "--seed", "0", "--force", "--out"]
    _refused_by_cli([*base, str(file)], capsys, "is not a directory")
    _refused_by_cli([*base, str(policy)], capsys, "is not a dataset directory")
    assert file.read_text() == "mine" and (policy / "config.json").is_file()
    gif = tmp_path / "mine.gif"
    gif.write_text("not a gif")
    _refused_by_cli(["scenarios", "preview", "ring", "--out", str(gif), "--steps", "1"], capsys,
                    "is not this command's output")
    assert gif.read_text() == "not a gif"


def test_an_output_that_cannot_be_written_is_one_line(tmp_path, capsys, monkeypatch):
    from roadmimic.core import outputs

    with pytest.raises(outputs.OutputError, match="cannot write there"):
        outputs.write_text(Path("/proc/no-such-dir/r.json"), "{}")

    def full(self, *args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Path, "write_text", full)
    with pytest.raises(outputs.OutputError, match="No space left on device"):
        outputs.write_text(tmp_path / "r.json", "{}")
    assert not list(tmp_path.iterdir())  # no temporary left behind


def test_a_full_disk_on_stdout_is_one_line_exit_2():
    with open("/dev/full", "w") as full:
        done = subprocess.run([sys.executable, "-m", "roadmimic.bench.cli", "methods", "list"],
                              stdout=full, stderr=subprocess.PIPE, text=True, timeout=300)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert lines == ["roadmimic: error: <stdout>: No space left on device"], done.stderr


@pytest.mark.parametrize("parts", [("..",), ("a", ".."), ("../../etc",), ("x/../../y",), ("",)])
def test_names_never_climb_out_of_their_output_directory(tmp_path, parts):
    from roadmimic.core import outputs

    with pytest.raises(outputs.OutputError, match="leaves its output directory"):
        outputs.inside(tmp_path, *parts)
    assert outputs.inside(tmp_path, "runs", "ring__bc__s0.json").parent == tmp_path / "runs"


# --- properties of the readers and the validator -------------------------------------------------

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from roadmimic.core.userinput import Field, Validator, parse_json, parse_yaml  # noqa: E402

JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=30)


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=300))
def test_any_text_is_either_yaml_data_or_one_input_error(text):
    try:
        data, lines = parse_yaml(text, "f.yaml")
    except InputError as err:
        assert err.problems and all(p.startswith("f.yaml") for p in err.problems)
    else:
        assert isinstance(data, dict) and isinstance(lines, dict)


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=300))
def test_any_text_is_either_strict_json_or_one_input_error(text):
    try:
        parse_json(text, "f.json")
    except InputError as err:
        assert err.problems[0].startswith("f.json: ")


SETTING = Field(int, min=1, max=4096, required=True)
LAYERS = Field(list, items=SETTING, min_items=1, max_items=8, required=True)


@settings(max_examples=300, deadline=None)
@given(JSON_VALUES)
def test_the_validator_accepts_exactly_the_values_in_bounds(value):
    v = Validator("f")
    ok = v.value(value, LAYERS, "hidden")
    valid = (isinstance(value, list) and 1 <= len(value) <= 8 and all(
        isinstance(x, int) and not isinstance(x, bool) and 1 <= x <= 4096 for x in value))
    assert ok == valid and (not v.problems) == valid
    assert all(str(p).startswith("f: hidden") for p in v.problems)


@settings(max_examples=200, deadline=None)
@given(st.dictionaries(st.text(max_size=10), JSON_VALUES, max_size=6))
def test_settings_refuse_anything_a_method_cannot_take(values):
    from roadmimic.agents.bc import BCConfig
    from roadmimic.agents.settings import SettingsError, make_config

    try:
        config = make_config(BCConfig, values)
    except SettingsError as err:
        assert err.problems
    else:
        assert set(values) <= set(BCConfig.__dataclass_fields__)
        assert all(1 <= h <= 4096 for h in config.hidden) and 1 <= config.epochs <= 100_000


AREAS = {  # cases per area, the single-case tests counted by hand
    "suites": len(SUITE_CASES) + 3, "submissions": len(SUBMISSION_CASES) + 2,
    "scenarios": len(SCENARIO_CASES) + 1, "datasets": len(DATASET_CASES) + 2,
    "run results and verify": len(RESULT_CASES) + 3, "policy directories": len(POLICY_CASES),
    "command line": len(CLI_CASES) + 1, "outputs": 4 + 2 + 4 + 3 + 2 + 5,
    "properties (hypothesis)": 4}


def test_the_corpus_counts_its_cases():
    """Each case is counted once: no two share a name (or, on the command line, arguments), and
    each names the message it expects."""
    for cases in (SUITE_CASES, SUBMISSION_CASES, SCENARIO_CASES, DATASET_CASES, RESULT_CASES,
                  POLICY_CASES):
        names = [case[0] for case in cases]
        assert len(set(names)) == len(names), sorted(n for n in names if names.count(n) > 1)
        assert all(isinstance(case[-1], str) and case[-1] for case in cases)
    arguments = [tuple(args) for args, _ in CLI_CASES]
    assert len(set(arguments)) == len(arguments) and all(message for _, message in CLI_CASES)
    print(" ".join(f"{area}: {n}" for area, n in AREAS.items()))
