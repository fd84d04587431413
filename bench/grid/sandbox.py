"""Submitted agents run here: in a separate process, with a wall-clock and a memory limit.

A submission names its agent by entry point (``module:Class``), and importing it runs its code;
a built-in method can be given settings that take hours. So nothing of a submission runs in the
process that builds the board: ``run(job, payload, limits)`` starts a fresh Python
(``python -m roadmimic.bench.grid.sandbox``) that

- dies with its parent (``core.outputs.die_with_parent``) and runs in its own process group, all
  of which is killed when the job ends or its time is up;
- caps its address space at ``Limits.memory`` bytes (``RLIMIT_AS``: an allocation past it fails
  with ``MemoryError``);
- does one job of ``JOBS`` — the conformance check (``agents.testing.check_agent``) or one run
  of the grid, every action of a submitted agent checked (``agents.testing.CheckedAgent``) — and
  writes its answer as JSON to a file.

The parent waits at most ``Limits.seconds``. A job that runs out of time or memory, raises,
exits (``sys.exit`` at import included) or answers with something that is not a valid answer
fails with ``AgentFailure``, one line saying why, and nothing of it is used. What the job answers
is data from a stranger and is checked like any other file (a run's answer is a RunResult,
bench/runs/results.py). The limits are not a security boundary against code written to attack the
machine (it runs as the same user); they stop the faults a board must survive: hangs, crashes,
exits, runaway memory, invalid actions. Defaults: ``DEFAULT_LIMITS`` (docs/architecture.md#limits).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import resource
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

from roadmimic.bench.grid.run import run_one
from roadmimic.core import outputs
from roadmimic.core.userinput import Field, InputError, Validator, read_json, to_json

_INSIDE = "ROADMIMIC_SANDBOX"  # set in the sandbox's environment


LIMITS: dict[str, Field] = {
    "seconds": Field((int, float), "wall-clock limit [s]", required=True, above=0,
                     max=7 * 24 * 3600),
    "memory": Field(int, "memory limit [bytes]", required=True, min=2**28, max=2**44),
}


@dataclasses.dataclass(frozen=True)
class Limits:
    """What one sandboxed job may use (checked against ``LIMITS``)."""

    seconds: float = 3600.0  # wall clock, from process start to answer
    memory: int = 8 * 2**30  # bytes of address space (torch and a simulator take ~2 GiB)

    def __post_init__(self) -> None:
        v = Validator()
        v.mapping(dataclasses.asdict(self), LIMITS, "limits")
        v.raise_problems()


DEFAULT_LIMITS = Limits()


class AgentFailure(Exception):
    """A sandboxed job failed; the message is the one-line reason."""


def inside() -> bool:
    """Is this process a sandbox?"""
    return os.environ.get(_INSIDE) == "1"


def run(job: str, payload: dict[str, Any], *, limits: Limits = DEFAULT_LIMITS) -> Any:
    """Do ``job`` (a name in ``JOBS``) on ``payload`` in a sandbox (module docstring) and return
    its answer; ``AgentFailure`` says why when it failed."""
    if job not in JOBS:
        raise ValueError(f"unknown sandbox job {job!r}")
    scratch = outputs.scratch_dir("sandbox")
    try:
        request, answer, log = scratch / "request.json", scratch / "answer.json", scratch / "log"
        request.write_text(to_json({"payload": payload, "memory": limits.memory}))
        cmd = [sys.executable, "-m", "roadmimic.bench.grid.sandbox", job, str(request), str(answer),
               str(os.getpid())]
        env = {**os.environ, _INSIDE: "1", outputs.SCRATCH_ENV: str(scratch)}
        with open(log, "wb") as out:
            proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out,
                                    stderr=subprocess.STDOUT, start_new_session=True, env=env)
        try:
            code = proc.wait(timeout=limits.seconds)
        except subprocess.TimeoutExpired:
            raise AgentFailure(f"{job}: exceeded the wall-clock limit of {limits.seconds:g} s"
                               ) from None
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)  # the job's own children too
            proc.wait()
        return _answer(job, answer, code, log, limits)
    finally:
        outputs.release_scratch(scratch)


def _answer(job: str, answer: Path, code: int, log: Path, limits: Limits) -> Any:
    if not answer.is_file():
        if code < 0:
            how = f"killed by signal {signal.Signals(-code).name}"
        else:
            how = f"exited with code {code}"
        last = _last_line(log)
        raise AgentFailure(f"{job}: the process {how} without an answer"
                           + (f" (last output: {last})" if last else ""))
    try:
        data = read_json(answer)
    except InputError as err:
        raise AgentFailure(f"{job}: unreadable answer ({err.entries[0].what})") from None
    if not isinstance(data, dict) or set(data) not in ({"result"}, {"error"}):
        raise AgentFailure(f"{job}: not a sandbox answer")
    if "error" in data:
        error = str(data["error"])
        if error == "MemoryError":
            error = f"exceeded the memory limit of {limits.memory / 2**30:g} GiB"
        raise AgentFailure(f"{job}: {error[:500]}")
    return data["result"]


def _last_line(log: Path) -> str:
    try:
        with open(log, "rb") as fh:
            fh.seek(max(0, os.path.getsize(log) - 2000))
            lines = fh.read().decode("utf-8", "replace").strip().splitlines()
    except OSError:
        return ""
    return lines[-1][:200] if lines else ""


# --- the jobs (run inside the sandbox) ----------------------------------------------------------


def conformance(payload: dict[str, Any]) -> dict[str, Any]:
    """``check_agent`` on a scenario with two demonstration episodes and a small budget: needs
    honoured, valid actions, seeded determinism, save/load equivalence."""
    import torch

    from roadmimic import agents
    from roadmimic.agents.api import Budget
    from roadmimic.agents.tasks import scenario_task
    from roadmimic.agents.testing import check_agent
    from roadmimic.bench.runs.training import method_settings
    from roadmimic.data import datasets

    agent_cls = agents.resolve_method(payload["agent"])
    try:
        config = method_settings(agent_cls, dict(payload["settings"]))
    except InputError as err:
        raise InputError.of(err, "agent.settings") from None
    data = datasets.load(Path(payload["demos"]))
    # one thread, as every run has (bench.grid.runner): the check compares two trainings' weights
    # bit for bit, and on a busy machine work split over threads need not add up the same way twice
    torch.set_num_threads(1)

    def make_task():
        return scenario_task(payload["scenario"], demonstrations=data, seed=0,
                             budget=Budget(env_steps=2048, expert_queries=2048))

    report = check_agent(lambda: agent_cls(config, seed=0), make_task, max_steps=50)
    return {**report, "usage": dataclasses.asdict(report["usage"])}


def grid_run(payload: dict[str, Any]) -> dict[str, Any]:
    """One run of the grid (``bench.grid.run.run_one``) for a submitted agent."""
    return run_one(payload)


JOBS = {"conformance": conformance, "run": grid_run}


def main(argv: list[str]) -> int:
    job, request, answer, parent = argv
    outputs.die_with_parent(int(parent))
    out: dict[str, Any]
    try:
        data = read_json(request)
        resource.setrlimit(resource.RLIMIT_AS, (data["memory"], data["memory"]))
        out = {"result": JOBS[job](data["payload"])}
    except MemoryError:
        out = {"error": "MemoryError"}
    except SystemExit as exc:
        out = {"error": f"the agent called sys.exit({exc.code!r})"}
    except BaseException as exc:  # whatever the agent raises is its run's failure
        what = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        known = isinstance(exc, (InputError, AssertionError)) and what  # says what is wrong
        out = {"error": what if known else f"{type(exc).__name__}: {what}".rstrip(": ")}
    try:
        outputs.write_text(Path(answer), to_json(out))
    except (TypeError, ValueError) as exc:  # an answer that is not JSON
        outputs.write_text(Path(answer), to_json({"error": f"unwritable answer: {exc}"}))
    return 0


if __name__ == "__main__":
    status = main(sys.argv[1:])
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)  # not waiting for threads the agent may have left running
