"""Parallel sampling of per-vehicle envs: many envs in worker processes, one batch per step.

A ``Sampler`` steps ``workers x envs_per_worker`` ParallelEnvs in lock-step: the learner's own
process is the first worker and steps its share while ``workers - 1`` worker processes step
theirs. Each process owns its envs (libsumo allows one simulation per process, so a SUMO scenario
takes one env per worker; highway-env and Gymnasium envs may share a worker). At every step the
learner gets the observations of *every live vehicle of every env* as one array and answers with
one array of actions, so the policy runs one batched forward pass per step, in the learner.

That lock-step costs a round trip per env step, and the learner does every vehicle's bookkeeping,
so ``step`` does not get faster with more workers. ``collect`` is the fast path for on-policy
rollouts: the learner sends each worker a frozen, picklable actor (``actor(obs, rng) ->
(sampled, executed)`` and ``actor.log_prob``) once per rollout, every process — the learner's
included — collects its share of rows from its own envs with its own noise stream, and the
learner joins the parts. One round trip per rollout, and the bookkeeping runs where the envs
are. In parts (``start_remote``, ``collect_local``, ``gather_remote``, ``join``), the learner can
work while the workers collect (``ppo.RolloutCollector``'s overlap).

Vehicles are addressed by *slot*: env ``e``'s agent ``possible_agents[j]`` is slot
``e * max_agents + j``. ``step`` returns, for each row that acted, the reward, whether the vehicle
terminated or was truncated there and the observation it ended in (``next_obs``), and then the rows
that act next: vehicles that go on, vehicles that arrived, and, in ``auto_reset`` mode, the first
vehicles of an env's next episode (its own seeded stream, ``env.reset()``). Everything is
deterministic for a given list of env seeds, ``workers`` and ``envs_per_worker``.

A worker that dies (killed, out of memory, a crash in the simulator) is reported as a
``SamplerError`` naming it and its exit code; the learner never waits on a dead pipe. Workers exit
on their own when the learner's end of their pipe closes (the learner died).
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import multiprocessing.connection
import os
import traceback
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from roadmimic.core import outputs, seeding
from roadmimic.data.rollout import NoStepsLeft, Rollouts, collect

# why a vehicle left, as small integers in the step result
ENDS = ("", "collision", "off_road", "arrived", "horizon", "done")
WAIT_SECONDS = 600.0  # a worker step taking longer than this is reported as hung


class SamplerError(RuntimeError):
    """A worker died, hung or raised; the message names the worker."""


@dataclasses.dataclass
class Live:
    """The vehicles that act next: one row each."""

    slot: np.ndarray  # (k,) int64
    obs: np.ndarray  # (k, obs_dim) float32
    first: np.ndarray  # (k,) bool: the vehicle's first observation (a new trajectory)
    labels: np.ndarray | None = None  # (k, ...) the expert's action, when asked for


@dataclasses.dataclass
class Outcome:
    """What became of the rows that acted, in the order of the actions given."""

    reward: np.ndarray  # (m,) float64, the env's own reward
    terminated: np.ndarray  # (m,) bool: ended with no successor state (collision, arrival...)
    truncated: np.ndarray  # (m,) bool: ended at the horizon
    next_obs: np.ndarray  # (m, obs_dim) float32: the observation after the step
    end: np.ndarray  # (m,) int8 index into ENDS ("" while the vehicle goes on)
    finished: list[int]  # envs whose episode ended at this step


ROLLOUT_FIELDS = ("obs", "actions", "executed", "log_prob", "next_obs", "env_reward",
                  "terminated", "truncated", "failed", "successor", "traj", "step")
_ARRIVED = ENDS.index("arrived")
_FAILED = (ENDS.index("collision"), ENDS.index("off_road"))


@dataclasses.dataclass
class Rows:
    """One ``collect``: every live vehicle's transitions, in step order (see ``collect``)."""

    arrays: dict[str, np.ndarray]  # ROLLOUT_FIELDS -> (N, ...) arrays
    finished_returns: list[float]  # the env return of each vehicle that ended in these rows


