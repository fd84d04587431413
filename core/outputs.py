"""What a command writes, in one place: atomic replacement, temporaries and their owners, locks,
scratch directories, and worker processes that die with their parent.

- ``replacing(target)`` is the one way a file or directory is written: the content goes to a
  temporary sibling ``.NAME.tmp-PID`` and is renamed over ``target`` only once complete, so an
  interrupted command (even ``kill -9``) never leaves half an output; a failed one removes its
  temporary.
- ``check_output`` refuses to replace what the command did not make: an existing directory is
  replaced only with ``force`` and only when it is of the same kind (a dataset, a policy, a board:
  recognised by its own marker file, ``MARKERS``), never a non-regular file, never an input of
  the same command.
- ``sweep(directory)`` removes temporaries whose owner process is gone (never a live command's).
- ``lock(directory)`` is held by the one command writing into an output directory; a second one
  is refused, told who holds it.
- ``scratch_dir(prefix)`` is where a simulator's working files go (SUMO's routes): inside the
  output directory when the command set one (``SCRATCH_ENV``), else under the system temporary
  directory; ``release_scratch`` removes it, and the shared base there once it is empty;
  leftovers of killed processes are swept by the next one.
- ``die_with_parent()`` makes a worker process exit when the process that started it dies.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import itertools
import json
import os
import re
import shutil
import signal
import socket
import stat
import sys
import tempfile
import time
from collections.abc import Iterable, Iterator
from pathlib import Path

from roadmimic.core.userinput import InputError, Problem

TEMPORARY = re.compile(r"^\.(?P<name>.+)\.(?:tmp|old)-(?P<pid>\d+)(?:\.\w+)?$")
LOCK_FILE = ".roadmimic.lock"
SCRATCH_ENV = "ROADMIMIC_SCRATCH"
# kind -> (marker file, keys its JSON object must have, or key -> value it must hold)
MARKERS: dict[str, tuple[str, dict[str, object]]] = {
    "dataset": ("metadata.json", {"kind": "roadmimic.demonstrations"}),
    "policy": ("config.json", {"method": None, "observation_space": None, "action_space": None}),
    "board": ("results.json", {"suite": None, "ranks": None, "methods": None}),
    "export": ("roadmimic-export.json", {"kind": None}),  # any format of data/export.py
}


class OutputError(InputError):
    """An output that cannot or must not be written; names the parameter (``out``)."""


def temporary_name(target: Path, tag: str = "tmp", pid: int | None = None) -> Path:
    """``.NAME.tmp-PID`` beside ``target`` (the suffix is kept, so writers keyed on it work)."""
    pid = os.getpid() if pid is None else pid
    return target.parent / f".{target.name}.{tag}-{pid}{target.suffix}"


def owner_alive(pid: int) -> bool:
    """Is process ``pid`` alive on this machine?"""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    return True


def sweep(directory: Path, name: str | None = None) -> list[Path]:
    """Remove the temporaries in ``directory`` (of ``name`` only, if given) whose owner process is
    gone; returns what was removed."""
    removed = []
    try:
        entries = list(Path(directory).iterdir())
    except OSError:
        return removed
    for path in entries:
        m = TEMPORARY.match(path.name)
        if not m or (name is not None and m["name"] != name) or owner_alive(int(m["pid"])):
            continue
        remove(path)
        removed.append(path)
    return removed


def remove(path: Path) -> None:
    """Remove a file or a directory tree (nothing if it is gone)."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


def _write_error(target: Path, exc: OSError) -> OutputError:
    return OutputError(Problem(f"{target}: cannot write there: {exc.strerror or exc}", "out"))


def is_kind(path: Path, kind: str) -> bool:
    """Is ``path`` a directory of ``kind`` (its marker file, ``MARKERS``)?"""
    from roadmimic.core.userinput import read_json

    marker, wanted = MARKERS[kind]
    if not path.is_dir() or path.is_symlink():
        return False
    try:
        data = read_json(path / marker)
    except InputError:
        return False
    return isinstance(data, dict) and all(
        key in data and (value is None or data[key] == value) for key, value in wanted.items())


