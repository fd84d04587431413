"""Which methods there are, and how a name becomes an ``Agent``: ``METHODS`` (name -> class, what
``roadmimic methods list`` shows), ``make_agent`` (a built-in method by name), ``resolve_method``
(a name or a submitted agent's entry point ``module:Class``) and ``load_agent`` (a policy
directory, without unpickling). ``roadmimic.agents`` re-exports all of them.
"""

from __future__ import annotations

import importlib
import os
import re
import sys
from pathlib import Path

from roadmimic.agents.api import (
    CONFIG_FILE,
    POLICY_FILE,
    WEIGHTS_FILE,
    Agent,
    AgentFileError,
)
from roadmimic.agents.baselines import BASELINE_AGENTS
from roadmimic.agents.catalogue import LEARNERS
from roadmimic.agents.settings import SettingsError
from roadmimic.core.userinput import InputError, Problem, Validator, read_json


def _learner(home: str) -> type[Agent]:
    module, cls = home.split(":")
    return getattr(importlib.import_module(f"roadmimic.agents.{module}"), cls)


METHODS: dict[str, type[Agent]] = {name: _learner(home) for name, home in LEARNERS.items()}
METHODS.update(BASELINE_AGENTS)
assert all(cls.name == name for name, cls in METHODS.items()), "a method listed by another name"

ENTRY_POINT = re.compile(r"[A-Za-z_][\w]*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*")


def make_agent(method: str, *, seed: int = 0, **settings) -> Agent:
    if method not in METHODS:
        raise SettingsError(Problem(f"unknown method {method!r} (known: "
                                    f"{', '.join(sorted(METHODS))})", "method"))
    return METHODS[method](seed=seed, **settings)


def is_entry_point(spec: str) -> bool:
    """Does ``spec`` name code (``module:Class``) rather than a built-in method?"""
    return isinstance(spec, str) and spec not in METHODS and bool(ENTRY_POINT.fullmatch(spec))


def resolve_method(spec: str) -> type[Agent]:
    """A built-in method name, or a submitted agent's entry point ``module:Class`` (an
    ``Agent`` subclass importable from the working directory or the installed packages).

    Importing an entry point runs its code: only ever call this with an entry point a user named
    themselves, in the process that is meant to run it (bench/grid/sandbox.py for submitted agents).
    """
    if spec in METHODS:
        return METHODS[spec]
    if not is_entry_point(spec):
        raise SettingsError(Problem(f"unknown method {spec!r} (known: "
                                    f"{', '.join(sorted(METHODS))}; or an entry point "
                                    "module:Class)", "method"))
    module_name, _, attr = spec.partition(":")
    if os.getcwd() not in sys.path:  # as `python -m` would: the submission's own directory
        sys.path.insert(0, os.getcwd())
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise SettingsError(Problem(f"cannot import {module_name} ({err})", "entry_point")
                            ) from None
    cls = getattr(module, attr, None)
    if not (isinstance(cls, type) and issubclass(cls, Agent)):
        raise SettingsError(Problem(f"{spec}: {attr} is not an agents.Agent subclass",
                                    "entry_point"))
    return cls


def load_agent(directory: str | Path, agent_cls: type[Agent] | None = None) -> Agent:
    """Rebuild a saved agent from ``config.json`` + ``weights.safetensors`` (no unpickling),
    every value of ``config.json`` checked (``POLICY_FILE``, the method's settings, the spaces).

    A submitted agent (not a built-in method) is rebuilt through its ``agent_cls``, given by the
    caller: the class is never looked up from what the file says."""
    directory = Path(directory)
    config_file = directory / CONFIG_FILE
    if not config_file.is_file():
        raise AgentFileError(Problem(f"no {CONFIG_FILE} (not a policy directory)",
                                     where=str(directory)))
    saved = read_json(config_file, error=AgentFileError)
    known = {**METHODS, **({agent_cls.name: agent_cls} if agent_cls is not None else {})}
    method = saved.get("method") if isinstance(saved, dict) else None
    if isinstance(method, str) and method not in known:  # before the rest: nothing to load it
        raise AgentFileError(Problem(f"unknown method {method!r}", "method", str(config_file)))
    v = Validator(str(config_file))
    v.mapping(saved, POLICY_FILE)
    v.raise_problems(AgentFileError)
    try:
        agent = known[saved["method"]].from_config(saved)
    except InputError as err:
        raise AgentFileError.of(err, "config" if isinstance(err, SettingsError) else "",
                                str(config_file)) from None
    except (TypeError, ValueError, KeyError) as err:
        raise AgentFileError(Problem(str(err), "config", str(config_file))) from None
    if agent.modules():
        if not (directory / WEIGHTS_FILE).is_file():
            raise AgentFileError(Problem(f"no {WEIGHTS_FILE}", where=str(directory)))
        try:
            agent.load_weights(directory)
        except AgentFileError:
            raise
        except Exception as err:  # safetensors and torch raise their own error types
            raise AgentFileError(Problem(str(err).splitlines()[0],
                                         where=str(directory / WEIGHTS_FILE))) from None
    return agent
