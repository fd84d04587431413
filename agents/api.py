"""The agent API (docs/architecture.md#the-agent-api): what a method needs, the task it is
fitted on, its budget.

An ``Agent`` declares ``needs`` — any of ``demonstrations``, ``env_access``, ``expert_queries`` —
and ``fit(task)`` receives a ``Task`` that hands out only those: asking for anything else raises
``NeedNotDeclared``, so behavioural cloning cannot peek at the simulator. The task's envs and expert
oracle count what they are used for (agent-steps, labelled agent-states) and refuse, with
``BudgetExceeded``, to go past the ``Budget``; the counts are saved with the trained policy.

One policy acts for every vehicle: ``act({agent: obs}) -> {agent: action}`` is one batched forward
pass. ``save(dir)`` writes ``config.json`` and ``weights.safetensors`` (the directory replaced
whole, atomically); ``agents.load_agent(dir)`` rebuilds the agent from those two files, each value
checked, and never unpickles anything.
"""

from __future__ import annotations

import dataclasses
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from gymnasium import spaces
from safetensors.torch import load_file, save_file

from roadmimic.agents.settings import make_config
from roadmimic.core import outputs, seeding
from roadmimic.core.userinput import Field, InputError, Problem, to_json
from roadmimic.data.sampler import Live, Outcome, Rows, Sampler, collect_in_parts
from roadmimic.data.space_schema import SPACE, space_from_json, space_to_json
from roadmimic.data.transitions import Transitions

NEEDS = ("demonstrations", "env_access", "expert_queries")
CONFIG_FILE = "config.json"
WEIGHTS_FILE = "weights.safetensors"
# the marker core.outputs knows a policy directory by
outputs.register_kind("policy", CONFIG_FILE,
                      {"method": None, "observation_space": None, "action_space": None})


class NeedNotDeclared(PermissionError):
    """A method asked its task for something it did not declare in ``needs``."""


class BudgetExceeded(RuntimeError):
    """A method tried to use more of a resource than its budget allows."""


class AgentFileError(InputError):
    """A policy directory that cannot be loaded (missing or malformed file); names the file."""


_COUNT = Field(int, min=0, max=2**62)
MAX_WALL_SECONDS = 30 * 24 * 3600  # a month: past any training a budget allows on one core
# config.json of a policy directory (docs/architecture.md#file-formats); ``config`` is checked
# against the method's own settings (agents.settings)
POLICY_FILE: dict[str, Field] = {
    "method": Field(str, "method name", required=True, max_length=200),
    "seed": Field(int, "training seed", min=0, max=2**63 - 1),
    "config": Field(dict, "the method's settings"),
    "observation_space": Field(dict, "observation space", required=True, schema=SPACE),
    "action_space": Field(dict, "action space", required=True, schema=SPACE),
    "usage": Field(dict, "resources used in training", schema={
        "demo_transitions": _COUNT, "env_steps": _COUNT, "expert_queries": _COUNT,
        "wall_seconds": Field((int, float), min=0, max=MAX_WALL_SECONDS)}),
    "curve": Field(list, "training curve", items=Field(dict, values=Field((int, float)))),
    "extra": Field(dict, "method-specific results"),
}


@dataclasses.dataclass
class Budget:
    """Resources a method may use in ``fit``; ``None`` means unlimited.

    ``env_steps`` counts agent-steps (one vehicle for one policy step) in the task's envs,
    ``expert_queries`` one labelled agent-state each, ``demo_transitions`` rows of demonstrations.
    """

    demo_transitions: int | None = None
    env_steps: int | None = None
    expert_queries: int | None = None

    def remaining(self, usage: Usage, resource: str) -> float:
        limit = getattr(self, resource)
        return float("inf") if limit is None else limit - getattr(usage, resource)


@dataclasses.dataclass
class Usage:
    """What ``fit`` actually used: reported with the trained policy."""

    demo_transitions: int = 0
    env_steps: int = 0
    expert_queries: int = 0
    wall_seconds: float = 0.0


