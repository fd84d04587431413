"""Containment of a process tree that runs a stranger's code: nothing it starts outlives it, it
cannot fork without bound, and it writes only where it is told.

Three mechanisms, each used where the platform has it (``available()`` says which):

- **A cgroup per job** (``Group``): a cgroup v2 directory holds every process of the job, however
  it forks or re-parents (``setsid``, double fork); ``Group.kill()`` ends them all at once
  (``cgroup.kill``) and ``Group.members()`` lists who is left. The pids controller (v2, else
  v1's) caps the job's tasks at ``MAX_TASKS``, so a fork bomb's ``fork`` fails instead of the
  machine. Needs a writable cgroup file system (root, or a delegated cgroup).
- **A child subreaper** (``become_subreaper``): orphans of the tree re-parent to the keeper
  process rather than to init, so ``descendants()`` finds them through ``/proc`` and
  ``kill_tree()`` kills and reaps them, also where there is no cgroup (Linux 3.4+, any user).
- **Landlock** (``restrict``): the calling process and everything it starts may then write only
  beneath the given directories (reading stays allowed), may not connect or bind TCP sockets
  (Landlock ABI 4+), and may not signal processes outside it (ABI 6+: the keeper is safe from
  it). Unprivileged, Linux 5.13+; where the kernel lacks it the job writes wherever its user
  may.
- **A network namespace** (``isolate_network``) for the job where it may make one (root): not
  even UDP or a Unix socket bound in the file system's abstract namespace reaches out.

Without any of them (not Linux), a job is contained only by its process group.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import itertools
import os
import signal
import time
from pathlib import Path

MAX_TASKS = 1024  # processes and threads of one job (torch and SUMO start a few dozen threads)
_PREFIX = "roadmimic-job"

_PR_SET_PDEATHSIG = 1
_PR_SET_NO_NEW_PRIVS = 38
_PR_SET_CHILD_SUBREAPER = 36


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(None, use_errno=True)


# --- subreaper and /proc ---------------------------------------------------------------------


def become_subreaper() -> bool:
    """Make orphans among this process's descendants re-parent to it (``prctl``)."""
    try:
        return _libc().prctl(_PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def parent_death_signal(sig: int) -> None:
    """Have the kernel send ``sig`` to this process when its parent dies."""
    with contextlib.suppress(OSError, AttributeError):
        _libc().prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)


def _parents() -> dict[int, int]:
    """pid -> parent pid of every live (not zombie) process."""
    found = {}
    try:
        entries = os.listdir("/proc")
    except OSError:
        return found
    for name in entries:
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat", "rb") as fh:
                fields = fh.read().rsplit(b")", 1)[1].split()
        except (OSError, IndexError):
            continue  # gone meanwhile
        if fields and fields[0] not in (b"Z", b"X"):
            found[int(name)] = int(fields[1])
    return found


def descendants(root: int) -> list[int]:
    """The live processes whose ancestry leads to ``root`` (not ``root`` itself)."""
    children: dict[int, list[int]] = {}
    for pid, parent in _parents().items():
        children.setdefault(parent, []).append(pid)
    found, todo = [], list(children.get(root, []))
    while todo:
        pid = todo.pop()
        found.append(pid)
        todo.extend(children.get(pid, []))
    return sorted(found)


def reap() -> None:
    """Collect every exited child of this process (a subreaper inherits zombies)."""
    while True:
        try:
            pid, _ = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return


def kill_tree(root: int = 0, *, timeout: float = 10.0) -> int:
    """SIGKILL every descendant of ``root`` (default: this process, which should be their
    subreaper) until none is left, reaping them; returns how many were found alive at first.
    A process forking while it is killed is caught on a later pass."""
    root = root or os.getpid()
    first = None
    deadline = time.monotonic() + timeout
    while True:
        alive = descendants(root)
        first = len(alive) if first is None else first
        if not alive or time.monotonic() > deadline:
            break
        for pid in alive:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(pid, signal.SIGKILL)
        if root == os.getpid():
            reap()
        time.sleep(0.01)
    if root == os.getpid():
        reap()
    return first


def cap_user_processes(more: int) -> None:
    """Let this process's user start at most ``more`` processes beyond those it has
    (``RLIMIT_NPROC`` counts all of the user's; root is not held by it)."""
    import resource

    uid = os.getuid()
    if uid == 0:
        return
    mine = 0
    for pid in _parents():
        with contextlib.suppress(OSError):
            mine += os.stat(f"/proc/{pid}").st_uid == uid
    soft, hard = resource.getrlimit(resource.RLIMIT_NPROC)
    cap = mine + more if hard == resource.RLIM_INFINITY else min(hard, mine + more)
    resource.setrlimit(resource.RLIMIT_NPROC, (cap, hard))


_CLONE_NEWNET = 0x40000000


