"""The corpus of hostile agents and faults: a submitted agent that exits, hangs, raises, eats
memory or acts outside its space fails with one line and leaves the board byte-identical; two
commands on one output directory; killed commands' temporaries; workers that outlive their
parent; litter outside the output directory. ``AREAS`` counts the cases of each."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from roadmimic.bench.cli import main
from roadmimic.core import outputs

AGENT = '''
import sys
import time

import numpy as np

from roadmimic.agents.bc import BC

MODE = {mode!r}
if MODE == "exit at import":
    sys.exit(0)
if MODE == "memory at import":
    hog = np.ones(2**31)  # 16 GiB


class Bad(BC):
    """Behavioural cloning that misbehaves in one way (MODE)."""

    name = "bad"

    def act(self, observations, deterministic=True):
        self.calls = getattr(self, "calls", 0) + 1
        actions = super().act(observations, deterministic)
        late = self.calls > 60  # past the conformance check's episodes (at most 50 steps)
        if MODE == "hangs" or (MODE == "hangs late" and late):
            print(f"hanging: {{MODE}}", flush=True)  # the sandbox can be written nowhere else
            time.sleep(3600)
        if MODE == "raises late" and late:
            raise RuntimeError("boom")
        if MODE == "NaN late" and late:
            return {{a: np.array([np.nan, 1.0]) for a in actions}}
        if MODE == "out of space late" and late:
            return {{a: np.array([99, 1]) for a in actions}}
        if MODE == "wrong agents":
            return {{"ghost": action for action in actions.values()}}
        return actions
'''

SUBMISSION = """name: bad-agent
authors: [Mallory]
agent:
  entry_point: bad_agent:Bad
  settings: {{epochs: 2, hidden: [16]}}
