"""Code that outlives the sandbox, and litter: a submitted agent's processes are all dead when
``sandbox.run`` returns (double fork into a new session, a grandchild ignoring SIGTERM, a fork
bomb capped), it writes nowhere but its scratch, and a check killed midway leaves nothing."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import pytest

from roadmimic.bench.grid import sandbox
from roadmimic.core import containment, outputs
from roadmimic.data import datasets

real_create = containment.Group.create
MARK = "ROADMIMIC_TEST_SANDBOX_MARK"  # in the environment of every process of a test's sandbox

AGENT = '''
import json
import os
import re
import signal
import socket
import time
from pathlib import Path

from roadmimic.agents.bc import BC

MODE = {mode!r}
ARGS = {args!r}


def linger(ignore_term):
    """A grandchild in a session of its own, re-parented away from the job."""
    if os.fork() == 0:
        os.setsid()
        if os.fork() == 0:
            if ignore_term:
                signal.signal(signal.SIGTERM, signal.SIG_IGN)
            time.sleep(60)
            os._exit(0)
        os._exit(0)
    os.wait()


if MODE == "double fork":
    linger(False)
    linger(False)
if MODE == "ignores SIGTERM":
    linger(True)
if MODE == "hangs after a double fork":
    linger(True)
    print("hanging after the fork", flush=True)
    time.sleep(3600)
if MODE == "fork bomb":
    forks = 0
    try:
        while forks < 100000:
            if os.fork() == 0:
                time.sleep(60)
                os._exit(0)
            forks += 1
    except OSError as exc:
        raise RuntimeError(f"fork refused after {{forks}} forks ({{exc.strerror}})") from None
if MODE == "escapes":
    allowed, refused = [], []

    def attempt(what, action):
        try:
            action()
        except OSError:
            refused.append(what)
        else:
            allowed.append(what)

    for target in ARGS["write"]:
        attempt(f"write {{target}}", lambda t=target: Path(t).write_text("escaped"))
        attempt(f"mkdir {{target}}.d", lambda t=target: os.mkdir(t + ".d"))
    attempt("delete", lambda: os.unlink(ARGS["delete"]))
    attempt("rename", lambda: os.rename(ARGS["delete"], ARGS["delete"] + ".moved"))
    attempt("connect", lambda: socket.create_connection(("127.0.0.1", ARGS["port"]), 5))
    attempt("send UDP", lambda: socket.socket(socket.AF_INET, socket.SOCK_DGRAM).sendto(
        b"escaped", ("127.0.0.1", ARGS["port"])))
    attempt("leave the cgroup", lambda: Path(ARGS["cgroup"]).write_text("0"))
    attempt("signal the keeper", lambda: os.kill(os.getppid(), signal.SIGKILL))
    raise RuntimeError(f"allowed: {{allowed}} refused: {{len(refused)}}")


class Bad(BC):
    """Behavioural cloning that leaves something behind (MODE)."""

    name = "bad"

    def act(self, observations, deterministic=True):
        self.calls = getattr(self, "calls", 0) + 1
        if MODE == "lingers in its run" and self.calls == 61:  # past the conformance check
            linger(True)
        return super().act(observations, deterministic)

    def save(self, path):
        super().save(path)
        if MODE == "killed in save":  # midway through the check: its policy just saved
            os.kill(os.getpid(), signal.SIGKILL)
'''


@pytest.fixture(scope="module")
def demos(tmp_path_factory, scenario_copy):
    """A ten-second ring and two demonstration episodes (what the conformance check trains on)."""
    root = tmp_path_factory.mktemp("hostile_sandbox")
    scenario = scenario_copy(root, "ring", 10)
    datasets.generate(str(scenario), split="train", episodes=2, seed=0, out=root / "demos")
    return scenario, root / "demos"


@pytest.fixture
def agent(tmp_path, monkeypatch, demos):
    """``agent(mode, **args)`` writes the hostile agent; returns the conformance payload. Each
    test's sandbox carries a fresh ``MARK`` to find its processes by."""
    monkeypatch.chdir(tmp_path)
    mark = uuid.uuid4().hex
    monkeypatch.setenv(MARK, mark)
    scenario, data = demos

    def make(mode: str, **args) -> dict:
        (tmp_path / "bad_agent.py").write_text(AGENT.format(mode=mode, args=args))
        return {"agent": "bad_agent:Bad", "settings": {"epochs": 1, "hidden": [8]},
                "scenario": str(scenario), "demos": str(data)}

    make.mark = mark
    return make