class EnvGroup:
    """Some envs stepped together, in this process; a worker process runs one of these."""

    def __init__(self, make_env: Callable[[int], Any], seeds: Sequence[int], first_env: int,
                 auto_reset: bool, make_oracle: Callable[[Any], Any] | None):
        self.envs = [make_env(int(s)) for s in seeds]
        self.seeds = [int(s) for s in seeds]
        self.first_env = first_env
        self.auto_reset = auto_reset
        self.oracles = None if make_oracle is None else [make_oracle(env) for env in self.envs]
        env0 = self.envs[0]
        self.max_agents = len(env0.possible_agents)
        self.index = {a: j for j, a in enumerate(env0.possible_agents)}
        self.obs_dim = int(np.prod(env0.observation_space(env0.possible_agents[0]).shape))
        self._obs: list[dict[str, np.ndarray]] = [{} for _ in self.envs]
        self._acting: list[list[str]] = [[] for _ in self.envs]
        self._new: list[set[str]] = [set() for _ in self.envs]
        # collect's bookkeeping, kept across rollouts: slot -> its vehicle's trajectory id,
        # age and return so far; the action noise stream and the seed it came from
        self._traj: dict[int, int] = {}
        self._age: dict[int, int] = {}
        self._return: dict[int, float] = {}
        self._next_traj = 0
        self._rng: np.random.Generator | None = None
        self._rng_seed: int | None = None

    # --- commands -------------------------------------------------------------------------------

    def reset(self, seeds: dict[int, int | None] | None = None) -> Live:
        """Reset every env (``seeds``: env index -> seed, default: the construction seeds), or
        only the envs named in ``seeds``; returns the live rows of the whole group."""
        which = range(len(self.envs)) if seeds is None else [k - self.first_env for k in seeds]
        for i in which:
            seed = self.seeds[i] if seeds is None else seeds[i + self.first_env]
            self._start(i, seed)
        return self._live()

    def step(self, actions: np.ndarray, labels: bool = True) -> tuple[Outcome, Live]:
        n_rows = sum(len(a) for a in self._acting)
        reward = np.zeros(n_rows)
        terminated = np.zeros(n_rows, bool)
        truncated = np.zeros(n_rows, bool)
        next_obs = np.zeros((n_rows, self.obs_dim), np.float32)
        end = np.zeros(n_rows, np.int8)
        finished = []
        row = 0
        for i, env in enumerate(self.envs):
            acting = self._acting[i]
            if not acting:
                continue
            acts = {a: actions[row + k] for k, a in enumerate(acting)}
            obs, rew, term, trunc, info = env.step(acts)
            for k, a in enumerate(acting):
                r = row + k
                reward[r] = rew.get(a, 0.0)
                terminated[r] = bool(term.get(a, False))
                truncated[r] = bool(trunc.get(a, False))
                next_obs[r] = obs[a]
                if terminated[r] or truncated[r]:
                    reason = info.get(a, {}).get("end", "horizon" if truncated[r] else "done")
                    end[r] = ENDS.index(reason) if reason in ENDS else ENDS.index("done")
            row += len(acting)
            self._new[i] = {a for a in obs if a not in acts}
            self._obs[i] = obs
            self._acting[i] = list(env.agents)
            if not env.agents:
                finished.append(i + self.first_env)
                if self.auto_reset:
                    self._start(i, None)
        return (Outcome(reward, terminated, truncated, next_obs, end, finished),
                self._live(labels))

    def collect(self, actor: Callable[[np.ndarray, np.random.Generator], tuple], rows: int,
                seed: int) -> tuple[Rows, Live]:
        """Step this group's envs with ``actor`` until at least ``rows`` rows (whole env steps).

        ``actor(obs, rng)`` returns (sampled, executed): the draws and the actions the env takes;
        ``actor.log_prob(obs, sampled)`` scores the draws, once for all rows at the end. A row is
        one live vehicle's step.
        ``successor`` is the row of the same vehicle's next step in these rows, or -1; ``traj``
        numbers each vehicle's trajectory, and a vehicle still driving at the end goes on in the
        next ``collect`` under the same number.
        ``terminated`` means no successor state (a crash, leaving the road); arriving at the end
        of the map counts as ``truncated``, like the horizon. The noise stream starts from
        ``seed`` and goes on across calls with the same seed.
        """
        if self._rng is None or self._rng_seed != seed:
            self._rng, self._rng_seed = np.random.default_rng(seed), seed
        live = self._live(labels=False)
        parts: dict[str, list[np.ndarray]] = {k: [] for k in ROLLOUT_FIELDS
                                              if k not in ("successor", "log_prob")}
        successor: list[int] = []
        row_of_slot: dict[int, int] = {}  # the last row of each live slot, to link successors
        finished_returns: list[float] = []
        done = 0
        while done < rows:
            n = len(live.slot)
            if n == 0:
                raise RuntimeError("no vehicle is live in any env")
            slots = live.slot.tolist()
            for k, (slot, first) in enumerate(zip(slots, live.first.tolist())):
                if first or slot not in self._traj:
                    self._traj[slot] = self._next_traj
                    self._next_traj += 1
                    self._age[slot] = 0
                    self._return[slot] = 0.0
                elif slot in row_of_slot:
                    successor[row_of_slot[slot]] = done + k
            obs = live.obs
            sampled, executed = actor(obs, self._rng)
            outcome, live = self.step(executed, labels=False)
            arrived = outcome.end == _ARRIVED
            parts["obs"].append(obs)
            parts["actions"].append(sampled)
            parts["executed"].append(executed)
            parts["next_obs"].append(outcome.next_obs)
            parts["env_reward"].append(outcome.reward)
            parts["terminated"].append(outcome.terminated & ~arrived)
            parts["truncated"].append(outcome.truncated | arrived)
            parts["failed"].append(np.isin(outcome.end, _FAILED))
            parts["traj"].append(np.array([self._traj[s] for s in slots], np.int64))
            parts["step"].append(np.array([self._age[s] for s in slots], np.int64))
            successor += [-1] * n
            ended = (outcome.terminated | outcome.truncated).tolist()
            for k, slot in enumerate(slots):
                self._age[slot] += 1
                self._return[slot] += float(outcome.reward[k])
                if ended[k]:
                    finished_returns.append(self._return.pop(slot))
                    del self._traj[slot]
                    row_of_slot.pop(slot, None)
                else:
                    row_of_slot[slot] = done + k
            done += n
        arrays = {k: np.concatenate(v) for k, v in parts.items()}
        arrays["successor"] = np.asarray(successor, np.int64)
        arrays["log_prob"] = actor.log_prob(arrays["obs"], arrays["actions"])  # once, batched
        return Rows(arrays, finished_returns), self._live()

    def episodes(self, actor: Any, episodes: int, seed: int, max_agent_steps: int
                 ) -> Rollouts | None:
        """``episodes`` whole episodes of this group's env (seeds from ``seed``), acting with
        ``actor(obs, labels)`` (``actor.reset()`` at each episode's start) and the expert
        labelling every state: ``rollout.collect``, where the env lives. ``None`` when
        ``max_agent_steps`` allows not one step."""
        if len(self.envs) != 1:
            raise ValueError("episodes: one env per worker")
        try:
            return collect(self.envs[0], actor, episodes=episodes, seed=seed,
                           oracle=self.oracles[0] if self.oracles else None,
                           on_reset=actor.reset, max_agent_steps=max_agent_steps)
        except NoStepsLeft:
            return None

    def close(self) -> None:
        for env in self.envs:
            env.close()

    # --- helpers --------------------------------------------------------------------------------

    def _start(self, i: int, seed: int | None) -> None:
        obs, _ = self.envs[i].reset(seed=seed)
        self._obs[i] = obs
        self._acting[i] = list(self.envs[i].agents)
        self._new[i] = set(self._acting[i])

    def _live(self, labels: bool = True) -> Live:
        slots, rows, first = [], [], []
        for i, acting in enumerate(self._acting):
            base = (i + self.first_env) * self.max_agents
            obs, new = self._obs[i], self._new[i]
            for a in acting:
                slots.append(base + self.index[a])
                rows.append(obs[a])
                first.append(a in new)
        obs = (np.asarray(rows, np.float32).reshape(len(rows), self.obs_dim))
        if not labels or self.oracles is None:
            return Live(np.asarray(slots, np.int64), obs, np.asarray(first, bool))
        found = []
        for i, acting in enumerate(self._acting):
            if acting:
                lab = self.oracles[i].label(acting)
                found += [np.asarray(lab[a]) for a in acting]
        return Live(np.asarray(slots, np.int64), obs, np.asarray(first, bool),
                    np.asarray(found) if found else None)