def check_output(target: Path, *, kind: str | None = None, force: bool = False,
                 inputs: Iterable[Path] = (), replace_file: bool = False) -> None:
    """Refuse an output that would replace what the command did not make (module docstring).

    ``kind`` is the directory kind the command writes (``None``: a file). An existing file is
    replaced only when ``replace_file`` says it is one of the command's own (the caller checked
    its content), and only if it is a regular file.
    """
    target = Path(target)
    for given in inputs:
        a, b = _resolved(target), _resolved(Path(given))
        if a == b or a in b.parents or b in a.parents:
            raise OutputError(Problem(f"{target}: is (or holds, or is inside) {given}, an input "
                                      "of this command", "out"))
    if not os.path.lexists(target):
        return
    mode = os.lstat(target).st_mode
    if kind is None:
        if stat.S_ISDIR(mode):
            raise OutputError(Problem(f"{target}: is a directory; expected a file name", "out"))
        if not stat.S_ISREG(mode):
            raise OutputError(Problem(f"{target}: is not a regular file; refusing to replace "
                                      "it", "out"))
        if not replace_file:
            raise OutputError(Problem(f"{target}: already exists and is not this command's "
                                      "output; refusing to replace it", "out"))
        return
    if not stat.S_ISDIR(mode):
        raise OutputError(Problem(f"{target}: exists and is not a directory; refusing to "
                                  "replace it", "out"))
    if not is_kind(target, kind):
        article = "an" if kind[0] in "aeiou" else "a"
        raise OutputError(Problem(f"{target}: already exists and is not {article} {kind} "
                                  f"directory (no {MARKERS[kind][0]} of one); refusing to "
                                  "replace it", "out"))
    if not force:
        raise OutputError(Problem(f"{target}: already exists; {{}} replaces it", "out",
                                  mentions=("force",)))


def inside(base: Path, *parts: str) -> Path:
    """``base / parts...``, refused (``OutputError``) unless it stays inside ``base``: a name from
    a file must never climb out of its output directory."""
    path = Path(base).joinpath(*parts)
    root = _resolved(Path(base))
    if any(part in ("", ".", "..") or "/" in part or "\0" in part for part in parts) or (
            root != _resolved(path) and root not in _resolved(path).parents):
        raise OutputError(Problem(f"{path}: leaves its output directory {base}", "out"))
    return path


def _resolved(path: Path) -> Path:
    try:
        return path.resolve()
    except OSError:
        return path.absolute()


@contextlib.contextmanager
def replacing(target: Path, *, directory: bool = False) -> Iterator[Path]:
    """Write ``target`` atomically: yields a temporary sibling to write (a fresh empty directory
    if ``directory``); when the block ends without error the temporary replaces ``target`` (an
    old directory is removed only after the new one is in place); when it fails the temporary is
    removed. Check first with ``check_output``."""
    target = Path(target)
    tmp = temporary_name(target)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        sweep(target.parent, target.name)
        remove(tmp)
        if directory:
            tmp.mkdir()
    except OSError as exc:
        raise _write_error(target, exc) from None
    try:
        yield tmp
        _swap(tmp, target)
    except OSError as exc:
        remove(tmp)
        raise _write_error(target, exc) from None
    except BaseException:
        remove(tmp)
        raise


def _swap(tmp: Path, target: Path) -> None:
    if tmp.is_dir() and target.is_dir() and not target.is_symlink():
        old = temporary_name(target, "old")
        remove(old)
        os.replace(target, old)
        os.replace(tmp, target)
        remove(old)
    else:
        os.replace(tmp, target)


def write_text(target: Path, text: str) -> None:
    """``target`` replaced atomically by ``text`` (UTF-8)."""
    with replacing(target) as tmp:
        tmp.write_text(text, encoding="utf-8")


# --- locks ---------------------------------------------------------------------------------------


