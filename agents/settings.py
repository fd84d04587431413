"""A method's settings: the fields of its ``Config`` dataclass, checked against one schema.

Settings come from strangers — suite files, submissions, ``roadmimic train --set``, a policy's
``config.json`` — so every value is checked before any work starts, with the declarative
``core.userinput.Field``: its type is the default's (a float setting takes an integer, a tuple
setting a list of integers), and its bounds come, in this order, from the dataclass field's own
``metadata["schema"]``, from ``SETTINGS`` (the vocabulary the built-in methods share: a
``batch_size`` means the same in BC and in PPO), or from generous limits by type (``GENERIC``)
that still stop a 10^12-wide layer or a 10^18-sample batch.

The maxima are of what a run can hold, not of what is sensible: a layer at most 4096 wide and 8
deep (and every network at most ``agents.nets.MAX_PARAMETERS``, counted before it is allocated),
a batch at most 65,536 rows, passes, rounds and epochs at most 10^4-10^5, a rollout at most 10^7
agent-steps (inside ``bench.runs.training.MAX_BUDGET``). Time is not capped here: settings inside
these bounds can still take days, which is what the sandbox's wall-clock limit stops in ``submit``
and ``verify`` (bench/grid/sandbox.py).

This module is the one home of every bound: a built-in ``Config`` declares fields and defaults
only, and its ``__post_init__`` calls ``check_config`` (the same schema ``make_config`` and
``--set`` use), adding only what needs more than one field. So a value is accepted or refused
alike from Python, the command line and a file.
"""

from __future__ import annotations

import contextlib
import dataclasses
import inspect
import re
from typing import Any

from roadmimic.core.userinput import (
    Field,
    InputError,
    Problem,
    Validator,
    join_field,
    type_name,
)

_LAYERS = Field((list, tuple), "hidden layer widths", items=Field(int, min=1, max=4096),
                min_items=1, max_items=8)
_STEPS = Field(int, min=0, max=10**9)


def _count(lo: int, hi: int, doc: str = "") -> Field:
    return Field(int, doc, min=lo, max=hi)


def _fraction(doc: str = "") -> Field:
    return Field((int, float), doc, min=0, max=1)


def _rate(doc: str = "") -> Field:
    return Field((int, float), doc, above=0, max=10)


# the string settings' vocabularies (the methods' code reads them from here)
HEADS = ("categorical", "gaussian", "mixture")  # agents.nets.PolicyNet's action heads
ALGORITHMS = ("projection", "max_margin")  # apprenticeship learning's two (Abbeel & Ng 2004)
SELECTIONS = ("on_policy", "validation")  # which DAgger round is returned
BETA_SCHEDULES = ("exponential", "indicator")
REWARD_FORMS = ("softplus", "logit")  # AIRL's reward from the discriminator


def _choice(choices: tuple[str, ...], doc: str) -> Field:
    return Field(str, doc, choices=choices, max_length=200)


