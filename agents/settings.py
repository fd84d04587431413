"""A method's settings: the fields of its ``Config`` dataclass, checked against one schema.

Settings come from strangers — suite files, submissions, ``roadmimic train --set``, a policy's
``config.json`` — so every value is checked before any work starts, with the declarative
``envs.userinput.Field``: its type is the default's (a float setting takes an integer, a tuple
setting a list of integers), and its bounds come, in this order, from the dataclass field's own
``metadata["schema"]``, from ``SETTINGS`` (the vocabulary the built-in methods share: a
``batch_size`` means the same in BC and in PPO), or from generous limits by type (``GENERIC``)
that still stop a 10^12-wide layer or a 10^18-sample batch. The config's ``__post_init__``
checks what needs more than one field.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from roadmimic.envs.userinput import Field, InputError, Problem, Validator

_LAYERS = Field((list, tuple), "hidden layer widths", items=Field(int, min=1, max=4096),
                min_items=1, max_items=8)
_STEPS = Field(int, min=0, max=10**9)


def _count(lo: int, hi: int, doc: str = "") -> Field:
    return Field(int, doc, min=lo, max=hi)


def _fraction(doc: str = "") -> Field:
    return Field((int, float), doc, min=0, max=1)


def _rate(doc: str = "") -> Field:
    return Field((int, float), doc, above=0, max=10)


SETTINGS: dict[str, Field] = {
    # supervised (agents/bc.py, agents/dagger.py)
    "hidden": _LAYERS, "history": _count(1, 64), "bins": _count(1, 1001),
    "components": _count(1, 64), "epochs": _count(1, 100_000),
    "batch_size": _count(1, 65_536), "learning_rate": _rate(),
    "weight_decay": Field((int, float), min=0, max=10), "validation": _fraction(),
    "patience": _count(0, 100_000), "rounds": _count(1, 10_000),
    "episodes_per_round": _count(1, 10_000), "beta": _fraction(),
    # PPO and the learned rewards (agents/rl.py, agents/ppo.py, agents/adversarial.py,
    # agents/feature_matching.py and the methods on them)
    "rollout_steps": _count(1, 10**7), "workers": _count(1, 256),
    "envs_per_worker": _count(1, 64), "n_epochs": _count(1, 10_000), "gamma": _fraction(),
    "gae_lambda": _fraction(), "clip_range": Field((int, float), above=0, max=10),
    "ent_coef": Field((int, float), min=0, max=10), "vf_coef": Field((int, float), min=0, max=100),
    "max_grad_norm": Field((int, float), above=0, max=1e6), "net_arch": _LAYERS,
    "bc_epochs": _count(0, 100_000), "value_warmup_rounds": _count(0, 100_000),
    "disc_hidden": _LAYERS, "disc_learning_rate": _rate(), "disc_epochs": _count(1, 10_000),
    "disc_batch_size": _count(1, 65_536), "disc_grad_penalty": Field((int, float), min=0, max=1e6),
    "disc_label_smoothing": Field((int, float), min=0, max=0.5),
    "disc_replay": _count(0, 1000), "epsilon": Field((int, float), min=0, max=1e6),
    "rounds_per_iteration": _count(1, 10_000), "reward_learning_rate": _rate(),
    "reward_l2": Field((int, float), min=0, max=1e6),
}

GENERIC: dict[type, Field] = {
    bool: Field(bool),
    int: Field(int, min=-10**9, max=10**9),
    float: Field((int, float), min=-1e12, max=1e12),
    str: Field(str, max_length=200),
    tuple: Field((list, tuple), items=Field((int, float), min=-1e6, max=1e6), max_items=64),
    list: Field((list, tuple), items=Field((int, float), min=-1e6, max=1e6), max_items=64),
}


class SettingsError(InputError):
    """A setting a method does not have, or a value it cannot take; names the setting."""


def _default(field: dataclasses.Field) -> Any:
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    return None


def _field_for(field: dataclasses.Field) -> Field:
    if "schema" in field.metadata:
        return field.metadata["schema"]
    default = _default(field)
    kind = bool if isinstance(default, bool) else type(default)
    spec = SETTINGS.get(field.name) or GENERIC.get(kind)
    if spec is None:  # no default to go by: any plain value
        return Field((str, int, float, bool), max_length=200)
    return spec


def schema(config_cls: type) -> dict[str, Field]:
    """Every setting of ``config_cls`` (a dataclass) and what it accepts (module docstring).
    A setting whose default is not ``None`` cannot be set to ``None``."""
    return {f.name: dataclasses.replace(_field_for(f), required=_default(f) is not None)
            for f in dataclasses.fields(config_cls)}


def check(config_cls: type, values: Any, v: Validator, path: str = "") -> None:
    """Add the problems of ``values`` (a mapping of settings) to ``v``, under ``path``."""
    v.mapping(values, schema(config_cls), path, partial=True)


def make_config(config_cls: type, values: dict[str, Any], *, where: str = "") -> Any:
    """``config_cls`` built from ``values``, each checked (``SettingsError`` names the setting)
    and converted to its default's type (an integer to a float, a list to a tuple)."""
    v = Validator(where)
    check(config_cls, values, v)
    v.raise_problems(SettingsError)
    defaults = {f.name: _default(f) for f in dataclasses.fields(config_cls)}
    converted = {}
    for key, value in values.items():
        default = defaults[key]
        if isinstance(default, float) and not isinstance(value, bool) and value is not None:
            value = float(value)
        elif isinstance(default, tuple) and isinstance(value, list):
            value = tuple(value)
        converted[key] = value
    try:
        return config_cls(**converted)
    except (TypeError, ValueError) as err:
        raise SettingsError(Problem(str(err), where=where)) from None
