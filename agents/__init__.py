"""Imitation agents behind one API (``agents.api``), one shared policy for all vehicles.

``METHODS`` maps each method name (``roadmimic methods list``) to its ``Agent`` class: the
learners (``bc``, ``dagger``, ``apprenticeship``, ``maxent``, ``airl``, ``gail``, ``gaifo``) and the
calibration baselines (``expert``, ``random``, ``constant_velocity``).
"""

from __future__ import annotations

import importlib
import json
import os
import sys
from pathlib import Path

from roadmimic.agents.airl import AIRL
from roadmimic.agents.api import (
    CONFIG_FILE,
    WEIGHTS_FILE,
    Agent,
    AgentFileError,
    Budget,
    BudgetExceeded,
    NeedNotDeclared,
    Task,
    Usage,
)
from roadmimic.agents.apprenticeship import Apprenticeship
from roadmimic.agents.baselines import BASELINE_AGENTS
from roadmimic.agents.bc import BC
from roadmimic.agents.dagger import DAgger
from roadmimic.agents.gaifo import GAIfO
from roadmimic.agents.gail import GAIL
from roadmimic.agents.maxent import MaxEntIRL

METHODS: dict[str, type[Agent]] = {
    cls.name: cls for cls in (BC, DAgger, Apprenticeship, MaxEntIRL, AIRL, GAIL, GAIfO)}
METHODS.update(BASELINE_AGENTS)

__all__ = ["AIRL", "BC", "METHODS", "Agent", "AgentFileError", "Apprenticeship", "Budget",
           "BudgetExceeded", "DAgger", "GAIL", "GAIfO", "MaxEntIRL", "NeedNotDeclared", "Task",
           "Usage", "load_agent", "make_agent", "resolve_method"]


def make_agent(method: str, *, seed: int = 0, **settings) -> Agent:
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r} (known: {', '.join(sorted(METHODS))})")
    return METHODS[method](seed=seed, **settings)


def resolve_method(spec: str) -> type[Agent]:
    """A built-in method name, or a submitted agent's entry point ``module:Class`` (an
    ``Agent`` subclass importable from the working directory or the installed packages)."""
    if spec in METHODS:
        return METHODS[spec]
    module_name, sep, attr = spec.partition(":")
    if not sep or not module_name or not attr:
        raise ValueError(f"unknown method {spec!r} (known: {', '.join(sorted(METHODS))}; "
                         f"or an entry point module:Class)")
    if os.getcwd() not in sys.path:  # as `python -m` would: the submission's own directory
        sys.path.insert(0, os.getcwd())
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise ValueError(f"entry point {spec}: cannot import {module_name} ({err})") from None
    cls = getattr(module, attr, None)
    if not (isinstance(cls, type) and issubclass(cls, Agent)):
        raise ValueError(f"entry point {spec}: {attr} is not an agents.Agent subclass")
    return cls


def load_agent(directory: str | Path, agent_cls: type[Agent] | None = None) -> Agent:
    """Rebuild a saved agent from ``config.json`` + ``weights.safetensors`` (no unpickling).

    A submitted agent (not a built-in method) is rebuilt through its ``agent_cls``, given by the
    caller: the class is never looked up from what the file says."""
    directory = Path(directory)
    config_file = directory / CONFIG_FILE
    if not config_file.is_file():
        raise AgentFileError(f"{directory}: no {CONFIG_FILE} (not a policy directory)")
    try:
        saved = json.loads(config_file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise AgentFileError(f"{config_file}: not valid JSON ({err})") from None
    known = {**METHODS, **({agent_cls.name: agent_cls} if agent_cls is not None else {})}
    if not isinstance(saved, dict) or saved.get("method") not in known:
        method = saved.get("method") if isinstance(saved, dict) else None
        raise AgentFileError(f"{config_file}: method: unknown method {method!r}")
    for key in ("observation_space", "action_space"):
        if not isinstance(saved.get(key), dict):
            raise AgentFileError(f"{config_file}: {key}: missing or not an object")
    try:
        agent = known[saved["method"]].from_config(saved)
    except (TypeError, ValueError, KeyError) as err:
        raise AgentFileError(f"{config_file}: config: {err}") from None
    if agent.modules():
        if not (directory / WEIGHTS_FILE).is_file():
            raise AgentFileError(f"{directory}: no {WEIGHTS_FILE}")
        try:
            agent.load_weights(directory)
        except Exception as err:  # safetensors raises its own error types
            raise AgentFileError(f"{directory / WEIGHTS_FILE}: {err}") from None
    return agent
