"""Shared fixtures: short copies of suite scenarios, so end-to-end tests stay fast."""

from __future__ import annotations

# first: the tests run on the pinned numeric platform, as runs do (core/numerics.py)
from roadmimic.core import numerics  # noqa: F401  # isort: skip

import fcntl
import os

import pytest
import torch
from hypothesis import configuration

from tests.helpers import short_copy

# the session fails when the run changed the working tree or littered the temporary directory
from tests.hygiene import pytest_sessionfinish, pytest_sessionstart  # noqa: F401

# hypothesis keeps its examples and unicode tables in ./.hypothesis: in the ignored .cache/ instead
configuration.set_hypothesis_home_dir(
    os.path.join(os.path.dirname(os.path.dirname(__file__)), ".cache", "hypothesis"))
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")
# Small MLPs: one thread per worker is fastest, and two xdist workers must not fight over cores.
torch.set_num_threads(1)


@pytest.fixture(scope="session", autouse=True)
def _own_network_cache(tmp_path_factory):
    """SUMO networks are built into this session's temporaries (one cache per xdist worker), not
    into the user's ~/.cache: a test run leaves nothing outside the repository's .cache/.
    Session-scoped, so module fixtures and the subprocesses they start see it too."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("ROADMIMIC_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))
        yield


@pytest.fixture(scope="session")
def smoke(tmp_path_factory):
    """One uninterrupted smoke grid (2 local workers) in ``out/`` and its board in ``board/``,
    made once per test run: the first xdist worker to need it builds it under a lock in the
    workers' shared base folder, the others wait and read it. Tests copy what they change."""
    from roadmimic.bench.cli import main

    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        base = base.parent  # shared by this run's workers (each has its own below it)
    root, done = base / "smoke-grid", base / "smoke-grid.done"
    with open(base / "smoke-grid.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            assert main(["run", "--suite", "smoke", "--workers", "2", "--out",
                         str(root / "out"), "--board", str(root / "board")]) == 0
            done.touch()
    return root


@pytest.fixture
def short_scenario(tmp_path):
    return lambda name, horizon=10: short_copy(tmp_path, name, horizon)


@pytest.fixture(scope="session")
def scenario_copy():
    """``short_copy`` for module-scoped fixtures (which cannot use ``short_scenario``)."""
    return short_copy


def pytest_collection_modifyitems(items):
    """The tests of a module that use one of its module-scoped fixtures (a smoke grid, a board)
    go to one xdist worker, so each fixture is made once (scripts/test runs ``--dist
    loadgroup``); the module's other tests go to whichever worker is free."""
    for item in items:
        info = getattr(item, "_fixtureinfo", None)  # pytest's record of the fixtures a test uses
        if info and any(defs and defs[-1].scope == "module"
                        for defs in info.name2fixturedefs.values()):
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::")[0]))
    # xdist hands out the groups largest first, then single tests in this order, a few at a
    # time to whichever worker is free: the long ones first, so the run ends on short ones
    # with both workers busy (the wall time is the busier worker's)
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)