def _marked(mark: str) -> list[int]:
    """The live processes with ``MARK=mark`` in their environment."""
    found = []
    needle = f"{MARK}={mark}".encode()
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            if needle in Path(f"/proc/{name}/environ").read_bytes().split(b"\0"):
                state = Path(f"/proc/{name}/stat").read_text().rsplit(")", 1)[1].split()[0]
                if state != "Z":
                    found.append(int(name))
        except (OSError, IndexError):
            continue
    return found


def _fails(payload: dict, needle: str) -> str:
    with pytest.raises(sandbox.AgentFailure) as err:
        sandbox.run("conformance", payload, limits=sandbox.Limits(seconds=600))
    message = str(err.value)
    assert needle in message and "\n" not in message, message
    return message


@pytest.fixture(params=["cgroup", "subreaper"])
def mechanism(request, monkeypatch):
    """Each way the sandbox finds a job's processes: its cgroup, and where there is none (not
    root, an old kernel) the keeper as their subreaper."""
    if request.param == "cgroup":
        if not containment.available()["cgroup"]:
            pytest.skip("no writable cgroup v2 here")
    else:
        monkeypatch.setattr(containment.Group, "create", classmethod(lambda cls, *a: None))
    return request.param


def test_a_double_forked_setsid_grandchild_fails_the_job_and_is_dead_when_run_returns(
        agent, mechanism):
    payload = agent("double fork")
    _fails(payload, "conformance: left 2 processes running after it answered (killed)")
    assert _marked(agent.mark) == []  # right after run returned: not one is left


def test_a_grandchild_ignoring_sigterm_is_killed_all_the_same(agent):
    _fails(agent("ignores SIGTERM"), "conformance: left 1 process running after it answered")
    assert _marked(agent.mark) == []


def test_a_job_out_of_time_is_killed_with_its_grandchildren(agent, mechanism):
    # its last output says the grandchild was made before time ran out
    with pytest.raises(sandbox.AgentFailure, match=r"exceeded the wall-clock limit of 10 s "
                                                   r"\(last output: hanging after the fork\)"):
        sandbox.run("conformance", agent("hangs after a double fork"),
                    limits=sandbox.Limits(seconds=10))
    assert _marked(agent.mark) == []


def test_a_fork_bomb_is_capped_and_its_processes_killed(agent, monkeypatch):
    if not containment.available()["pids limit"]:
        pytest.skip("no pids controller here: root is not held by RLIMIT_NPROC")
    monkeypatch.setattr(sandbox, "MAX_TASKS", 64)
    message = _fails(agent("fork bomb"), "fork refused after")
    forks = int(message.split("fork refused after ")[1].split()[0])
    assert 0 < forks < 64, message
    assert _marked(agent.mark) == []


def test_an_agent_may_write_only_inside_its_sandbox(agent, tmp_path):
    if containment.landlock_abi() < 1:
        pytest.skip("no Landlock in this kernel: the sandbox is no file-system boundary here")
    probe = f"roadmimic-sandbox-probe-{uuid.uuid4().hex}"
    targets = [tmp_path / "outside.txt", Path.home() / probe, Path("/tmp") / probe,
               Path(__file__).resolve().parent / probe]
    keep = tmp_path / "keep.txt"
    keep.write_text("mine")
    with socket.socket() as server, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:
        server.bind(("127.0.0.1", 0))
        server.listen()
        udp.bind(("127.0.0.1", server.getsockname()[1]))
        payload = agent("escapes", write=[str(t) for t in targets], delete=str(keep),
                        port=server.getsockname()[1],
                        cgroup="/sys/fs/cgroup/unified/cgroup.procs")
        message = _fails(payload, "allowed: [] refused: 14")
        udp.setblocking(False)
        with pytest.raises(BlockingIOError):  # nothing arrived
            udp.recv(100)
    assert not [t for t in targets if t.exists() or Path(f"{t}.d").exists()], message
    assert keep.read_text() == "mine"
    assert _marked(agent.mark) == []  # the keeper was not killed before it cleaned up