class Task:
    """Everything one ``fit`` may use, handed out according to the agent's declared needs.

    ``env_factory(seed)`` makes a fresh ``pettingzoo.ParallelEnv``; ``oracle_factory(env)`` the
    expert oracle labelling that env's current state (``label(agents) -> {agent: action}``).
    """

    def __init__(self, *, name: str, observation_space: spaces.Space, action_space: spaces.Space,
                 seed: int, budget: Budget | None = None, demonstrations: Any = None,
                 env_factory: Callable[[int], Any] | None = None,
                 oracle_factory: Callable[[Any], Any] | None = None,
                 needs: frozenset[str] = frozenset(NEEDS)):
        self.name = name
        self.observation_space = observation_space
        self.action_space = action_space
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.budget = budget or Budget()
        self.usage = Usage()
        self.needs = frozenset(needs)
        if demonstrations is not None and not isinstance(demonstrations, Transitions):
            demonstrations = Transitions.from_demonstrations(demonstrations)
        self._demonstrations = demonstrations
        self._env_factory = env_factory
        self._oracle_factory = oracle_factory
        self._envs_made = 0
        self._samplers_made = 0
        self._view = False

    def for_agent(self, agent: Agent) -> Task:
        """The same task restricted to what ``agent`` declared (usage is shared)."""
        view = object.__new__(Task)
        view.__dict__.update(self.__dict__)
        view.needs = frozenset(agent.needs)
        view._view = True
        return view

    def with_demonstrations(self, demonstrations: Any) -> Task:
        """The same task with other demonstrations (``Transitions`` or a loaded dataset)."""
        return Task(name=self.name, observation_space=self.observation_space,
                    action_space=self.action_space, seed=self.seed, budget=self.budget,
                    demonstrations=demonstrations, env_factory=self._env_factory,
                    oracle_factory=self._oracle_factory, needs=self.needs)

    def _require(self, need: str) -> None:
        if need not in self.needs:
            raise NeedNotDeclared(f"{self.name}: the method did not declare {need!r} in its needs")

    # --- demonstrations -------------------------------------------------------------------------

    def demonstrations(self) -> Transitions:
        """The expert demonstrations as ``Transitions``, cut to ``budget.demo_transitions``
        (whole rows, in order)."""
        self._require("demonstrations")
        if self._demonstrations is None:
            raise NeedNotDeclared(f"{self.name}: this task has no demonstrations")
        demos = self._demonstrations
        limit = self.budget.demo_transitions
        if limit is not None and len(demos) > limit:
            demos = demos.head(limit)
        self.usage.demo_transitions = max(self.usage.demo_transitions, len(demos))
        return demos

    # --- the simulator and the expert -----------------------------------------------------------

    def make_env(self) -> CountedEnv:
        """A fresh env (seeded from the task seed) whose steps count against ``env_steps``."""
        self._require("env_access")
        if self._env_factory is None:
            raise NeedNotDeclared(f"{self.name}: this task has no environment")
        self._envs_made += 1
        return CountedEnv(self._env_factory(seeding.child_seed(self.seed, self._envs_made)), self)

    def make_sampler(self, *, workers: int = 1, envs_per_worker: int = 1,
                     labels: bool = False, auto_reset: bool = True) -> CountedSampler:
        """``workers x envs_per_worker`` fresh envs stepped in parallel (``data.sampler``),
        seeded from the task seed; every live agent's step counts against ``env_steps`` and,
        with ``labels`` (the expert's action for every live agent), against ``expert_queries``.
        The env factory must be picklable for ``workers > 1`` (``scenario_task``'s and
        ``gym_task``'s are)."""
        self._require("env_access")
        if labels:
            self._require("expert_queries")
        if self._env_factory is None:
            raise NeedNotDeclared(f"{self.name}: this task has no environment")
        self._samplers_made += 1
        seeds = seeding.sampler_env_seeds(self.seed, self._samplers_made,
                                          workers * envs_per_worker)
        sampler = Sampler(self._env_factory, seeds, workers=workers, auto_reset=auto_reset,
                          make_oracle=self._oracle_factory if labels else None)
        return CountedSampler(sampler, self, labels)
    def uncounted_env(self, seed: int) -> Any:
        """A fresh env outside the budget, to check or measure a trained agent; never handed to
        the method being fitted (its view of the task refuses)."""
        if self._view or self._env_factory is None:
            raise NeedNotDeclared(f"{self.name}: no uncounted environment here")
        return self._env_factory(seed)

    def expert(self, env: Any) -> CountedOracle:
        """The expert oracle for ``env`` (from ``make_env``); each label counts as one query."""
        self._require("expert_queries")
        if self._oracle_factory is None:
            raise NeedNotDeclared(f"{self.name}: this task has no expert oracle")
        raw = env.env if isinstance(env, CountedEnv) else env
        return CountedOracle(self._oracle_factory(raw), raw, self)

    def charge(self, resource: str, amount: int) -> None:
        """Count ``amount`` of ``resource``; refuse if that would go past the budget."""
        if amount > self.budget.remaining(self.usage, resource):
            raise BudgetExceeded(
                f"{self.name}: {resource} budget of {getattr(self.budget, resource)} exceeded "
                f"({getattr(self.usage, resource)} used, {amount} more asked)")
        setattr(self.usage, resource, getattr(self.usage, resource) + amount)