def _worker(conn: multiprocessing.connection.Connection, make_env: Callable[[int], Any],
            seeds: Sequence[int], first_env: int, auto_reset: bool,
            make_oracle: Callable[[Any], Any] | None, learner: int) -> None:
    """A worker process: builds its envs, then answers commands until told to close or until
    the learner's end of the pipe is gone; the kernel kills it if the learner dies mid-step."""
    outputs.die_with_parent(learner)
    try:
        group = EnvGroup(make_env, seeds, first_env, auto_reset, make_oracle)
        conn.send(("ok", (group.max_agents, group.obs_dim)))
    except BaseException:
        conn.send(("error", traceback.format_exc(limit=8)))
        return
    try:
        while True:
            try:
                command, payload = conn.recv()
            except (EOFError, OSError):
                return  # the learner is gone
            if command == "close":
                break
            try:
                if command == "reset":
                    result = group.reset(payload)
                elif command == "collect":
                    result = group.collect(*payload)
                elif command == "episodes":
                    result = group.episodes(*payload)
                else:
                    result = group.step(payload)
            except BaseException:
                conn.send(("error", traceback.format_exc(limit=8)))
                break
            conn.send(("ok", result))
    finally:
        group.close()


class Sampler:
    """``len(seeds)`` envs made by ``make_env(seed)``, stepped by ``workers`` processes: this one
    (the learner's) and ``workers - 1`` worker processes, each with ``len(seeds) / workers`` envs.

    The learner's own share is stepped while the workers step theirs, so ``workers=2`` on two
    cores samples up to twice as fast as ``workers=1``. ``make_env`` (and ``make_oracle``) must be
    picklable when ``workers > 1``: module-level functions or objects of importable classes. With
    ``make_oracle(env)``, every ``Live`` carries the expert's action for each row, labelled where
    the env lives.
    """

    def __init__(self, make_env: Callable[[int], Any], seeds: Sequence[int], *,
                 workers: int = 1, auto_reset: bool = True,
                 make_oracle: Callable[[Any], Any] | None = None):
        n = len(seeds)
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        if n < workers or n % workers:
            raise ValueError(f"{n} envs do not split evenly over {workers} workers")
        self.num_envs = n
        self.workers = workers
        self.per_worker = n // workers
        self._procs: list[Any] = []
        self._conns: list[multiprocessing.connection.Connection] = []
        self._lives: list[Live] = []
        self._closed = False
        self._pending = False  # the workers are collecting (start_remote, not yet gathered)
        self._local: EnvGroup | None = None
        per = self.per_worker
        ctx = multiprocessing.get_context("spawn")
        try:
            for w in range(1, workers):  # start the workers first: they build envs meanwhile
                mine, theirs = ctx.Pipe()
                proc = ctx.Process(target=_worker, name=f"roadmimic-sampler-{w}", daemon=True,
                                   args=(theirs, make_env, list(seeds[w * per:(w + 1) * per]),
                                         w * per, auto_reset, make_oracle, os.getpid()))
                proc.start()
                theirs.close()
                self._procs.append(proc)
                self._conns.append(mine)
            self._local = EnvGroup(make_env, seeds[:per], 0, auto_reset, make_oracle)
            shapes = {(self._local.max_agents, self._local.obs_dim)}
            shapes |= {tuple(self._receive(w)) for w in range(1, workers)}
        except BaseException:
            self.close()
            raise
        if len(shapes) != 1:
            raise SamplerError(f"the envs do not share one observation size: {sorted(shapes)}")
        self.max_agents, self.obs_dim = shapes.pop()

    # --- the batched interface -----------------------------------------------------------------

    def reset(self, seeds: dict[int, int | None] | None = None) -> Live:
        """Reset all envs (their construction seeds), or those in ``seeds`` (env -> seed)."""
        targets = range(self.workers) if seeds is None else sorted(
            {k // self.per_worker for k in seeds})
        parts = {w: None if seeds is None else {k: s for k, s in seeds.items()
                                                 if k // self.per_worker == w} for w in targets}
        for w in targets:
            if w:
                self._send(w, ("reset", parts[w]))
        if not self._lives:
            self._lives = [Live(np.zeros(0, np.int64), np.zeros((0, self.obs_dim), np.float32),
                                np.zeros(0, bool))] * self.workers
        for w in targets:
            self._lives[w] = self._local.reset(parts[w]) if w == 0 else self._receive(w)
        return _concat(self._lives)

    def step(self, actions: np.ndarray) -> tuple[Outcome, Live]:
        """Step every env with ``actions`` (one row per row of the last ``Live``, in order)."""
        bounds = np.cumsum([0] + [len(live.slot) for live in self._lives])
        for w in range(1, self.workers):
            self._send(w, ("step", actions[bounds[w]:bounds[w + 1]]))
        results = [self._local.step(actions[bounds[0]:bounds[1]])]
        results += [self._receive(w) for w in range(1, self.workers)]
        self._lives = [live for _, live in results]
        outcomes = [out for out, _ in results]
        outcome = Outcome(
            *(np.concatenate([getattr(o, f) for o in outcomes]) for f in
              ("reward", "terminated", "truncated", "next_obs", "end")),
            finished=[k for o in outcomes for k in o.finished])
        return outcome, _concat(self._lives)

    def collect(self, actor: Callable[[np.ndarray, np.random.Generator], tuple], rows: int,
                seed: int) -> Rows:
        """At least ``rows`` on-policy rows from all envs (``EnvGroup.collect`` says what they
        hold), each process collecting an equal share with ``actor`` (picklable when
        ``workers > 1``) and a noise stream of its own: ``seed`` itself in the learner (so one
        worker draws what one process always drew), a seed derived from it in each worker.
        Trajectory ids are unique across workers (worker ``w``'s ``k``-th is ``k * workers + w``)
        and stable across calls; the parts are joined in worker order. ``reset`` first."""
        return collect_in_parts(self, actor, rows, seed)

    # ``collect`` in parts, so that the learner can work while the workers collect:
    # ``start_remote`` returns at once, ``gather_remote`` waits for what it started.

    def start_remote(self, actor: Callable, rows: int, seed: int) -> None:
        """Each worker process starts collecting ``rows`` rows with ``actor``."""
        if self._pending:
            raise RuntimeError("the workers are still collecting: gather_remote first")
        for w in range(1, self.workers):
            self._send(w, ("collect", (actor, rows, seeding.child_seed(seed, w))))
        self._pending = self.workers > 1

    def collect_local(self, actor: Callable, rows: int, seed: int) -> Rows:
        """The learner's own share: ``rows`` rows from its envs."""
        part, self._lives[0] = self._local.collect(actor, rows, seed)
        return part

    def gather_remote(self) -> list[Rows]:
        """The workers' parts of what ``start_remote`` started, in worker order."""
        if not self._pending:
            return []
        self._pending = False
        parts = []
        for w in range(1, self.workers):
            part, self._lives[w] = self._receive(w)
            parts.append(part)
        return parts

    def join(self, local: Rows, remote: list[Rows]) -> Rows:
        """The learner's part and the workers' as one: trajectory ids made unique across
        workers, successors offset to the joined rows."""
        parts = [local, *remote]
        offsets = np.cumsum([0] + [len(p.arrays["obs"]) for p in parts])
        for w, part in enumerate(parts):
            a = part.arrays
            a["traj"] = a["traj"] * self.workers + w
            a["successor"] = np.where(a["successor"] >= 0, a["successor"] + offsets[w], -1)
        return Rows({k: np.concatenate([p.arrays[k] for p in parts]) for k in parts[0].arrays},
                    [r for p in parts for r in p.finished_returns])

    def episodes(self, actors: Sequence[Any], counts: Sequence[int], seeds: Sequence[int],
                 max_agent_steps: Sequence[int]) -> list[Rollouts | None]:
        """Whole episodes in every process at once (``EnvGroup.episodes``; one env per
        worker): process ``w`` runs ``counts[w]`` episodes from ``seeds[w]`` within
        ``max_agent_steps[w]``, acting with ``actors[w]`` (picklable). The parts, in worker
        order; a process with no episodes to run gives ``None``."""
        for w in range(1, self.workers):
            if counts[w]:
                self._send(w, ("episodes", (actors[w], counts[w], seeds[w], max_agent_steps[w])))
        parts = [self._local.episodes(actors[0], counts[0], seeds[0], max_agent_steps[0])
                 if counts[0] else None]
        return parts + [self._receive(w) if counts[w] else None for w in range(1, self.workers)]

    @property
    def first_env(self) -> Any:
        """The learner's first env (for what all envs share: spaces, codec, horizon)."""
        return self._local.envs[0]

    @property
    def live_count(self) -> int:
        """Rows in the current ``Live``: the vehicles that act next."""
        return sum(len(live.slot) for live in self._lives)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._local is not None:
            self._local.close()
        for conn in self._conns:
            try:
                conn.send(("close", None))
            except (OSError, ValueError):
                pass
        for proc in self._procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.kill()
                proc.join()
        for conn in self._conns:
            conn.close()
        if any(proc.exitcode for proc in self._procs):  # killed or crashed: left its scratch
            outputs.sweep_scratch()

    def __enter__(self) -> Sampler:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # --- the pipes (worker w >= 1 is self._procs[w - 1]) ----------------------------------------

    def _send(self, w: int, message: tuple) -> None:
        try:
            self._conns[w - 1].send(message)
        except (OSError, ValueError):
            raise self._died(w) from None

    def _receive(self, w: int) -> Any:
        conn, proc = self._conns[w - 1], self._procs[w - 1]
        ready = multiprocessing.connection.wait([conn, proc.sentinel], timeout=WAIT_SECONDS)
        if conn not in ready:
            if not ready:
                raise SamplerError(f"sampler worker {w} (pid {proc.pid}) did not answer within "
                                   f"{WAIT_SECONDS:.0f} s")
            raise self._died(w)
        try:
            status, payload = conn.recv()
        except (EOFError, OSError):
            raise self._died(w) from None
        if status == "error":
            raise SamplerError(f"sampler worker {w} (pid {proc.pid}) failed:\n{payload}")
        return payload

    def _died(self, w: int) -> SamplerError:
        proc = self._procs[w - 1]
        proc.join(timeout=1)
        return SamplerError(f"sampler worker {w} (pid {proc.pid}) died "
                            f"(exit code {proc.exitcode})")


def collect_in_parts(sampler: Any, actor: Callable, rows: int, seed: int) -> Rows:
    """``collect`` on anything with the parts (a ``Sampler``, or one that counts what it takes):
    equal shares, the workers collecting while the learner does."""
    share = -(-rows // sampler.workers)
    sampler.start_remote(actor, share, seed)
    return sampler.join(sampler.collect_local(actor, share, seed), sampler.gather_remote())


def _concat(lives: list[Live]) -> Live:
    labels = [lv.labels for lv in lives if lv.labels is not None]
    return Live(np.concatenate([lv.slot for lv in lives]),
                np.concatenate([lv.obs for lv in lives]),
                np.concatenate([lv.first for lv in lives]),
                np.concatenate(labels) if labels else None)