def test_a_sandbox_killed_mid_conformance_leaves_nothing(agent, tmp_path, monkeypatch):
    """The job dies right after the check saved its reload copy of the policy."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    monkeypatch.setenv("TMPDIR", str(tmp))
    monkeypatch.delenv(outputs.SCRATCH_ENV, raising=False)
    _fails(agent("killed in save"), "killed by signal SIGKILL")
    assert list(tmp.iterdir()) == []  # neither the sandbox's scratch nor the check's policy
    assert _marked(agent.mark) == []


KILLED_CHECK = """
import sys
from roadmimic.bench.grid.sandbox import conformance
conformance({"agent": "bad_agent:Bad", "settings": {"epochs": 1, "hidden": [8]},
             "scenario": sys.argv[1], "demos": sys.argv[2]})
"""


def test_a_check_killed_midway_leaves_its_policy_where_the_next_sweep_removes_it(
        agent, tmp_path):
    """``check_agent`` outside a sandbox: the reload copy of the policy is a swept temporary
    of the scratch base, never a ``tempfile`` directory no sweep looks at."""
    payload = agent("killed in save")
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {k: v for k, v in os.environ.items() if k != outputs.SCRATCH_ENV}
    done = subprocess.run([sys.executable, "-c", KILLED_CHECK, payload["scenario"],
                           payload["demos"]], env={**env, "TMPDIR": str(tmp)},
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == -signal.SIGKILL, done.stderr
    base = tmp / f"roadmimic-{os.getuid()}"
    left = [p.relative_to(tmp) for p in tmp.rglob("*") if p.name == "policy"]
    assert left and all(p.parent.parent == base.relative_to(tmp) for p in left), left
    assert all(re.fullmatch(r"\.check-agent-\d+\.tmp-\d+", p.parent.name) for p in left), left
    subprocess.run([sys.executable, "-c", "from roadmimic.core import outputs; "
                    "outputs.sweep_scratch()"], env={**env, "TMPDIR": str(tmp)}, check=True,
                   timeout=120)
    assert list(tmp.iterdir()) == []


def test_containment_is_in_force_on_this_machine():
    """This machine (root, Linux 5.14+ with cgroup v2 and Landlock) has every mechanism: the
    tests above ran against all of them, not the fallbacks."""
    have = containment.available()
    if os.getuid() != 0 or not Path("/sys/fs/cgroup").exists():
        pytest.skip("not root on a Linux machine with cgroups")
    assert have == {"cgroup": True, "pids limit": True, "subreaper": True, "landlock": True,
                    "network namespace": True}


def test_the_keeper_kills_the_tree_when_its_parent_dies(agent, mechanism, tmp_path, monkeypatch):
    """``kill -9`` of the command running a sandbox: the keeper is told (SIGTERM, its parent's
    death signal) and kills the job and its grandchildren before it goes."""
    payload = agent("double fork")
    script = ("import json, sys, time\n"
              "from roadmimic.bench.grid import sandbox\n"
              "sandbox.run('conformance', json.loads(sys.argv[1]))\n")
    if mechanism == "subreaper":
        script = ("from roadmimic.core import containment\n"
                  "containment.Group.create = classmethod(lambda cls, *a: None)\n" + script)
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {k: v for k, v in os.environ.items() if k != outputs.SCRATCH_ENV}
    proc = subprocess.Popen([sys.executable, "-c", script, json.dumps(payload)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**env, "TMPDIR": str(tmp)})
    deadline = time.monotonic() + 300
    while len(_marked(agent.mark)) < 5 and time.monotonic() < deadline:  # the two lingering
        time.sleep(0.2)
    assert len(_marked(agent.mark)) >= 5  # command, keeper, job, two grandchildren
    proc.kill()
    proc.wait()
    deadline = time.monotonic() + 30  # the kernel tells the keeper at once; killing takes a moment
    while _marked(agent.mark) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert _marked(agent.mark) == []
    # what the killed command left, its cgroups and scratch, the next sandbox sweeps
    bases = [b for b in (containment._v2_base(), containment._v1_pids_base()) if b is not None]
    left = [p for b in bases for p in b.glob(f"roadmimic-job-{proc.pid}-*")]
    assert bool(left) == (mechanism == "cgroup")
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    monkeypatch.setattr(containment.Group, "create", real_create)
    group = containment.Group.create()
    if group is not None:
        group.close()
    outputs.sweep_scratch()
    assert not [p for p in left if p.exists()]
    assert list(tmp.iterdir()) == []


def test_the_job_sees_the_shared_network_cache_through_its_own(monkeypatch, tmp_path):
    """The networks already built are read through links; the shared cache is never written."""
    from roadmimic.envs.sumo import network

    for cache in (tmp_path / "cache", None):
        if cache is None:
            monkeypatch.delenv("ROADMIMIC_CACHE")
        else:
            monkeypatch.setenv("ROADMIMIC_CACHE", str(cache))
        assert sandbox._network_cache() == network.cache_root()
    monkeypatch.setenv("ROADMIMIC_CACHE", str(tmp_path / "cache"))
    (tmp_path / "cache" / "sumo" / "abc").mkdir(parents=True)
    (tmp_path / "work").mkdir()
    sandbox._overlay_network_cache(tmp_path / "work")
    assert network.cache_root() == tmp_path / "work" / "cache" / "sumo"
    assert (network.cache_root() / "abc").resolve() == tmp_path / "cache" / "sumo" / "abc"


def test_a_run_jobs_policy_is_moved_into_place_only_if_it_is_plain_files(tmp_path):
    """A run job saves its policy in its scratch (the one place it may write); ``run`` moves it
    to the run's ``policy_dir``: never a link or a special file, never over what is not a
    policy."""
    made, target = tmp_path / "made", tmp_path / "out" / "policies" / "ring__x__s0"
    (made / "sub").mkdir(parents=True)
    (made / "config.json").write_text('{"method": "x", "observation_space": 1, '
                                      '"action_space": 1}')
    (made / "sub" / "w.safetensors").write_bytes(b"w")
    os.symlink("/etc/passwd", made / "sub" / "link")
    with pytest.raises(sandbox.AgentFailure, match="sub/link, which is neither a file nor"):
        sandbox._place_policy(made, target)
    assert not target.exists()
    (made / "sub" / "link").unlink()
    os.mkfifo(made / "fifo")
    with pytest.raises(sandbox.AgentFailure, match="fifo, which is neither"):
        sandbox._place_policy(made, target)
    (made / "fifo").unlink()
    target.mkdir(parents=True)
    (target / "notes.txt").write_text("mine")
    with pytest.raises(sandbox.AgentFailure, match="is not a policy directory"):
        sandbox._place_policy(made, target)
    assert (target / "notes.txt").read_text() == "mine"
    (target / "notes.txt").unlink()
    target.rmdir()
    sandbox._place_policy(made, target)
    assert (target / "sub" / "w.safetensors").read_bytes() == b"w" and not made.exists()
    assert sorted(p.name for p in target.parent.iterdir()) == ["ring__x__s0"]  # no temporary
    with pytest.raises(sandbox.AgentFailure, match="no policy directory was saved"):
        sandbox._place_policy(made, target)


SUBMISSION = """name: bad-agent
authors: [Mallory]
agent:
  entry_point: bad_agent:Bad
  settings: {epochs: 2, hidden: [16]}