def isolate_network() -> bool:
    """Move this process into a network namespace of its own, with no interface up: no
    connection of any protocol leaves it. Needs ``CAP_SYS_ADMIN`` (root); False without."""
    try:
        return _libc().unshare(_CLONE_NEWNET) == 0
    except (OSError, AttributeError):
        return False


# --- cgroups ---------------------------------------------------------------------------------


def _mounts() -> list[tuple[str, str, set[str]]]:
    """(mount point, file system type, options) of the cgroup file systems."""
    found = []
    with contextlib.suppress(OSError):
        for line in Path("/proc/self/mounts").read_text().splitlines():
            parts = line.split()
            if len(parts) >= 4 and parts[2] in ("cgroup", "cgroup2"):
                found.append((parts[1].replace("\\040", " "), parts[2], set(parts[3].split(","))))
    return found


def _own_cgroups() -> dict[str, str]:
    """Controller list ("" for v2) -> this process's cgroup path, from ``/proc/self/cgroup``."""
    found = {}
    with contextlib.suppress(OSError):
        for line in Path("/proc/self/cgroup").read_text().splitlines():
            _, controllers, path = line.split(":", 2)
            found[controllers] = path
    return found


def _v2_base() -> Path | None:
    own = _own_cgroups().get("")
    for point, kind, _ in _mounts():
        if kind == "cgroup2" and own is not None:
            return Path(point) / own.lstrip("/")
    return None


def _v1_pids_base() -> Path | None:
    own = _own_cgroups()
    for point, kind, options in _mounts():
        if kind == "cgroup" and "pids" in options:
            path = next((p for c, p in own.items() if "pids" in c.split(",")), None)
            if path is not None:
                return Path(point) / path.lstrip("/")
    return None


_NUMBERS = itertools.count()


class Group:
    """The cgroups of one job (module docstring): a v2 cgroup to list and kill its processes and
    a pids limit. ``Group.create()`` makes them where it can (``None`` if it cannot make the v2
    one); the job's first process calls ``join()`` before it runs anything of the stranger's."""

    def __init__(self, v2: Path, v1_pids: Path | None, limited: bool):
        self.v2, self.v1_pids, self.limited = v2, v1_pids, limited

    @property
    def paths(self) -> list[str]:
        """The cgroup directories a process of the job joins (``join``)."""
        return [str(p) for p in (self.v2, self.v1_pids) if p is not None]

    @classmethod
    def create(cls, max_tasks: int = MAX_TASKS) -> Group | None:
        """The cgroups of a new job, or ``None`` where there is no writable cgroup v2 with
        ``cgroup.kill`` (Linux 5.14+)."""
        base = _v2_base()
        if base is None or not (base / "cgroup.procs").exists():
            return None
        name = f"{_PREFIX}-{os.getpid()}-{next(_NUMBERS)}"
        _sweep(base)
        v2 = base / name
        try:
            v2.mkdir()
        except OSError:
            return None
        if not (v2 / "cgroup.kill").exists():
            _rmdir(v2)
            return None
        v1 = None
        if not (v2 / "pids.max").exists():  # the pids controller is v1's on a hybrid machine
            v1_base = _v1_pids_base()
            if v1_base is not None:
                _sweep(v1_base)
                with contextlib.suppress(OSError):
                    (v1_base / name).mkdir()
                    v1 = v1_base / name
        try:
            ((v1 or v2) / "pids.max").write_text(str(max_tasks))
            limited = True
        except OSError:
            limited = False
        return cls(v2, v1, limited)

    @staticmethod
    def join(paths: list[str]) -> None:
        """Move the calling process into the cgroups ``paths`` (``Group.paths``)."""
        for path in paths:
            (Path(path) / "cgroup.procs").write_text("0")

    def members(self) -> list[int]:
        """The processes in the job's cgroup (and any cgroup it made beneath)."""
        found: set[int] = set()
        for procs in [self.v2 / "cgroup.procs", *self.v2.rglob("*/cgroup.procs")]:
            with contextlib.suppress(OSError, ValueError):
                found.update(int(x) for x in procs.read_text().split())
        return sorted(found)

    def kill(self, timeout: float = 10.0) -> None:
        """Kill every process of the job and wait until the cgroup is empty."""
        deadline = time.monotonic() + timeout
        while self.members() and time.monotonic() < deadline:
            with contextlib.suppress(OSError):
                (self.v2 / "cgroup.kill").write_text("1")
            time.sleep(0.005)

    def close(self) -> None:
        """Kill what is left and remove the cgroups."""
        self.kill()
        for path in (self.v2, self.v1_pids):
            if path is not None:
                _rmdir(path)


def _rmdir(path: Path) -> None:
    for sub in sorted(path.glob("*/"), key=lambda p: -len(p.parts)):  # cgroups it made beneath
        if sub.is_dir():
            _rmdir(sub)
    deadline = time.monotonic() + 5
    while True:
        try:
            os.rmdir(path)
            return
        except FileNotFoundError:
            return
        except OSError as exc:  # EBUSY until the last killed process is gone
            if exc.errno != errno.EBUSY or time.monotonic() > deadline:
                return
            time.sleep(0.01)


