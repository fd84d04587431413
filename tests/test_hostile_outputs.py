"""Outputs against an attacker who can make files while a command runs, or plant symbolic links
in its directories: a user's directory made meanwhile is never replaced, no lock, marker,
scratch base or swept directory is followed through a link, a board never copies what a link
points to, and a suite file of one's own cannot take a built-in suite's runs."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from roadmimic.bench.boards import leaderboard
from roadmimic.bench.cli import main
from roadmimic.bench.runs.suites import SUITES_DIR, SuiteError, load_suite
from roadmimic.core import outputs
from roadmimic.data import datasets

ROOT = Path(__file__).resolve().parent.parent
QUICK_RUNS = ROOT / "leaderboards" / "quick" / "runs"


def _refused(argv: list[str], capsys, needle: str) -> str:
    """Exit 2 and exactly one ``roadmimic: error:`` line, holding ``needle``."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("roadmimic: error: "), err
    assert needle in lines[0], lines
    return lines[0]


def _precious(directory: Path) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "thesis.tex").write_text("years of work")
    return directory


def _kept(directory: Path) -> bool:
    return (directory / "thesis.tex").read_text() == "years of work"


def _no_temporaries(directory: Path) -> bool:
    return not [p for p in directory.iterdir() if outputs.TEMPORARY.match(p.name)]


def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def _dataset_dir(path: Path) -> Path:
    """A directory that passes for a dataset (its marker), for the swap's checks."""
    path.mkdir(parents=True)
    (path / datasets.META_FILE).write_text(json.dumps({"kind": "roadmimic.demonstrations"}))
    return path


@pytest.fixture(params=["renameat2", "plain renames"])
def swap_calls(request, monkeypatch):
    """The swap with renameat2, and as it is done where the system has none."""
    if request.param == "plain renames":
        monkeypatch.setattr(outputs, "_renameat2", lambda *args: False)
    return request.param


# --- the final swap ------------------------------------------------------------------------------


@pytest.mark.parametrize("made", ["directory", "file", "link"])
def test_what_appears_while_an_output_is_written_is_never_replaced(tmp_path, swap_calls, made):
    target = tmp_path / "demos"
    outputs.check_output(target, kind="dataset")
    with pytest.raises(outputs.OutputError, match="appeared while this command ran"):
        with outputs.replacing(target, directory=True) as tmp:
            (tmp / "data").write_text("new")
            if made == "directory":
                _precious(target)
            elif made == "file":
                target.write_text("years of work")
            else:
                target.symlink_to(_precious(tmp_path / "elsewhere"))
    if made == "file":
        assert target.read_text() == "years of work"
    else:
        assert _kept(target)
    assert _no_temporaries(tmp_path)


def test_an_empty_directory_made_meanwhile_is_kept_where_renameat2_exists(tmp_path):
    target = tmp_path / "demos"
    outputs.check_output(target, kind="dataset")
    with pytest.raises(outputs.OutputError, match="appeared"):
        with outputs.replacing(target, directory=True):
            target.mkdir()
    assert target.is_dir() and not list(target.iterdir())


@pytest.mark.parametrize("swapped_in", ["user directory", "linked marker", "file"])
def test_force_replaces_only_the_very_output_it_checked(tmp_path, swap_calls, swapped_in):
    target = _dataset_dir(tmp_path / "demos")
    outputs.check_output(target, kind="dataset", force=True)
    real = _dataset_dir(tmp_path / "real")
    with pytest.raises(outputs.OutputError, match="changed while this command ran"):
        with outputs.replacing(target, directory=True) as tmp:
            (tmp / "data").write_text("new")
            if swapped_in == "user directory":  # the old one deleted, the user's made
                shutil.rmtree(target)
                _precious(target)
            elif swapped_in == "linked marker":  # the same directory, no longer a dataset
                (target / datasets.META_FILE).unlink()
                (target / datasets.META_FILE).symlink_to(real / datasets.META_FILE)
                (target / "thesis.tex").write_text("years of work")
            else:
                shutil.rmtree(target)
                target.write_text("years of work")
    if swapped_in == "file":
        assert target.read_text() == "years of work"
    else:
        assert _kept(target) and not (target / "data").exists()
    assert (real / datasets.META_FILE).is_file()
    assert _no_temporaries(tmp_path)