class CountedEnv:
    """A ParallelEnv that charges every live agent's step to the task's ``env_steps``."""

    def __init__(self, env: Any, task: Task):
        self.env = env
        self.task = task

    def step(self, actions: dict[str, Any]):
        self.task.charge("env_steps", len(self.env.agents))
        return self.env.step(actions)

    def __getattr__(self, name: str) -> Any:  # everything else is the env's own
        return getattr(self.env, name)


class CountedSampler:
    """A ``Sampler`` that charges every live agent's step to ``env_steps`` (and, with labels,
    every labelled agent-state to ``expert_queries``) before the method can use it."""

    def __init__(self, sampler: Sampler, task: Task, labels: bool):
        self.sampler = sampler
        self.task = task
        self.labels = labels
        self.num_envs = sampler.num_envs
        self.workers = sampler.workers
        self.max_agents = sampler.max_agents
        self._live = 0

    def _charged(self, live: Live) -> Live:
        if self.labels:
            self.task.charge("expert_queries", len(live.slot))
        self._live = len(live.slot)
        return live

    def reset(self, seeds: dict[int, int | None] | None = None) -> Live:
        return self._charged(self.sampler.reset(seeds))

    def step(self, actions: np.ndarray) -> tuple[Outcome, Live]:
        self.task.charge("env_steps", self._live)
        outcome, live = self.sampler.step(actions)
        return outcome, self._charged(live)

    def collect(self, actor: Any, rows: int, seed: int) -> Rows:
        """``Sampler.collect``, charged (see ``collect_local``)."""
        return collect_in_parts(self, actor, rows, seed)

    def start_remote(self, actor: Any, rows: int, seed: int) -> None:
        self._check_room(rows * (self.workers - 1))
        self.sampler.start_remote(actor, rows, seed)

    def collect_local(self, actor: Any, rows: int, seed: int) -> Rows:
        """A collect may overshoot its rows by one env step per env, so that much must be left
        in the budget before it starts; the rows taken are charged when they arrive."""
        self._check_room(rows)
        return self._charged_rows([self.sampler.collect_local(actor, rows, seed)])[0]

    def gather_remote(self) -> list[Rows]:
        return self._charged_rows(self.sampler.gather_remote())

    def join(self, local: Rows, remote: list[Rows]) -> Rows:
        return self.sampler.join(local, remote)

    def episodes(self, actors: list[Any], counts: list[int], seeds: list[int],
                 max_agent_steps: list[int]) -> list[Any]:
        """``Sampler.episodes``, each part's agent-steps (and labels) charged as it arrives;
        ``max_agent_steps`` must fit in what the budget has left."""
        room = min(self.task.budget.remaining(self.task.usage, "env_steps"),
                   self.task.budget.remaining(self.task.usage, "expert_queries")
                   if self.labels else float("inf"))
        if sum(max_agent_steps) > room:
            raise ValueError(f"episodes: {sum(max_agent_steps)} agent-steps asked for, "
                             f"{room} left in the budget")
        parts = self.sampler.episodes(actors, counts, seeds, max_agent_steps)
        for part in parts:
            if part is not None:
                self.task.charge("env_steps", part.agent_steps)
                if self.labels:
                    self.task.charge("expert_queries", part.agent_steps)
        return parts

    @property
    def first_env(self) -> Any:
        return self.sampler.first_env

    def _check_room(self, rows: int) -> None:
        if self.labels:
            raise ValueError("collect gives no expert labels: use step")
        need = rows + self.num_envs * self.max_agents if rows else 0
        if need > self.task.budget.remaining(self.task.usage, "env_steps"):
            self.task.charge("env_steps", need)  # refuses, naming the budget

    def _charged_rows(self, parts: list[Rows]) -> list[Rows]:
        for part in parts:
            self.task.charge("env_steps", len(part.arrays["obs"]))
        self._live = self.sampler.live_count
        return parts

    def close(self) -> None:
        self.sampler.close()


