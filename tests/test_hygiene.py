"""The test run's own hygiene: a session that changes the working tree or leaves our entries in
the system's temporary directory fails, naming what changed (tests/conftest.py)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from tests.hygiene import tree_changes, tree_state

ROOT = Path(__file__).resolve().parent.parent


def _repo(path: Path) -> Path:
    path.mkdir()
    subprocess.run(["git", "init", "-q", str(path)], check=True)
    (path / ".gitignore").write_text(".cache/\n/out/\n")
    (path / "kept.txt").write_text("v1")
    subprocess.run(["git", "add", "."], cwd=path, check=True)
    subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "x"],
                   cwd=path, check=True)
    return path


def _dead_pid() -> int:
    done = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    return int(done.stdout)


def test_the_comparison_names_what_a_session_added_changed_or_removed(tmp_path):
    repo, temp = _repo(tmp_path / "repo"), tmp_path / "temp"
    temp.mkdir()
    (temp / "roadmimic-0").mkdir()  # another user's scratch base, there before the run
    (repo / "notes.txt").write_text("mine")  # untracked before the run
    before = tree_state(repo, temp)
    assert tree_changes(before, tree_state(repo, temp)) == []

    (repo / ".cache" / "x").mkdir(parents=True)  # caches are the run's to fill
    (repo / "__pycache__").mkdir()
    (repo / "__pycache__" / "m.pyc").write_bytes(b"")
    (repo / "pkg.egg-info").mkdir()
    (temp / "pytest-of-me").mkdir()  # not ours
    assert tree_changes(before, tree_state(repo, temp)) == []

    (repo / "kept.txt").write_text("v2")  # a tracked file changed
    (repo / "notes.txt").write_text("changed again")  # the same status line, other content
    (repo / "out" / "runs").mkdir(parents=True)  # an ignored output folder made
    (repo / "litter.json").write_text("{}")
    (temp / "SB3-2026-01-01").mkdir()
    (temp / "roadmimic-0").rmdir()  # another user's going is not the run's doing
    (temp / "roadmimic-1" / f".sumo-0.tmp-{os.getpid()}").mkdir(parents=True)  # a live one's
    dead = temp / "roadmimic-1" / f".verify-0.tmp-{_dead_pid()}"
    dead.mkdir()  # left by a dead one
    assert tree_changes(before, tree_state(repo, temp)) == [
        f"{temp / 'SB3-2026-01-01'}: new in the temporary directory",
        f"{dead}: new in the temporary directory",
        "kept.txt: now ' M' in git status", "litter.json: now '??' in git status",
        "notes.txt: its content changed", "out/: now '!!' in git status"]
    (repo / "notes.txt").unlink()  # an untracked file the run deleted
    assert "notes.txt: was '??' in git status, now clean or gone" in tree_changes(
        before, tree_state(repo, temp))


LITTER = """
import os
import tempfile
from pathlib import Path


def test_clean(tmp_path):
    (tmp_path / "fine").write_text("inside pytest's own temporaries")


def test_litter():
    if os.environ.get("LITTER"):
        Path("out").mkdir()
        Path("out/result.json").write_text("{}")
        Path(tempfile.gettempdir(), "roadmimic-litter").mkdir()
"""


def test_a_session_that_litters_fails_naming_the_litter(tmp_path):
    repo = _repo(tmp_path / "repo")
    (repo / "pytest.ini").write_text("[pytest]\n")  # its own root, not this repository's
    (repo / "test_litter.py").write_text(LITTER)
    subprocess.run(["git", "add", "."], cwd=repo, check=True)
    subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "y"],
                   cwd=repo, check=True)
    temp = tmp_path / "temp"
    temp.mkdir()

    def session(litter: str) -> subprocess.CompletedProcess:
        env = {**os.environ, "PYTHONPATH": str(ROOT), "TMPDIR": str(temp), "LITTER": litter,
               "PYTEST_DISABLE_PLUGIN_AUTOLOAD": "1"}  # only the plugin under test
        return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                               "-p", "tests.hygiene", "--basetemp",
                               str(tmp_path / "bt"), "test_litter.py"], cwd=repo, env=env,
                              capture_output=True, text=True, timeout=300)

    clean = session("")
    assert clean.returncode == 0, clean.stdout + clean.stderr
    assert "left alone" not in clean.stderr
    done = session("yes")
    assert "2 passed" in done.stdout, done.stdout + done.stderr  # every test passed ...
    assert done.returncode == 1, done.stdout + done.stderr  # ... and the session failed
    lines = done.stderr.strip().splitlines()
    assert lines == ["the test run changed what it should have left alone:",
                     f"  {temp / 'roadmimic-litter'}: new in the temporary directory",
                     "  out/: now '!!' in git status"], done.stderr