def test_force_replaces_its_own_kind_whole(tmp_path, swap_calls):
    target = _dataset_dir(tmp_path / "demos")
    (target / "old").write_text("old")
    outputs.check_output(target, kind="dataset", force=True)
    with outputs.replacing(target, directory=True) as tmp:
        (tmp / datasets.META_FILE).write_text(json.dumps({"kind": "roadmimic.demonstrations"}))
        (tmp / "new").write_text("new")
    assert sorted(p.name for p in target.iterdir()) == [datasets.META_FILE, "new"]
    assert _no_temporaries(tmp_path)


def test_an_unchecked_write_never_replaces_a_directory(tmp_path, swap_calls):
    result = _precious(tmp_path / "r.json")
    with pytest.raises(outputs.OutputError, match="refusing to replace it"):
        outputs.write_text(result, "{}")
    assert _kept(result) and _no_temporaries(tmp_path)
    file = tmp_path / "s.json"
    file.write_text("old")
    outputs.write_text(file, "new")  # a file of the command's own is replaced
    assert file.read_text() == "new" and _no_temporaries(tmp_path)


def test_a_file_output_replaces_only_the_file_it_checked(tmp_path, swap_calls):
    result = tmp_path / "evaluation.json"
    result.write_text("{}")
    outputs.check_output(result, replace_file=True)
    with pytest.raises(outputs.OutputError, match="changed while this command ran"):
        with outputs.replacing(result) as tmp:
            tmp.write_text("new")
            result.unlink()
            result.write_text("the user's")  # another file now has the name
    assert result.read_text() == "the user's" and _no_temporaries(tmp_path)


def test_a_link_planted_as_the_temporary_is_not_written_through(tmp_path, monkeypatch):
    victim = tmp_path / "victim"
    victim.write_text("years of work")
    target = tmp_path / "r.json"
    real_remove = outputs.remove

    def plant(path, **kwargs):  # the moment after the old temporary is cleared
        real_remove(path, **kwargs)
        if path.name.startswith(".r.json.tmp-") and not os.path.lexists(path):
            path.symlink_to(victim)

    monkeypatch.setattr(outputs, "remove", plant)
    with pytest.raises(outputs.OutputError, match="cannot write there"):
        outputs.write_text(target, "{}")
    assert victim.read_text() == "years of work"


@pytest.fixture
def made_meanwhile(monkeypatch, tmp_path):
    """The user's directory appears at the output just before the command's final swap."""
    real = outputs._swap

    def swap(tmp, target, approved):
        _precious(Path(target))
        return real(tmp, target, approved)

    monkeypatch.setattr(outputs, "_swap", swap)


def test_demos_generate_never_deletes_a_directory_made_while_it_runs(
        tmp_path, capsys, short_scenario, made_meanwhile):
    out = tmp_path / "demos"
    _refused(["demos", "generate", str(short_scenario("ring", 5)), "--episodes", "1", "--seed",
              "0", "--out", str(out)], capsys, "appeared while this command ran")
    assert _kept(out) and sorted(p.name for p in out.iterdir()) == ["thesis.tex"]
    assert _no_temporaries(tmp_path)


@pytest.fixture(scope="module")
def ring_demos(tmp_path_factory, scenario_copy):
    root = tmp_path_factory.mktemp("outputs")
    out = root / "demos"
    datasets.generate(scenario_copy(root, "ring", 5), split="train", episodes=1, seed=0, out=out)
    return out


@pytest.mark.parametrize("force", [False, True])
def test_demos_export_never_deletes_a_directory_made_while_it_runs(
        ring_demos, tmp_path, capsys, monkeypatch, force):
    out = tmp_path / "minari"
    argv = ["demos", "export", str(ring_demos), "--format", "minari", "--out", str(out)]
    if force:  # an earlier export, swapped for the user's directory meanwhile
        assert main(argv) == 0
        argv.append("--force")
        real = outputs._swap

        def swap(tmp, target, approved):
            shutil.rmtree(target)
            _precious(Path(target))
            return real(tmp, target, approved)

        monkeypatch.setattr(outputs, "_swap", swap)
        needle = "changed while this command ran"
    else:
        real = outputs._swap
        monkeypatch.setattr(outputs, "_swap", lambda tmp, target, approved: (
            _precious(Path(target)), real(tmp, target, approved)))
        needle = "appeared while this command ran"
    capsys.readouterr()
    _refused(argv, capsys, needle)
    assert _kept(out) and sorted(p.name for p in out.iterdir()) == ["thesis.tex"]
    assert _no_temporaries(tmp_path)


