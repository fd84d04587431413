"""A test run leaves the working tree as it found it, and nothing of ours in the system's
temporary directory: a pytest plugin (loaded by tests/conftest.py) that notes both when the
session starts and fails the session, naming what changed, when it ends. Light on imports, so
that a session of its own (tests/test_hygiene.py) starts fast."""

from __future__ import annotations

import hashlib
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

# caches a test run may fill (the numba cache is under envs/highway/__pycache__)
TREE_CACHES = (".venv", ".cache", "__pycache__", ".pytest_cache", ".ruff_cache")
TEMP_PREFIXES = ("roadmimic-", "SB3-")  # our scratch base, stable-baselines3's default logs


def _digest(path: Path) -> str:
    """A file's content hash; a directory's listing (names, sizes, times) outside the caches."""
    if path.is_symlink() or not path.exists():
        return "link" if path.is_symlink() else "gone"
    if path.is_file():
        return hashlib.sha256(path.read_bytes()).hexdigest()
    rows = []
    for dirpath, dirnames, filenames in os.walk(path):
        dirnames[:] = sorted(d for d in dirnames if not _cache(d))
        for name in sorted(filenames):
            info = os.lstat(os.path.join(dirpath, name))
            rows.append(f"{os.path.relpath(os.path.join(dirpath, name), path)} {info.st_size} "
                        f"{info.st_mtime_ns}")
    return hashlib.sha256("\n".join(rows).encode()).hexdigest()


def _cache(part: str) -> bool:
    return part in TREE_CACHES or part.endswith(".egg-info")


def tree_state(root: Path, temp: Path) -> dict[str, str]:
    """Everything ``git status --porcelain --ignored`` lists in ``root`` but the caches, each
    with a digest of its content (a file changed twice shows the same status line), and the
    ``TEMP_PREFIXES`` entries of the temporary directory ``temp`` but live processes' work."""
    done = subprocess.run(["git", "status", "--porcelain", "--ignored=matching", "-z"],
                          cwd=root, capture_output=True, text=True, check=True)
    state = {}
    entries = iter(done.stdout.split("\0"))
    for entry in entries:
        if not entry:
            continue
        status, name = entry[:2], entry[3:]
        if status[0] in "RC":  # a rename names its source next
            next(entries, None)
        if any(_cache(part) for part in Path(name).parts):
            continue
        state[f"tree {name}"] = f"{status} {_digest(root / name)}"
    for entry in sorted(temp.iterdir()) if temp.is_dir() else []:
        if not entry.name.startswith(TEMP_PREFIXES):
            continue
        if entry.name.startswith("roadmimic-") and entry.is_dir():
            # the scratch base is shared by every process of the user: a live process's
            # working folder (``.NAME.tmp-PID``) is another command's work in progress
            inside = sorted(entry.iterdir())
            for child in inside:
                if not _live_owner(child.name):
                    state[f"temp {child}"] = "present"
            if inside:
                continue
        state[f"temp {entry}"] = "present"
    return state


def _live_owner(name: str) -> bool:
    found = re.search(r"\.tmp-(\d+)$", name)
    if not found:
        return False
    try:
        os.kill(int(found.group(1)), 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's, alive
        return True
    return True


def tree_changes(before: dict[str, str], after: dict[str, str]) -> list[str]:
    """What a session changed: in the tree anything added, changed or removed (with its git
    status); in the temporary directory what was added (another user's may go meanwhile)."""
    lines = []
    for key in sorted(set(before) | set(after)):
        was, now = before.get(key), after.get(key)
        where, name = key.split(" ", 1)
        if was == now or (where == "temp" and was):
            continue
        if where == "temp":
            lines.append(f"{name}: new in the temporary directory")
        elif was is None:
            lines.append(f"{name}: now {now[:2]!r} in git status")
        elif now is None:
            lines.append(f"{name}: was {was[:2]!r} in git status, now clean or gone")
        else:
            lines.append(f"{name}: its content changed")
    return lines


_TREE = pytest.StashKey[dict]()


def _temp() -> Path:
    return Path(tempfile.gettempdir())


@pytest.hookimpl(tryfirst=True)
def pytest_sessionstart(session: pytest.Session) -> None:
    """Note the tree and the temporary directory before any test runs (on the xdist controller
    only: the workers share its tree, and it ends after them)."""
    if not hasattr(session.config, "workerinput"):
        session.config.stash[_TREE] = tree_state(session.config.rootpath, _temp())


def pytest_sessionfinish(session: pytest.Session) -> None:
    """Fail the session, naming each change, when it changed what it should have left alone."""
    before = session.config.stash.get(_TREE, None)
    if before is None:
        return
    changed = tree_changes(before, tree_state(session.config.rootpath, _temp()))
    if changed:
        print("\nthe test run changed what it should have left alone:", *changed,
              sep="\n  ", file=sys.stderr)
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
