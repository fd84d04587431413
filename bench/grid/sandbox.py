"""Submitted agents run here: in a separate process tree, contained, with a wall-clock and a
memory limit.

A submission names its agent by entry point (``module:Class``), and importing it runs its code;
a built-in method can be given settings that take hours. So nothing of a submission runs in the
process that builds the board: ``run(job, payload, limits)`` starts a fresh Python
(``python -m roadmimic.bench.grid.sandbox``), the *keeper*, which forks the *job* process. The
keeper dies with its parent (taking the job with it), is the job's child subreaper, and stays
outside everything below; the job, before it runs anything of the agent's,

- joins a cgroup of its own (``core.containment.Group``: every process it starts, however it
  forks, ``setsid`` and double fork included, stays in it), capped at ``MAX_TASKS`` processes and
  threads (a fork bomb's ``fork`` fails);
- caps its address space at ``Limits.memory`` bytes (``RLIMIT_AS``: an allocation past it fails
  with ``MemoryError``);
- gives up writing anywhere but its private scratch directory (Landlock,
  ``core.containment.restrict``: the answer, SUMO's working files, temporaries, a run's policy;
  the policy is moved to the run's ``policy_dir`` by ``run`` once the job answered), using TCP,
  and signalling the keeper or anything else outside it; and (as root) leaves the network in a
  namespace of its own;
- does one job of ``JOBS`` — the conformance check (``agents.testing.check_agent``) or one run
  of the grid, every action of a submitted agent checked (``agents.testing.CheckedAgent``) — and
  writes its answer as JSON to a file.

When the job process ends, nothing it started may still run: the keeper kills the whole tree
(the cgroup's ``cgroup.kill``, and every process re-parented to the keeper), and a job that left
any running fails, "left N processes running after it answered". The parent waits at most
``Limits.seconds``, then kills the whole tree the same way. A job that runs out of time or
memory, raises, exits (``sys.exit`` at import included), writes outside its scratch or answers
with something that is not a valid answer fails with ``AgentFailure``, one line saying why, and
nothing of it is used. What the job answers is data from a stranger and is checked like any
other file (a run's answer is a RunResult, bench/runs/results.py).

Where the platform lacks a mechanism, the sandbox does without it (``containment()`` says which
are in force): without a writable cgroup v2 (not root, Linux before 5.14) the tree is found
through the subreaper and ``/proc`` and the process cap is ``RLIMIT_NPROC``, per user and not
binding on root; without Landlock (Linux before 5.13) the job may write wherever its user may.
The sandbox runs the agent as the calling user, so it contains faults and the obvious escapes,
not a kernel exploit; ``verify`` and review remain the defence against forged numbers. Defaults:
``DEFAULT_LIMITS`` (docs/architecture.md#limits).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import resource
import shutil
import signal
import stat
import subprocess
import sys
from pathlib import Path
from typing import Any

from roadmimic.bench.grid.run import run_one
from roadmimic.core import containment as contain
from roadmimic.core import outputs
from roadmimic.core.userinput import Field, InputError, Validator, read_json, to_json

_INSIDE = "ROADMIMIC_SANDBOX"  # set in the sandbox's environment
MAX_TASKS = contain.MAX_TASKS  # processes and threads of one job (its cgroup's pids.max)
_POLICY = "policy"  # where, in its scratch, a run job saves the policy run() moves into place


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


def containment() -> dict[str, bool]:
    """Which of the sandbox's mechanisms this machine has (module docstring)."""
    return contain.available()