class CountedOracle:
    """An expert oracle charging each labelled agent-state to the task's ``expert_queries``."""

    def __init__(self, oracle: Any, env: Any, task: Task):
        self.oracle = oracle
        self.env = env
        self.task = task

    def label(self, agents: list[str] | None = None) -> dict[str, np.ndarray]:
        agents = list(self.env.agents if agents is None else agents)
        self.task.charge("expert_queries", len(agents))
        return self.oracle.label(agents)

    @property
    def last_commands(self) -> dict[str, Any] | None:
        """The unquantised commands of the last labels, if the oracle keeps them."""
        return getattr(self.oracle, "last_commands", None)


class Agent(ABC):
    """One imitation method with one policy shared by all vehicles (see module docstring).

    Subclasses set ``name``, ``needs``, ``summary`` and a ``Config`` dataclass (its fields are the
    method's settings, ``--set key=value`` on the CLI), and implement ``fit``, ``act`` and
    ``_build`` (make the modules for given spaces, so ``load`` can fill them with weights).
    ``version`` goes up when a change to the method (its code or a default) changes what it
    trains, so that a resumed grid makes its runs again (``bench.grid.resume.finished``).
    """

    name: ClassVar[str]
    needs: ClassVar[frozenset[str]]
    summary: ClassVar[str]
    version: ClassVar[int] = 1
    # budget resources the method trains until they are spent: a budget must limit them
    spends: ClassVar[tuple[str, ...]] = ()
    action_modes: ClassVar[tuple[str, ...]] = ("accel_lane", "accel_steer")
    Config: ClassVar[type]

    def __init__(self, config: Any = None, *, seed: int = 0, **settings: Any):
        self.config = config if config is not None else make_config(self.Config, settings)
        self.seed = int(seed)
        self.observation_space: spaces.Space | None = None
        self.action_space: spaces.Space | None = None
        self.curve: list[dict[str, float]] = []  # the training curve, one row per epoch/round
        self.usage = Usage()
        self.extra: dict[str, Any] = {}  # method-specific results saved in config.json

    # --- fitting --------------------------------------------------------------------------------

    def train(self, task: Task, progress: Callable[[dict[str, float]], None] | None = None
              ) -> Agent:
        """Fit on ``task`` (restricted to the declared needs) and record resources used."""
        view = task.for_agent(self)
        self.observation_space, self.action_space = task.observation_space, task.action_space
        torch.manual_seed(self.seed)
        self._progress = progress
        start = time.perf_counter()
        try:
            self.fit(view)
        finally:
            task.usage.wall_seconds += time.perf_counter() - start
            self.usage = dataclasses.replace(task.usage)
        return self

    @abstractmethod
    def fit(self, task: Task) -> None:
        """Learn from what ``task`` hands out; append rows to ``self.curve``."""

    def log(self, **row: float) -> None:
        self.curve.append({k: float(v) for k, v in row.items()})
        if getattr(self, "_progress", None) is not None:
            self._progress(self.curve[-1])

    # --- acting ---------------------------------------------------------------------------------

    @abstractmethod
    def act(self, observations: dict[str, np.ndarray], deterministic: bool = True
            ) -> dict[str, np.ndarray]:
        """Actions for every agent in ``observations``, in one batched forward pass."""

    def reset(self) -> None:
        """Forget per-episode state (observation history); called at every env reset."""

    def bind(self, env: Any) -> None:
        """Called with each env before the agent acts in it (the expert baseline reads it)."""

    # --- persistence ----------------------------------------------------------------------------

    @abstractmethod
    def _build(self) -> None:
        """Create the modules for ``self.observation_space`` / ``self.action_space``."""

    def modules(self) -> dict[str, torch.nn.Module]:
        """The modules whose weights ``save`` writes (``name.param`` keys)."""
        return {}

    def save(self, directory: str | Path) -> Path:
        """Write the policy directory: replaced whole and atomically, and only if it is absent or
        a policy directory already (``core.outputs``)."""
        directory = Path(directory)
        outputs.check_output(directory, kind="policy", force=True)
        tensors = {f"{m}.{k}": v.detach().contiguous().clone()
                   for m, module in self.modules().items()
                   for k, v in module.state_dict().items()}
        config = {
            "method": self.name, "seed": self.seed,
            "config": dataclasses.asdict(self.config),
            "observation_space": space_to_json(self.observation_space),
            "action_space": space_to_json(self.action_space),
            "usage": dataclasses.asdict(self.usage), "curve": self.curve, "extra": self.extra,
        }
        with outputs.replacing(directory, directory=True) as tmp:
            save_file(tensors, str(tmp / WEIGHTS_FILE))
            (tmp / CONFIG_FILE).write_text(to_json(config))
        return directory

    @classmethod
    def from_config(cls, saved: dict[str, Any]) -> Agent:
        """The agent ``saved`` (a ``config.json`` checked against ``POLICY_FILE``) describes."""
        agent = cls(make_config(cls.Config, saved.get("config", {})), seed=saved.get("seed", 0))
        agent.observation_space = space_from_json(saved["observation_space"], "observation_space")
        agent.action_space = space_from_json(saved["action_space"], "action_space")
        agent.usage = Usage(**saved.get("usage", {}))
        agent.curve = list(saved.get("curve", []))
        agent.extra = dict(saved.get("extra", {}))
        agent._build()
        return agent

    def load_weights(self, directory: Path) -> None:
        """Fill the modules from ``weights.safetensors``, refusing (``AgentFileError``, naming
        the tensor) a weight that is not finite or a standardiser's ``std`` that is not positive:
        either would make every action NaN or the same, silently."""
        file = directory / WEIGHTS_FILE
        tensors = load_file(str(file))
        for key, tensor in tensors.items():
            if not tensor.is_floating_point():
                continue
            if not bool(torch.isfinite(tensor).all()):
                raise AgentFileError(Problem("has values that are not finite numbers", key,
                                             str(file)))
            if key.rpartition(".")[2] == "std" and not bool((tensor > 0).all()):
                raise AgentFileError(Problem("a standard deviation must be > 0", key,
                                             str(file)))
        for m, module in self.modules().items():
            prefix = f"{m}."
            state = {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}
            module.load_state_dict(state)
