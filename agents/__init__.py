"""Imitation agents behind one API (``agents.api``), one shared policy for all vehicles.

``METHODS`` maps each method name (``roadmimic methods list``) to its ``Agent`` class: the
learners (``bc``, ``dagger``, ``apprenticeship``, ``maxent``, ``airl``, ``gail``, ``gaifo``) and the
calibration baselines (``expert``, ``random``, ``constant_velocity``); ``agents.registry`` has it
with ``make_agent``, ``resolve_method`` and ``load_agent``.

The names below load their modules on first use (PEP 562), so ``from roadmimic import agents``
costs nothing until a method is used.
"""

from __future__ import annotations

# first: the numeric platform is pinned before numpy and torch load (core/numerics.py)
from roadmimic.core import numerics  # noqa: F401  # isort: skip

import importlib
import pkgutil
from typing import Any

from roadmimic.agents.catalogue import LEARNERS

# each public name -> the module of this package that defines it
_HOMES = {
    **dict.fromkeys(("CONFIG_FILE", "POLICY_FILE", "WEIGHTS_FILE", "Agent", "AgentFileError",
                     "Budget", "BudgetExceeded", "NeedNotDeclared", "Task", "Usage"), "api"),
    **dict.fromkeys(("ENTRY_POINT", "METHODS", "is_entry_point", "load_agent", "make_agent",
                     "resolve_method"), "registry"),
    "SettingsError": "settings",
    # each built-in learner's class, from its module (agents/catalogue.py)
    **{home.split(":")[1]: home.split(":")[0] for home in LEARNERS.values()},
}

_MODULES = {m.name for m in pkgutil.iter_modules(__path__)}  # agents.nets, agents.spaces...

__all__ = sorted(_HOMES)


def __getattr__(name: str) -> Any:
    if name in _MODULES:  # ``agents.nets`` after ``from roadmimic import agents``
        return importlib.import_module(f"{__name__}.{name}")
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{home}"), name)
    globals()[name] = value  # later look-ups are plain attribute reads
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_HOMES) | _MODULES)