def run(job: str, payload: dict[str, Any], *, limits: Limits = DEFAULT_LIMITS) -> Any:
    """Do ``job`` (a name in ``JOBS``) on ``payload`` in a sandbox (module docstring) and return
    its answer; ``AgentFailure`` says why when it failed."""
    if job not in JOBS:
        raise ValueError(f"unknown sandbox job {job!r}")
    scratch = outputs.scratch_dir("sandbox")
    group = proc = log = None
    try:
        group = contain.Group.create(MAX_TASKS)
        # the job may write only in work/ (its answer, temporaries, a run's policy); the
        # request and the log lie beside it, out of its reach
        work = scratch / "work"
        work.mkdir()
        request, answer = scratch / "request.json", work / "answer.json"
        # the log is read through this descriptor: whatever the job puts at a path, this is
        # the file its output went to
        log = open(scratch / "log", "w+b")  # closed in finally
        request.write_text(to_json({"payload": payload, "memory": limits.memory,
                                    "work": str(work), "cgroups": group.paths if group else [],
                                    "cgroup": str(group.v2) if group else None,
                                    "capped": bool(group and group.limited)}))
        cmd = [sys.executable, "-m", "roadmimic.bench.grid.sandbox", job, str(request), str(answer),
               str(os.getpid())]
        env = {**os.environ, _INSIDE: "1", outputs.SCRATCH_ENV: str(work), "TMPDIR": str(work),
               "PYTHONDONTWRITEBYTECODE": "1"}
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log,
                                stderr=subprocess.STDOUT, start_new_session=True, env=env)
        try:
            code = proc.wait(timeout=limits.seconds)
        except subprocess.TimeoutExpired:
            last = _last_line(log)  # where it was when time ran out
            raise AgentFailure(f"{job}: exceeded the wall-clock limit of {limits.seconds:g} s"
                               + (f" (last output: {last})" if last else "")) from None
        _end(proc, group)  # nothing of the job may still run while its answer is read
        result = _answer(job, answer, code, log, limits)
        if job == "run":
            _place_policy(work / _POLICY, Path(payload["policy_dir"]))
        return result
    finally:
        _end(proc, group)
        if log is not None:
            log.close()
        outputs.release_scratch(scratch)


def _end(proc: subprocess.Popen | None, group: contain.Group | None) -> None:
    """Kill whatever is left of a sandbox: the job's cgroup, then the keeper, which (without a
    cgroup) kills the processes re-parented to it when told to stop. Idempotent."""
    if group is not None:
        group.kill()
    if proc is not None and proc.returncode is None:  # not reaped: its ids are still its own
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)  # the keeper's own process group too
            proc.wait()
    if group is not None:
        group.close()


def _place_policy(made: Path, target: Path) -> None:
    """Move the policy a run job saved in its scratch to the run's ``policy_dir`` (atomically, as
    ``bench.runs.training.train`` writes it); only directories and regular files are taken."""
    if not made.is_dir() or made.is_symlink():
        raise AgentFailure(f"run: no policy directory was saved at {target}")
    for path in made.rglob("*"):
        mode = os.lstat(path).st_mode
        if not (stat.S_ISDIR(mode) or stat.S_ISREG(mode)):
            raise AgentFailure(f"run: the policy holds {path.relative_to(made)}, which is neither "
                               "a file nor a directory")
    try:
        outputs.check_output(target, kind="policy", force=True)
    except InputError as err:
        raise AgentFailure(f"run: {err.entries[0].what}") from None
    with outputs.replacing(target, directory=True) as tmp:
        os.rmdir(tmp)
        try:
            os.rename(made, tmp)
        except OSError:  # another file system
            shutil.copytree(made, tmp)


def _answer(job: str, answer: Path, code: int, log: Any, limits: Limits) -> Any:
    if not answer.is_file() or answer.is_symlink():
        if code < 0:
            try:
                how = f"killed by signal {signal.Signals(-code).name}"
            except ValueError:  # a real-time signal has no name
                how = f"killed by signal {-code}"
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


def _last_line(log: Any) -> str:
    """The last line of the job's output, read from the parent's own descriptor of its log."""
    try:
        size = os.fstat(log.fileno()).st_size
        tail = os.pread(log.fileno(), 2000, max(0, size - 2000))
    except OSError:
        return ""
    lines = tail.decode("utf-8", "replace").strip().splitlines()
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
    """One run of the grid (``bench.grid.run.run_one``) for a submitted agent. The policy is
    saved in the job's scratch, the one place it may write, and ``run`` moves it to the run's
    ``policy_dir``; the answer names that ``policy_dir``, as ``run_one`` outside would."""
    here = str(Path(os.environ[outputs.SCRATCH_ENV]) / _POLICY)
    result = run_one({**payload, "policy_dir": here})
    if isinstance(result, dict) and isinstance(result.get("spec"), dict):
        result["spec"]["policy_dir"] = payload["policy_dir"]
    return result