def test_generate_force_refuses_a_dataset_whose_marker_is_a_link(ring_demos, tmp_path, capsys,
                                                                 short_scenario):
    mine = _precious(tmp_path / "mine")
    (mine / datasets.META_FILE).symlink_to(ring_demos / datasets.META_FILE)
    _refused(["demos", "generate", str(short_scenario("ring", 5)), "--episodes", "1", "--seed",
              "0", "--force", "--out", str(mine)], capsys, "is not a dataset directory")
    assert _kept(mine) and (ring_demos / datasets.META_FILE).is_file()


# --- locks, scratch and sweeps -------------------------------------------------------------------


def test_a_planted_lock_link_is_refused_and_its_target_untouched(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # where the board would go, were the grid not refused
    out, victim = tmp_path / "out", tmp_path / "victim.txt"
    out.mkdir()
    victim.write_text("years of work")
    (out / outputs.LOCK_FILE).symlink_to(victim)
    _refused(["run", "--suite", "smoke", "--methods", "expert,random", "--seeds", "1", "--out",
              str(out)], capsys, f"{out / outputs.LOCK_FILE}: is a symbolic link")
    assert victim.read_text() == "years of work"
    assert sorted(p.name for p in out.iterdir()) == [outputs.LOCK_FILE]  # nothing else written


@pytest.mark.parametrize("planted", ["hard link", "fifo", "directory"])
def test_a_lock_that_is_not_a_plain_file_of_its_own_is_refused(tmp_path, planted):
    out, victim = tmp_path / "out", tmp_path / "victim.txt"
    out.mkdir()
    victim.write_text("years of work")
    lock = out / outputs.LOCK_FILE
    if planted == "hard link":
        os.link(victim, lock)
    elif planted == "fifo":
        os.mkfifo(lock)  # must neither hang nor be written
    else:
        lock.mkdir()
    with pytest.raises(outputs.OutputError, match=str(lock)):
        with outputs.lock(out):
            pass
    assert victim.read_text() == "years of work"


def test_a_linked_output_directory_is_not_locked_through(tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (tmp_path / "out").symlink_to(elsewhere)
    with pytest.raises(outputs.OutputError, match="is a symbolic link"):
        with outputs.lock(tmp_path / "out"):
            pass
    assert not list(elsewhere.iterdir())


@pytest.mark.parametrize("sub", [".scratch", "runs", "demos"])
def test_a_planted_link_in_a_grid_output_sweeps_nothing_outside(tmp_path, capsys, monkeypatch,
                                                                sub):
    monkeypatch.chdir(tmp_path)
    out, elsewhere = tmp_path / "out", tmp_path / "elsewhere"
    out.mkdir()
    elsewhere.mkdir()
    leftover = elsewhere / f".notes.txt.tmp-{_dead_pid()}"
    leftover.write_text("years of work")
    (out / sub).symlink_to(elsewhere)
    line = _refused(["run", "--suite", "smoke", "--methods", "expert,random", "--seeds", "1",
                     "--out", str(out), "--no-board"], capsys, f"{out / sub}")
    # refused as a link, or (a path the plan names through it) as leaving the output directory
    assert "is a symbolic link" in line or "leaves its output directory" in line
    assert leftover.read_text() == "years of work"


def test_scratch_refuses_a_linked_base_and_sweeps_only_links_themselves(tmp_path, monkeypatch):
    elsewhere = _precious(tmp_path / "elsewhere")
    leftover = elsewhere / f".x.tmp-{_dead_pid()}"
    leftover.write_text("mine")
    (tmp_path / "link").symlink_to(elsewhere)
    monkeypatch.setenv(outputs.SCRATCH_ENV, str(tmp_path / "link"))
    with pytest.raises(outputs.OutputError, match="is a symbolic link"):
        outputs.scratch_dir("sumo")
    outputs.sweep_scratch()  # cleanup leaves a linked base alone
    assert leftover.read_text() == "mine" and _kept(elsewhere)
    with pytest.raises(outputs.OutputError, match="is a symbolic link"):
        outputs.sweep(tmp_path / "link")
    assert leftover.exists()
    # a dead process's temporary that is itself a link: the link goes, its target stays
    base = tmp_path / "base"
    base.mkdir()
    (base / f".demos.tmp-{_dead_pid()}").symlink_to(elsewhere)
    assert len(outputs.sweep(base)) == 1 and not list(base.iterdir())
    assert _kept(elsewhere) and leftover.exists()


def test_release_scratch_does_not_follow_a_base_turned_into_a_link(tmp_path, monkeypatch):
    monkeypatch.setenv(outputs.SCRATCH_ENV, str(tmp_path / "base"))
    scratch = outputs.scratch_dir("sumo")
    assert scratch.parent == tmp_path / "base" and scratch.is_dir()
    elsewhere = _precious(tmp_path / "elsewhere")
    (elsewhere / scratch.name).mkdir()
    (elsewhere / scratch.name / "keep").write_text("mine")
    shutil.rmtree(tmp_path / "base")
    (tmp_path / "base").symlink_to(elsewhere)
    outputs.release_scratch(scratch)
    assert (elsewhere / scratch.name / "keep").read_text() == "mine"


# --- boards --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def board(tmp_path_factory):
    """The quick board, built from its committed runs."""
    root = tmp_path_factory.mktemp("board")
    shutil.copytree(QUICK_RUNS, root / "runs")
    leaderboard.build("quick", [root / "runs"], root / "board", reps=10)
    (root / "board" / "submissions").mkdir()
    (root / "board" / "submissions" / "mine.yaml").write_text("name: mine\n")
    return root


def _board_copy(board: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "board"
    shutil.copytree(board / "board", copy, symlinks=True)
    return copy


def _snapshot(directory: Path) -> dict[str, bytes]:
    return {str(p.relative_to(directory)): p.read_bytes() for p in sorted(directory.rglob("*"))
            if p.is_file() and not p.is_symlink()}


@pytest.mark.parametrize("planted", ["submission file", "submissions directory"])
def test_board_build_never_copies_what_a_link_points_to(board, tmp_path, capsys, planted):
    secret = tmp_path / "secret"
    secret.mkdir()
    (secret / "id_rsa.yaml").write_text("PRIVATE KEY")
    out = _board_copy(board, tmp_path)
    if planted == "submission file":
        (out / "submissions" / "leak.yaml").symlink_to(secret / "id_rsa.yaml")
        link = out / "submissions" / "leak.yaml"
    else:
        shutil.rmtree(out / "submissions")
        (out / "submissions").symlink_to(secret)
        link = out / "submissions"
    before = _snapshot(out)
    _refused(["leaderboard", "build", "--suite", "quick", "--runs", str(board / "runs"),
              "--out", str(out), "--reps", "10"], capsys, f"{link}: is a symbolic link")
    assert _snapshot(out) == before and _no_temporaries(tmp_path)
    assert not any(b"PRIVATE KEY" in data for data in _snapshot(out).values())


def test_board_build_refuses_a_linked_run_and_a_linked_runs_directory(board, tmp_path, capsys):
    runs = tmp_path / "runs"
    shutil.copytree(board / "runs", runs)
    name = sorted(runs.iterdir())[0].name
    (tmp_path / "elsewhere.json").write_bytes((runs / name).read_bytes())
    (runs / name).unlink()
    (runs / name).symlink_to(tmp_path / "elsewhere.json")
    _refused(["leaderboard", "build", "--suite", "quick", "--runs", str(runs), "--out",
              str(tmp_path / "new"), "--reps", "10"], capsys, f"{runs / name}: is a symbolic link")
    assert not (tmp_path / "new").exists()
    out = _board_copy(board, tmp_path)  # a board whose runs/ is a link: `run` updates it
    shutil.rmtree(out / "runs")
    (out / "runs").symlink_to(board / "runs")
    with pytest.raises(leaderboard.LeaderboardError, match="is a symbolic link"):
        leaderboard.update("quick", out, board / "runs")


def test_a_board_refuses_runs_of_two_definitions_of_its_suite(board, tmp_path, capsys):
    runs = tmp_path / "runs"
    shutil.copytree(board / "runs", runs)
    file = sorted(runs.glob("*__expert__*.json"))[0]
    data = json.loads(file.read_text())
    kept = data["spec"]["splits"][0]  # as a definition with one split of the scenario
    data["spec"]["splits"] = [kept]
    data["spec"]["eval_seeds"] = {kept: data["spec"]["eval_seeds"][kept]}
    data["splits"] = {kept: data["splits"][kept]}
    data["spec"]["transfers"] = {}
    file.write_text(json.dumps(data))
    _refused(["leaderboard", "build", "--suite", "quick", "--runs", str(runs), "--out",
              str(tmp_path / "new"), "--reps", "10"], capsys, "two definitions of suite quick")
    assert not (tmp_path / "new").exists()
    data = json.loads((board / "runs" / file.name).read_text())
    data["spec"]["eval_episodes"] += 1
    file.write_text(json.dumps(data))
    line = _refused(["leaderboard", "build", "--suite", "quick", "--runs", str(runs), "--out",
                     str(tmp_path / "new"), "--reps", "10"], capsys, "spec.eval_episodes")
    assert file.name in line


def test_the_committed_boards_hold_one_definition_each():
    for name in ("quick", "standard"):
        runs = leaderboard.load_runs([ROOT / "leaderboards" / name / "runs"])
        leaderboard._one_definition(runs, name)  # raises on a mix


# --- suites and kinds ----------------------------------------------------------------------------


def test_a_suite_file_of_ones_own_cannot_take_a_built_in_suites_name(tmp_path, capsys):
    mine = tmp_path / "smoke.yaml"
    mine.write_text((SUITES_DIR / "smoke.yaml").read_text()
                    .replace("splits: [train, crowded]", "splits: [train]"))
    with pytest.raises(SuiteError, match=r"smoke\.yaml:2: name: 'smoke' is the name of the "):
        load_suite(mine)
    _refused(["run", "--suite", str(mine), "--out", str(tmp_path / "out")], capsys,
             f"{mine}:2: name:")
    assert not (tmp_path / "out").exists()
    assert load_suite(SUITES_DIR / "smoke.yaml").name == "smoke"  # the built-in file itself
    assert load_suite("smoke").name == "smoke"
    (tmp_path / "mine.yaml").write_text(mine.read_text().replace("name: smoke", "name: mine"))
    assert load_suite(tmp_path / "mine.yaml").name == "mine"


def test_output_kinds_are_registered_by_the_modules_that_write_them():
    code = ("import roadmimic.core.outputs as o; a = sorted(o.MARKERS); "
            "import roadmimic.data.datasets, roadmimic.data.export, roadmimic.agents.api, "
            "roadmimic.bench.boards.leaderboard; print(a, sorted(o.MARKERS))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "[] ['board', 'dataset', 'export', 'policy']"
    source = (ROOT / "core" / "outputs.py").read_text()
    assert not any(name in source for name in ("metadata.json", "config.json", "results.json",
                                               "roadmimic-export.json"))
    outputs.register_kind("dataset", datasets.META_FILE, {"kind": "roadmimic.demonstrations"})
    with pytest.raises(ValueError, match="already registered"):
        outputs.register_kind("dataset", "other.json", {})
    with pytest.raises(ValueError, match="unknown output kind"):
        outputs.check_output(Path("x"), kind="no-such-kind")


def test_train_never_replaces_a_policy_that_appeared_while_it_ran(tmp_path, capsys, monkeypatch,
                                                                   short_scenario):
    """Without --force, a policy directory another training wrote at ``--out`` meanwhile is the
    user's: the final swap refuses it (train's own check, before it trained, saw nothing)."""
    scenario = str(short_scenario("ring", 5))
    demos = tmp_path / "demos"
    assert main(["demos", "generate", scenario, "--episodes", "1", "--seed", "0",
                 "--out", str(demos)]) == 0
    argv = ["train", "bc", scenario, "--demos", str(demos), "--seed", "0", "--set", "epochs=1"]
    theirs = tmp_path / "theirs"
    assert main([*argv, "--out", str(theirs)]) == 0
    real = outputs._swap

    def swap(tmp, target, approved):
        if Path(target).name == "mine":
            shutil.copytree(theirs, target)
        return real(tmp, target, approved)

    monkeypatch.setattr(outputs, "_swap", swap)
    capsys.readouterr()
    out = tmp_path / "mine"
    _refused([*argv, "--out", str(out)], capsys, "appeared while this command ran")
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in theirs.iterdir())
    assert (out / "config.json").read_bytes() == (theirs / "config.json").read_bytes()
    assert _no_temporaries(tmp_path)