SETTINGS: dict[str, Field] = {
    # supervised (agents/bc.py, agents/dagger.py)
    "head": _choice(("auto", *HEADS), "action head (auto: categorical on a discrete space, "
                                      "gaussian on a Box)"),
    "hidden": dataclasses.replace(_LAYERS, doc="hidden layer widths of the policy network"),
    "history": _count(1, 64, "observations stacked per vehicle (1 = Markov policy)"),
    "bins": _count(1, 1001, "categorical head on a Box space: bins per action dimension"),
    "components": _count(1, 64, "mixture head: Gaussian components"),
    "epochs": _count(1, 100_000, "passes over the training data"),
    "batch_size": _count(1, 65_536, "rows per gradient step"),
    "learning_rate": _rate("Adam step size"),
    "weight_decay": Field((int, float), "Adam weight decay (L2)", min=0, max=10),
    # all of them held out would leave nothing to train on
    "validation": Field((int, float), "fraction of demonstration trajectories held out for "
                                      "early stopping", min=0, below=1),
    "patience": _count(0, 100_000, "epochs without a better validation loss before stopping"),
    "rounds": _count(1, 10_000, "DAgger rounds: roll out, label, aggregate, retrain"),
    "episodes_per_round": _count(1, 10_000, "episodes rolled out per round"),
    "beta": _fraction("exponential schedule base: beta_i = beta ** (i - 1)"),
    "beta_schedule": _choice(BETA_SCHEDULES, "how the expert's share beta_i falls per round"),
    "select": _choice(SELECTIONS, "which round is returned"),
    "selection_episodes": _count(1, 10_000, "episodes each candidate round is rolled out on "
                                            "to select one"),
    # PPO and the learned rewards (agents/rl.py, agents/ppo.py, agents/adversarial.py,
    # agents/feature_matching.py and the methods on them)
    "rollout_steps": _count(1, 10**7, "agent-steps per PPO rollout, over every env and vehicle"),
    "workers": _count(1, 256, "processes stepping envs (this one included)"),
    "envs_per_worker": _count(1, 64, "envs per process (SUMO: 1, libsumo runs one per process)"),
    "overlap": Field(bool, "with workers > 1, the workers sample the next rollout while the "
                           "policy updates (their rows one update old, weighed by the policy "
                           "that drew them)"),
    # 1 would leave the workers nothing to sample, 0 the learner
    "learner_share": Field((int, float), "with overlap, the share of each rollout the learner "
                                         "samples itself", above=0, below=1),
    "n_epochs": _count(1, 10_000, "PPO passes over each rollout"),
    "gamma": Field((int, float), "discount factor", above=0, max=1),
    "gae_lambda": _fraction("GAE lambda (Schulman et al. 2016)"),
    "clip_range": Field((int, float), "PPO ratio clip epsilon", above=0, max=10),
    "ent_coef": Field((int, float), "entropy bonus weight", min=0, max=10),
    "vf_coef": Field((int, float), "value loss weight", min=0, max=100),
    "max_grad_norm": Field((int, float), "gradient norm clip", above=0, max=1e6),
    "net_arch": dataclasses.replace(_LAYERS, doc="hidden layer widths of actor and critic"),
    "bc_epochs": _count(0, 100_000, "behavioural-cloning warm start of the actor (0 = none)"),
    "value_warmup_rounds": _count(0, 100_000, "rounds that fit only the critic (after a warm "
                                              "start)"),
    "disc_hidden": dataclasses.replace(_LAYERS, doc="hidden layer widths of the discriminator"),
    "disc_learning_rate": _rate("discriminator Adam step size"),
    "disc_epochs": _count(1, 10_000, "discriminator passes over each round's generated data"),
    "disc_batch_size": _count(1, 65_536, "discriminator rows per gradient step"),
    "disc_grad_penalty": Field((int, float), "gradient penalty weight on the discriminator",
                               min=0, max=1e6),
    # at 0.5 both labels are 0.5: the discriminator would learn nothing
    "disc_label_smoothing": Field((int, float), "discriminator label smoothing", min=0,
                                  below=0.5),
    "reward_form": _choice(REWARD_FORMS, "AIRL's reward from its discriminator"),
    "algorithm": _choice(ALGORITHMS, "apprenticeship learning's weight update"),
    "disc_replay": _count(0, 1000, "earlier rounds of generated rows the discriminator keeps "
                                   "training on"),
    "epsilon": Field((int, float), "stop when the margin ||mu_E - mu|| is this small", min=0,
                     max=1e6),
    "rounds_per_iteration": _count(1, 10_000, "PPO rollouts with one reward before the next "
                                              "reward update"),
    "reward_learning_rate": _rate("ascent step on the reward weights, per unit of ||mu_E||"),
    "reward_l2": Field((int, float), "L2 pull on the reward weights", min=0, max=1e6),
    "normalize_advantage": Field(bool, "standardise the advantages of each PPO minibatch"),
    "reward_scale": Field(bool, "divide the learned reward (and a terminal state's value) by "
                                "the running root mean square of its discounted returns"),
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
    fields = schema(config_cls)
    if isinstance(values, dict):  # a vocabulary is worded by its setting's name
        for key, value in values.items():
            spec = fields.get(key)
            if (spec is not None and spec.choices is not None and isinstance(value, str)
                    and value not in spec.choices):
                v.problem(join_field(path, key), f"{key} must be one of "
                                                 f"{', '.join(spec.choices)}, not {value!r}")
        fields = {k: dataclasses.replace(f, choices=None) if f.choices is not None
                  and isinstance(values.get(k), str) else f for k, f in fields.items()}
    v.mapping(values, fields, path, partial=True)


def check_config(config: Any) -> None:
    """Refuse (``SettingsError``, naming the setting) a config whose fields are not all inside
    the schema: every ``Config.__post_init__`` calls it, so a config built in Python obeys the
    same bounds as one read from a file or ``--set``."""
    v = Validator()
    check(type(config), {f.name: getattr(config, f.name)
                         for f in dataclasses.fields(config)}, v)
    v.raise_problems(SettingsError)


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
    except SettingsError as err:
        raise SettingsError.of(err, where=where) from None
    except (TypeError, ValueError) as err:
        raise SettingsError(Problem(str(err), where=where)) from None


def describe(config_cls: type) -> list[dict[str, Any]]:
    """Every setting of ``config_cls``: name, type, default and one line of meaning — the
    comment on the field in the dataclass (the class's own or a base class's), else the shared
    vocabulary's doc (``SETTINGS``), else nothing (``roadmimic methods show``)."""
    comments: dict[str, str] = {}
    for cls in reversed(config_cls.__mro__):  # a subclass's comment wins
        with contextlib.suppress(OSError, TypeError):
            for name, comment in _FIELD_COMMENT.findall(inspect.getsource(cls)):
                comments[name] = comment.strip()
    out = []
    for f in dataclasses.fields(config_cls):
        default = _default(f)
        meaning = comments.get(f.name) or _field_for(f).doc
        out.append({"name": f.name, "type": type_name(default).split()[-1],
                    "default": list(default) if isinstance(default, tuple) else default,
                    "meaning": meaning})
    return out


# ``    name: type = default  # meaning`` in a dataclass body
_FIELD_COMMENT = re.compile(r"(?m)^    (\w+): [^=\n]+=[^#\n]*#\s*(.+)$")