JOBS = {"conformance": conformance, "run": grid_run}


def main(argv: list[str]) -> int:
    """The keeper (module docstring): start the job, then kill and reap all it left."""
    job, request, answer, parent = argv
    contain.parent_death_signal(signal.SIGTERM)  # to kill the tree on the way out
    if os.getppid() != int(parent):
        return 1
    signal.signal(signal.SIGTERM, _stop)
    contain.become_subreaper()
    data = read_json(Path(request))
    group = Path(data["cgroup"]) if data["cgroup"] else None
    keeper = os.getpid()
    pid = os.fork()
    if pid == 0:
        try:
            _job(job, data, Path(answer), keeper)
        finally:
            os._exit(0)
    _, status = os.waitpid(pid, 0)
    left = _kill_all(group)
    if left:
        plural = "es" if left > 1 else ""
        how = "answered" if Path(answer).is_file() else "ended"
        try:
            failed = "error" in read_json(Path(answer))
        except InputError:
            failed = False
        if not failed:  # a job that failed already keeps its own reason
            outputs.write_text(Path(answer), to_json({
                "error": f"left {left} process{plural} running after it {how} (killed)"}))
    if os.WIFSIGNALED(status):  # the parent reports the job's signal as its own
        sig = os.WTERMSIG(status)
        if sig not in (signal.SIGKILL, signal.SIGSTOP):
            signal.signal(sig, signal.SIG_DFL)
        os.kill(os.getpid(), sig)
    return os.waitstatus_to_exitcode(status) if os.WIFEXITED(status) else 1


def _kill_all(group: Path | None) -> int:
    """Kill every process the job left (its cgroup, and what re-parented to the keeper) and reap
    them; how many were running."""
    found = set(contain.descendants(os.getpid()))
    if group is not None:
        cgroup = contain.Group(group, None, False)
        found.update(cgroup.members())
        cgroup.kill()
    contain.kill_tree()
    return len(found)


def _stop(signum: int, frame: Any) -> None:
    contain.kill_tree()
    os._exit(1)


def _job(job: str, data: dict[str, Any], answer: Path, keeper: int) -> None:
    """The job process: contained (module docstring) before anything of the agent's runs."""
    out: dict[str, Any]
    try:
        outputs.die_with_parent(keeper)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        contain.Group.join(data["cgroups"])
        if not data["capped"]:  # the per-user cap, where no cgroup holds one
            contain.cap_user_processes(MAX_TASKS)
        _overlay_network_cache(Path(data["work"]))
        resource.setrlimit(resource.RLIMIT_AS, (data["memory"], data["memory"]))
        contain.isolate_network()  # where it cannot, Landlock still forbids TCP
        contain.restrict([Path(data["work"])], files=[Path(os.devnull)])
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
        outputs.write_text(answer, to_json(out))
    except (TypeError, ValueError) as exc:  # an answer that is not JSON
        outputs.write_text(answer, to_json({"error": f"unwritable answer: {exc}"}))
    sys.stdout.flush()
    sys.stderr.flush()


def _overlay_network_cache(work: Path) -> None:
    """The SUMO networks already built, readable through links in the job's own cache, where a
    network not built yet is built: the shared cache is not the job's to write."""
    real, mine = _network_cache(), work / "cache"
    (mine / "sumo").mkdir(parents=True)
    with contextlib.suppress(OSError):
        for entry in real.iterdir():
            if not entry.name.startswith("."):
                (mine / "sumo" / entry.name).symlink_to(entry)
    os.environ["ROADMIMIC_CACHE"] = str(mine)


def _network_cache() -> Path:
    """``envs.sumo.network.cache_root()``, without importing the envs (seconds) into a job that
    may not need them."""
    return Path(os.environ.get("ROADMIMIC_CACHE", Path.home() / ".cache" / "roadmimic")) / "sumo"


if __name__ == "__main__":
    status = main(sys.argv[1:])
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)