@contextlib.contextmanager
def lock(directory: Path, purpose: str = "") -> Iterator[None]:
    """Hold ``directory``'s lock for the block, or refuse naming its holder (``OutputError``).

    An advisory ``flock`` on ``directory/.roadmimic.lock``: the kernel releases it when the holder
    dies, so a killed command never leaves a stale lock. The file says who holds it.
    """
    directory = Path(directory)
    try:
        directory.mkdir(parents=True, exist_ok=True)
        fd = os.open(directory / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise _write_error(directory, exc) from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EAGAIN, errno.EACCES):
                raise _write_error(directory, exc) from None
            raise OutputError(Problem(f"{directory}: in use by {_holder(fd)}; wait for it to "
                                      "finish (or stop it)", "out")) from None
        info = {"pid": os.getpid(), "host": socket.gethostname(), "since": time.time(),
                "command": purpose or " ".join(sys.argv)}
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(info).encode(), 0)
        yield
    finally:
        os.close(fd)  # releases the lock


def _holder(fd: int) -> str:
    try:
        info = json.loads(os.pread(fd, 4096, 0) or b"{}")
        since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(float(info["since"])))
        return f"pid {int(info['pid'])} on {info['host']} ({str(info['command'])[:120]}) " \
               f"since {since}"
    except (ValueError, KeyError, TypeError):
        return "another process"


# --- scratch directories and worker processes ---------------------------------------------------


def scratch_dir(prefix: str, *, short: bool = False) -> Path:
    """A fresh private directory for working files (module docstring); the caller removes it
    with ``release_scratch``. ``short``: under the shared base in the system temporary
    directory whatever ``SCRATCH_ENV`` says, for paths with a length limit (a Unix socket's
    107 bytes)."""
    base = _shared_scratch() if short else _scratch_base()
    _make_base(base)
    sweep(base)
    while True:  # a fresh name: one process may hold several (two SUMO envs, say)
        path = temporary_name(base / f"{prefix}-{next(_SCRATCH_NUMBERS)}")
        try:
            path.mkdir()
            return path
        except FileExistsError:
            continue
        except FileNotFoundError:  # another process released the shared base meanwhile
            _make_base(base)


def _make_base(base: Path) -> None:
    """``mkdir -p`` of a base that other processes remove once it is empty
    (``_drop_if_empty_and_shared``): it may exist when ``mkdir`` looks and be gone when the
    ``exist_ok`` check looks again, which ``Path.mkdir`` reports as ``FileExistsError``."""
    while True:
        try:
            base.mkdir(parents=True, exist_ok=True)
            return
        except FileExistsError:
            if base.exists() and not base.is_dir():  # a file in the way: not a race
                raise


def release_scratch(path: Path) -> None:
    """Remove a ``scratch_dir``, and the shared base under the system temporary directory once
    nothing is left in it (``rmdir`` refuses a base another process is using)."""
    shutil.rmtree(path, ignore_errors=True)
    _drop_if_empty_and_shared(Path(path).parent)


def sweep_scratch() -> None:
    """Sweep the scratch base of dead processes' leftovers (``scratch_dir``'s sweep, without
    making a new one), and remove the shared base if that empties it: for a process whose workers
    were killed, so their working files do not wait for the next command."""
    base = _scratch_base()
    sweep(base)
    _drop_if_empty_and_shared(base)


def _scratch_base() -> Path:
    return Path(os.environ.get(SCRATCH_ENV) or _shared_scratch())


def _shared_scratch() -> Path:
    return Path(tempfile.gettempdir()) / f"roadmimic-{os.getuid()}"


def _drop_if_empty_and_shared(base: Path) -> None:
    """Remove the shared base once it is empty; a base the command set (``SCRATCH_ENV``) is its
    own, and ``rmdir`` refuses one another process still uses."""
    if base == _shared_scratch():
        with contextlib.suppress(OSError):
            os.rmdir(base)


_SCRATCH_NUMBERS = itertools.count()


_PR_SET_PDEATHSIG = 1


def die_with_parent(parent: int | None = None) -> None:
    """Ask the kernel to kill this process when its parent dies (Linux ``prctl``
    ``PR_SET_PDEATHSIG``); if the parent is already gone, exit now. ``parent`` is the pid expected
    as parent (default: the current one)."""
    parent = os.getppid() if parent is None else parent
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent:  # the parent died before the request took effect
        os._exit(1)