suite: smoke
seeds: 1
"""

# (mode, extra options, the one line's needle); the test waits out each hang's limit, so it is
# what the job needs to reach the hang on a loaded machine (tried at a load of 17 on 2 cores:
# 15 s did not reach act() at all), with a margin; a hang late must pass conformance within it
AGENT_CASES = [
    ("exit at import", [], "the agent called sys.exit(0)"),
    ("memory at import", ["--memory-limit", "3"], "exceeded the memory limit of 3 GiB"),
    ("hangs", ["--time-limit", "20"], "conformance: exceeded the wall-clock limit of 20 s"),
    ("wrong agents", [], "act() answered for ['ghost']"),
    ("raises late", [], "RuntimeError: boom"),
    ("NaN late", [], "action array([nan,  1.]) for agent_0 is not in MultiDiscrete"),
    ("out of space late", [], "action array([99,  1]) for agent_0 is not in MultiDiscrete"),
    ("hangs late", ["--time-limit", "30"], "run: exceeded the wall-clock limit of 30 s"),
]


@pytest.fixture
def board(smoke):
    """The smoke board: it holds the references, so a submission runs only its own run."""
    return smoke / "board"


def _files(directory: Path) -> dict[str, bytes]:
    return {str(p.relative_to(directory)): p.read_bytes() for p in directory.rglob("*")
            if p.is_file()}


@pytest.mark.slow
@pytest.mark.parametrize("mode, options, needle", AGENT_CASES, ids=[c[0] for c in AGENT_CASES])
def test_a_hostile_submitted_agent_fails_with_one_line_and_the_board_is_unchanged(
        board, tmp_path, capsys, monkeypatch, mode, options, needle):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bad_agent.py").write_text(AGENT.format(mode=mode))
    (tmp_path / "sub.yaml").write_text(SUBMISSION.format())
    live = tmp_path / "leaderboards" / "smoke"
    shutil.copytree(board, live)
    before = _files(live)
    code = main(["submit", "sub.yaml", "--out", str(tmp_path / "out"), *options])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and needle in lines[0], err
    assert "Traceback" not in err
    assert _files(live) == before  # whole or not at all: not even the submission file
    assert [p.name for p in (tmp_path / "leaderboards").iterdir()] == ["smoke"]  # no temporary
    assert "bad_agent" not in sys.modules  # the agent ran only in the sandbox
    # a hang case hung where it was meant to (its last output), no other case hung
    assert (f"(last output: hanging: {mode})" in err) == ("hangs" in mode) == ("hanging" in err)
    if (tmp_path / "out").exists():  # nothing of it reached the runs either
        assert not list((tmp_path / "out" / "runs").glob("*bad-agent*"))
        assert not [p for p in (tmp_path / "out").rglob("*.tmp-*")]


BAD_ACTIONS = [
    ("NaN", {"agent_0": [float("nan"), 1.0]}, "is not in MultiDiscrete"),
    ("infinite", {"agent_0": [float("inf"), 1.0]}, "is not in MultiDiscrete"),
    ("fractional", {"agent_0": [1.5, 1.0]}, "is not in MultiDiscrete"),
    ("out of range", {"agent_0": [10, 1]}, "is not in MultiDiscrete"),
    ("negative", {"agent_0": [-1, 1]}, "is not in MultiDiscrete"),
    ("wrong shape", {"agent_0": [1, 1, 1]}, "is not in MultiDiscrete"),
    ("text", {"agent_0": "left"}, "is not in MultiDiscrete"),
    ("nothing", {"agent_0": None}, "is not in MultiDiscrete"),
    ("a missing agent", {}, "act() answered for []"),
    ("an extra agent", {"agent_0": [1, 1], "ghost": [1, 1]}, "act() answered for ['agent_0', 'ghost']"),
    ("not a mapping", [[1, 1]], "act() answered for list"),
]


@pytest.mark.parametrize("actions, needle", [c[1:] for c in BAD_ACTIONS], ids=[c[0] for c in BAD_ACTIONS])
def test_every_action_of_a_submitted_agent_is_checked(actions, needle):
    import numpy as np
    from gymnasium import spaces

    from roadmimic.agents.testing import AgentFault, CheckedAgent

    class Stub:
        name = "stub"

        def act(self, observations, deterministic=True):
            return actions

    checked = CheckedAgent(Stub(), spaces.MultiDiscrete([10, 3]))
    with pytest.raises(AgentFault, match=re.escape(needle)):
        checked.act({"agent_0": np.zeros(3, np.float32)})


# --- two commands on one output directory --------------------------------------------------------


def test_a_second_grid_on_a_locked_output_directory_is_refused_naming_the_holder(tmp_path, capsys):
    out = tmp_path / "out"
    with outputs.lock(out, "roadmimic run --suite smoke (the first)"):
        assert main(["run", "--suite", "smoke", "--out", str(out), "--no-board"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"pid {os.getpid()}" in err[0]
    assert "roadmimic run --suite smoke (the first)" in err[0]
    assert sorted(p.name for p in out.iterdir()) == [outputs.LOCK_FILE]  # nothing else written


def _dead_pid() -> int:
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    return int(proc.stdout)


@pytest.mark.slow
def test_the_start_up_sweep_removes_only_temporaries_whose_owner_is_gone(tmp_path):
    out = tmp_path / "out"
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    try:
        dead = out / "demos" / f".ring.tmp-{_dead_pid()}"
        alive = out / "demos" / f".ring.tmp-{sleeper.pid}"
        half = out / "runs" / f".ring__expert__s0.json.tmp-{_dead_pid()}.json"
        for d in (dead, alive):
            d.mkdir(parents=True)
            (d / "transitions.parquet").write_text("half")
        half.parent.mkdir(parents=True)
        half.write_text("{")
        assert main(["run", "--suite", "smoke", "--methods", "expert,random", "--seeds", "1",
                     "--out", str(out), "--no-board"]) == 0
        assert not dead.exists() and not half.exists()
        assert (alive / "transitions.parquet").read_text() == "half"  # a live run's, kept
        # no litter: the simulators' and the sandbox's working files stayed inside, and went
        assert not [p for p in (out / ".scratch").rglob("*") if p.is_dir()]
    finally:
        sleeper.kill()
        sleeper.wait()


# --- killed commands -----------------------------------------------------------------------------


def test_a_killed_demos_generate_is_cleaned_up_by_the_next_run(tmp_path, short_scenario):
    scenario = short_scenario("ring", 60)
    out = tmp_path / "demos"
    proc = subprocess.Popen([sys.executable, "-m", "roadmimic.bench.cli", "demos", "generate",
                             str(scenario), "--episodes", "200", "--seed", "0", "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    tmp = tmp_path / f".demos.tmp-{proc.pid}"
    deadline = time.monotonic() + 300
    while not (tmp / "transitions.parquet").exists() and time.monotonic() < deadline:
        time.sleep(0.1)  # waiting for it to start writing, not for a window
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert tmp.exists() and not out.exists()  # what kill -9 leaves
    assert main(["demos", "generate", str(scenario), "--episodes", "1", "--seed", "0",
                 "--out", str(out)]) == 0
    assert not tmp.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demos", "ring.yaml"]


CHILD = """
import multiprocessing, os, sys, time
from roadmimic.core import outputs

def child(parent):
    outputs.die_with_parent(parent)
    time.sleep(600)