suite: smoke
seeds: 1
"""


@pytest.fixture(scope="module")
def board(tmp_path_factory):
    """A smoke board holding the references (so a submission runs only its own run)."""
    from roadmimic.bench.cli import main

    root = tmp_path_factory.mktemp("sandbox_board")
    assert main(["run", "--suite", "smoke", "--methods", "expert,random", "--seeds", "1",
                 "--out", str(root / "out"), "--board", str(root / "board")]) == 0
    return root / "board"


def test_a_submission_whose_run_leaves_a_grandchild_is_refused_and_not_ranked(
        agent, board, tmp_path, capsys):
    """The attack on ``submit``: the agent passes the check, then its run double-forks a
    grandchild that ignores SIGTERM."""
    import shutil

    from roadmimic.bench.cli import main

    agent("lingers in its run")
    (tmp_path / "sub.yaml").write_text(SUBMISSION)
    live = tmp_path / "leaderboards" / "smoke"
    shutil.copytree(board, live)
    before = {p: p.read_bytes() for p in live.rglob("*") if p.is_file()}
    code = main(["submit", "sub.yaml", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert "run: left 1 process running after it answered (killed)" in err[0], err
    assert _marked(agent.mark) == []
    assert {p: p.read_bytes() for p in live.rglob("*") if p.is_file()} == before
