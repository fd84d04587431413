"""Every user-input error survives pickling whole — each Problem's file, field and message — as
it must to cross from a worker process (spawned runs, sampler workers, Ray) to the command that
prints it (a ScenarioError must not come out one character per line)."""

from __future__ import annotations

import concurrent.futures
import importlib
import multiprocessing
import pickle
import pkgutil

import pytest

from roadmimic.core.userinput import InputError, Problem

MODULES = ("roadmimic.core.outputs", "roadmimic.envs.scenario", "roadmimic.agents.settings",
           "roadmimic.agents.api", "roadmimic.data.datasets", "roadmimic.bench.cli.common",
           "roadmimic.bench.boards.scores", "roadmimic.bench.runs.training", "roadmimic.bench.runs.results",
           "roadmimic.bench.runs.suites", "roadmimic.bench.grid.submissions", "roadmimic.data.tracks",
           "roadmimic.envs.sumo.network")
ENTRIES = [Problem("expected a number, got 'x'", "timing.sim_step", "my_ring.yaml:12"),
           Problem("already exists; {} replaces it", "", "out/d", ("force",))]


def _subclasses(cls: type) -> list[type]:
    return [c for sub in cls.__subclasses__() for c in (sub, *_subclasses(sub))]


def _error_types() -> list[type]:
    for name in MODULES:
        importlib.import_module(name)
    return sorted(set(_subclasses(InputError)) | {InputError}, key=lambda c: c.__qualname__)


def test_every_module_with_an_input_error_is_listed():
    """Every module of the package imported, each InputError subclass is one MODULES lists (so
    the pickling test below sees it)."""
    names = []
    for top in ("roadmimic.envs", "roadmimic.agents", "roadmimic.bench"):
        package = importlib.import_module(top)
        names += [m.name for m in pkgutil.walk_packages(package.__path__, top + ".")]
    assert len(names) > 50
    for name in names:
        importlib.import_module(name)
    defined = {c.__module__ for c in _subclasses(InputError)}
    assert defined <= set(MODULES), sorted(defined - set(MODULES))
    assert len(_error_types()) >= 13  # InputError and the 12 subclasses there are


@pytest.mark.parametrize("cls", _error_types(), ids=lambda c: c.__name__)
def test_input_error_pickles_with_its_problems(cls):
    error = cls(ENTRIES)
    copy = pickle.loads(pickle.dumps(error))
    assert type(copy) is cls
    assert copy.entries == ENTRIES and copy.problems == error.problems
    assert str(copy) == str(error) and len(str(copy).splitlines()) == 2
    field = cls.of(copy, "settings")
    assert pickle.loads(pickle.dumps(field)).entries == field.entries


def _load_bad_scenario(path: str) -> None:
    from roadmimic import envs

    envs.load_scenario(path)


def test_a_scenario_error_raised_in_a_spawned_worker_arrives_whole(tmp_path):
    from roadmimic.envs.scenario import ScenarioError

    bad = tmp_path / "my_ring.yaml"
    bad.write_text("name: my_ring\nbackend: sumo\nroad: {type: ring}\n")
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(1, mp_context=context) as pool:
        with pytest.raises(ScenarioError) as err:
            pool.submit(_load_bad_scenario, str(bad)).result()
    assert all(p.where.startswith(str(bad)) for p in err.value.entries), err.value.entries
    assert all(len(line) > 20 for line in err.value.problems)