def _sweep(base: Path) -> None:
    """Remove the job cgroups of processes that are gone (a parent killed with ``kill -9``)."""
    with contextlib.suppress(OSError):
        for path in base.glob(f"{_PREFIX}-*-*"):
            try:
                owner = int(path.name.split("-")[2])
            except (IndexError, ValueError):
                continue
            if owner != os.getpid() and not _alive(owner):
                with contextlib.suppress(OSError):
                    (path / "cgroup.kill").write_text("1")
                _rmdir(path)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


# --- Landlock --------------------------------------------------------------------------------

_SYS_CREATE, _SYS_ADD_RULE, _SYS_RESTRICT = 444, 445, 446  # the same on every architecture
_FS_WRITE_FILE, _FS_TRUNCATE = 1 << 1, 1 << 14
# every right that changes the file system: removing and making entries of any kind
_FS_CHANGE = sum(1 << b for b in (4, 5, 6, 7, 8, 9, 10, 11, 12))
_FS_REFER = 1 << 13  # moving or linking across directories (ABI 2)
_NET_TCP = (1 << 0) | (1 << 1)  # bind, connect (ABI 4)
_SCOPE = (1 << 0) | (1 << 1)  # abstract Unix sockets, signals (ABI 6)


class _RulesetAttr(ctypes.Structure):
    _fields_ = [("handled_access_fs", ctypes.c_uint64), ("handled_access_net", ctypes.c_uint64),
                ("scoped", ctypes.c_uint64)]


class _PathBeneath(ctypes.Structure):
    _pack_ = 1
    _fields_ = [("allowed_access", ctypes.c_uint64), ("parent_fd", ctypes.c_int32)]


def landlock_abi() -> int:
    """The kernel's Landlock ABI version (0: none)."""
    try:
        libc = _libc()
        version = libc.syscall(_SYS_CREATE, None, ctypes.c_size_t(0), ctypes.c_uint32(1))
    except (OSError, AttributeError):
        return 0
    return max(int(version), 0)


def restrict(writable: list[Path], *, files: list[Path] = ()) -> bool:
    """From now on this process and its descendants may write only beneath the directories
    ``writable`` and to the files ``files`` (``/dev/null``, say), may not use TCP and may not
    signal processes outside (module docstring, per ABI); False if the kernel has no Landlock.
    Irreversible."""
    abi = landlock_abi()
    if abi < 1:
        return False
    libc = _libc()
    fs = _FS_WRITE_FILE | _FS_CHANGE | (_FS_REFER if abi >= 2 else 0) | \
        (_FS_TRUNCATE if abi >= 3 else 0)
    attr = _RulesetAttr(fs, _NET_TCP if abi >= 4 else 0, _SCOPE if abi >= 6 else 0)
    size = ctypes.sizeof(_RulesetAttr) if abi >= 6 else (16 if abi >= 4 else 8)
    ruleset = libc.syscall(_SYS_CREATE, ctypes.byref(attr), ctypes.c_size_t(size),
                           ctypes.c_uint32(0))
    if ruleset < 0:
        raise OSError(ctypes.get_errno(), f"landlock_create_ruleset: "
                      f"{os.strerror(ctypes.get_errno())}")
    try:
        for path, rights in [*((p, fs) for p in writable),
                             *((p, fs & (_FS_WRITE_FILE | _FS_TRUNCATE)) for p in files)]:
            fd = os.open(path, os.O_PATH | os.O_CLOEXEC)
            try:
                rule = _PathBeneath(rights, fd)
                if libc.syscall(_SYS_ADD_RULE, ruleset, 1, ctypes.byref(rule), 0) < 0:
                    raise OSError(ctypes.get_errno(), f"landlock_add_rule {path}: "
                                  f"{os.strerror(ctypes.get_errno())}")
            finally:
                os.close(fd)
        if libc.prctl(_PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) != 0 or \
                libc.syscall(_SYS_RESTRICT, ruleset, 0) < 0:
            raise OSError(ctypes.get_errno(), f"landlock_restrict_self: "
                          f"{os.strerror(ctypes.get_errno())}")
    finally:
        os.close(ruleset)
    return True


def available() -> dict[str, bool]:
    """Which mechanisms this machine offers (module docstring), for reports and tests."""
    group = Group.create()
    try:
        return {"cgroup": group is not None, "pids limit": bool(group and group.limited),
                "subreaper": os.name == "posix" and os.uname().sysname == "Linux",
                "landlock": landlock_abi() >= 1,
                "network namespace": os.path.exists("/proc/self/ns/net") and os.geteuid() == 0}
    finally:
        if group is not None:
            group.close()