if __name__ == "__main__":
    proc = multiprocessing.get_context("spawn").Process(target=child, args=(os.getpid(),))
    proc.start()
    time.sleep(3)  # the child is past die_with_parent
    print(proc.pid, flush=True)
    os._exit(0)  # the parent dies without a word to its child
"""


def test_a_worker_dies_with_its_parent():
    done = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True,
                          timeout=120)
    pid = int(done.stdout.split()[0])
    deadline = time.monotonic() + 30  # the kernel kills it at once; reaping takes a moment
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _alive(pid)


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, IndexError):
        return False
    return state != "Z"


def test_sumo_working_files_go_to_the_scratch_directory_and_are_swept(tmp_path, monkeypatch):
    from roadmimic import envs

    monkeypatch.setenv(outputs.SCRATCH_ENV, str(tmp_path))
    stale = tmp_path / f".sumo-0.tmp-{_dead_pid()}"
    stale.mkdir()
    env = envs.make("ring", seed=0)
    env.reset(seed=0)
    mine = [p for p in tmp_path.iterdir() if p.name.endswith(f".tmp-{os.getpid()}")]
    assert len(mine) == 1 and any(mine[0].iterdir())  # routes written there
    assert not stale.exists()  # a killed process's, swept
    env.close()
    assert not list(tmp_path.iterdir())


def test_the_shared_scratch_base_goes_with_its_last_user(tmp_path, monkeypatch):
    """Without an output directory, working files go under the system temporary directory in
    one base per user; the last env to close takes the emptied base with it."""
    import tempfile

    from roadmimic import envs

    monkeypatch.delenv(outputs.SCRATCH_ENV, raising=False)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    base = tmp_path / f"roadmimic-{os.getuid()}"
    other = outputs.scratch_dir("other")  # say, a verify in progress
    env = envs.make("ring", seed=0)  # libsumo: one simulation per process
    env.reset(seed=0)
    assert len(list(base.iterdir())) == 2
    env.close()
    assert list(base.iterdir()) == [other]  # still in use
    outputs.release_scratch(other)
    assert not base.exists()


def test_a_scratch_directory_is_made_while_another_process_drops_the_empty_base(tmp_path,
                                                                                monkeypatch):
    """Found by a test run with 3 workers: the base existed when ``mkdir`` looked and another
    process's ``release_scratch`` removed it before ``exist_ok`` looked again."""
    import tempfile

    monkeypatch.delenv(outputs.SCRATCH_ENV, raising=False)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    base = tmp_path / f"roadmimic-{os.getuid()}"
    real_mkdir, raced = os.mkdir, []

    def mkdir_then_dropped(path, mode=0o777):
        if Path(path) == base and not raced:  # there when looked at, gone right after
            raced.append(path)
            raise FileExistsError(17, "File exists", str(path))
        real_mkdir(path, mode)

    monkeypatch.setattr(os, "mkdir", mkdir_then_dropped)
    path = outputs.scratch_dir("sumo")
    assert raced and path.parent == base and path.is_dir()
    outputs.release_scratch(path)
    assert not base.exists()
    (tmp_path / base.name).write_text("not a directory")  # a file in the way is not a race
    with pytest.raises(FileExistsError):
        outputs.scratch_dir("sumo")


def test_a_lock_holder_that_dies_releases_the_lock(tmp_path):
    script = ("import os, sys; from pathlib import Path; from roadmimic.core import outputs\n"
              "with outputs.lock(Path(sys.argv[1])):\n    os.kill(os.getpid(), 9)\n")
    died = subprocess.run([sys.executable, "-c", script, str(tmp_path)], check=False,
                          timeout=120, capture_output=True, text=True)
    assert died.returncode == -9, died.stderr  # killed holding the lock, not failed before it
    assert (tmp_path / outputs.LOCK_FILE).exists()
    with outputs.lock(tmp_path, "the next one"):
        info = json.loads((tmp_path / outputs.LOCK_FILE).read_text())
    assert info["pid"] == os.getpid() and info["command"] == "the next one"


AREAS = {"submitted agents": len(AGENT_CASES) + len(BAD_ACTIONS), "locks and sweeps": 3,
         "killed commands and workers": 2, "litter": 3}  # and the kill -9 grid: test_suites_boards


def test_the_corpus_counts_its_cases():
    """Each case is counted once: no two share a name, and each names the message it expects."""
    for cases in (AGENT_CASES, BAD_ACTIONS):
        names = [case[0] for case in cases]
        assert len(set(names)) == len(names), sorted(n for n in names if names.count(n) > 1)
        assert all(isinstance(case[-1], str) and case[-1] for case in cases)
    print(" ".join(f"{area}: {n}" for area, n in AREAS.items()))
