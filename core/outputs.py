"""What a command writes, in one place: atomic replacement, temporaries and their owners, locks,
scratch directories, and worker processes that die with their parent.

- ``replacing(target)`` is the one way a file or directory is written: the content goes to a
  temporary sibling ``.NAME.tmp-PID`` and is renamed over ``target`` only once complete, so an
  interrupted command (even ``kill -9``) never leaves half an output; a failed one removes its
  temporary.
- ``check_output`` refuses to replace what the command did not make: an existing directory is
  replaced only with ``force`` and only when it is of the same kind (a dataset, a policy, a board:
  recognised by its own marker file, registered by the module that writes the kind with
  ``register_kind``), never a non-regular file, never an input of the same command.
- The final swap holds the target to what ``check_output`` saw: a target that was absent is
  written only while it is still absent (``renameat2(RENAME_NOREPLACE)``), one that was approved
  for replacement is exchanged atomically (``RENAME_EXCHANGE``) and the old one removed only if
  it is still the very directory (or file) that was checked, of the same kind; anything else
  that appeared meanwhile is put back and the command refused. No user's file made while a
  command runs is ever deleted.
- Nothing here follows a symbolic link out of a directory: markers and locks are opened with
  ``O_NOFOLLOW``, sweeps and removals work relative to a directory descriptor opened without
  following links, and a linked lock, scratch base or swept directory is refused.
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
from typing import Any

from roadmimic.core.userinput import MAX_JSON_BYTES, InputError, Problem, parse_json

TEMPORARY = re.compile(r"^\.(?P<name>.+)\.(?:tmp|old)-(?P<pid>\d+)(?:\.\w+)?$")
LOCK_FILE = ".roadmimic.lock"
SCRATCH_ENV = "ROADMIMIC_SCRATCH"
# kind -> (marker file, keys its JSON object must have, or key -> value it must hold); filled by
# the module that writes each kind (``register_kind``), so this layer names none of its users
MARKERS: dict[str, tuple[str, dict[str, object]]] = {}

_DIR_FLAGS = os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC
_NOFOLLOW = os.O_NOFOLLOW


class OutputError(InputError):
    """An output that cannot or must not be written; names the parameter (``out``)."""


def register_kind(kind: str, marker: str, wanted: dict[str, object]) -> None:
    """Declare the directory ``kind`` a module writes: recognised by the JSON object in its
    ``marker`` file holding every key of ``wanted`` (with that value unless it is ``None``).
    Registering a kind again is a no-op if it is the same declaration, an error otherwise."""
    if not marker or "/" in marker or marker in (".", ".."):
        raise ValueError(f"marker of kind {kind!r} must be a plain file name, got {marker!r}")
    spec = (marker, dict(wanted))
    if MARKERS.setdefault(kind, spec) != spec:
        raise ValueError(f"output kind {kind!r} is already registered with {MARKERS[kind]}")


def _marker(kind: str) -> tuple[str, dict[str, object]]:
    try:
        return MARKERS[kind]
    except KeyError:
        raise ValueError(f"unknown output kind {kind!r} (registered: "
                         f"{', '.join(sorted(MARKERS)) or 'none'}); the module writing it "
                         "calls register_kind") from None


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


def _linked(path: Path) -> OutputError:
    return OutputError(Problem(f"{path}: is a symbolic link; refusing to follow it", "out"))


def _open_dir(directory: Path, *, follow: bool) -> int | None:
    """A descriptor of ``directory`` (``None`` if it is gone or unreadable); a symbolic link is
    refused (``OutputError``) unless ``follow``."""
    try:
        return os.open(directory, _DIR_FLAGS | (0 if follow else _NOFOLLOW))
    except OSError as exc:
        if not follow and exc.errno in (errno.ELOOP, errno.ENOTDIR) and os.path.islink(directory):
            raise _linked(directory) from None
        return None


def sweep(directory: Path, name: str | None = None, *, follow: bool = False) -> list[Path]:
    """Remove the temporaries in ``directory`` (of ``name`` only, if given) whose owner process is
    gone; returns what was removed. A ``directory`` that is a symbolic link is refused
    (``OutputError``) unless ``follow`` (a place the user named, such as an output's parent):
    a link planted in an output directory must not make a sweep delete files elsewhere."""
    directory = Path(directory)
    removed: list[Path] = []
    fd = _open_dir(directory, follow=follow)
    if fd is None:
        return removed
    try:
        with os.scandir(fd) as entries:
            names = [entry.name for entry in entries]
        for entry in names:
            m = TEMPORARY.match(entry)
            if not m or (name is not None and m["name"] != name) or owner_alive(int(m["pid"])):
                continue
            _remove_at(fd, entry)
            removed.append(directory / entry)
    except OSError:
        pass
    finally:
        os.close(fd)
    return removed


def _remove_at(dir_fd: int, name: str) -> None:
    """Remove entry ``name`` of the directory ``dir_fd``: a tree without following any link in
    it, a link itself, never what it points to."""
    try:
        mode = os.lstat(name, dir_fd=dir_fd).st_mode
    except OSError:
        return
    if stat.S_ISDIR(mode):
        shutil.rmtree(name, ignore_errors=True, dir_fd=dir_fd)
    else:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(name, dir_fd=dir_fd)


def remove(path: Path, *, follow_parent: bool = True) -> None:
    """Remove a file or a directory tree (nothing if it is gone); a symbolic link is removed
    itself, and nothing inside a tree is followed. ``follow_parent=False``: nothing either when
    ``path``'s parent is a symbolic link."""
    path = Path(path)
    try:
        fd = _open_dir(path.parent, follow=follow_parent)
    except OutputError:
        return
    if fd is None:
        return
    try:
        _remove_at(fd, path.name)
    finally:
        os.close(fd)


def _write_error(target: Path, exc: OSError) -> OutputError:
    return OutputError(Problem(f"{target}: cannot write there: {exc.strerror or exc}", "out"))


def read_marker(directory: Path, name: str) -> Any:
    """The JSON value of file ``name`` in ``directory``, or ``None`` when either is a symbolic
    link, not a regular file or directory, too large, or not strict JSON."""
    try:
        dfd = _open_dir(Path(directory), follow=False)
    except OutputError:
        return None
    if dfd is None:
        return None
    try:
        fd = os.open(name, os.O_RDONLY | _NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC, dir_fd=dfd)
    except OSError:
        return None
    finally:
        os.close(dfd)
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode) or info.st_size > MAX_JSON_BYTES:
            return None
        with os.fdopen(fd, "rb", closefd=False) as fh:
            raw = fh.read(MAX_JSON_BYTES + 1)
        return parse_json(raw.decode("utf-8"), str(Path(directory) / name))
    except (OSError, InputError, UnicodeDecodeError):
        return None
    finally:
        os.close(fd)


def is_kind(path: Path, kind: str) -> bool:
    """Is ``path`` a directory of ``kind`` (its marker file, ``register_kind``)? Neither the
    directory nor its marker may be a symbolic link."""
    marker, wanted = _marker(kind)
    data = read_marker(Path(path), marker)
    return isinstance(data, dict) and all(
        key in data and (value is None or data[key] == value) for key, value in wanted.items())


# What check_output approved for each target (by absolute path), which the swap of
# ``replacing`` holds the target to: ``_ABSENT``, or (identity, kind) of the one thing it may
# replace.
_ABSENT = "absent"
_APPROVED: dict[str, object] = {}


def _key(target: Path) -> str:
    return os.path.abspath(os.fspath(target))


def _identity(path: Path) -> tuple[int, int, int, int] | None:
    """(device, inode, file type, change time) of ``path`` itself, not of a link's target;
    ``None`` if absent. The change time tells a file made anew under a reused inode number (and
    any change at all); a rename changes it too, so after one only the first three compare."""
    try:
        info = os.lstat(path)
    except FileNotFoundError:
        return None
    return info.st_dev, info.st_ino, stat.S_IFMT(info.st_mode), info.st_ctime_ns


def check_output(target: Path, *, kind: str | None = None, force: bool = False,
                 inputs: Iterable[Path] = (), replace_file: bool = False) -> None:
    """Refuse an output that would replace what the command did not make (module docstring).

    ``kind`` is the directory kind the command writes (``None``: a file). An existing file is
    replaced only when ``replace_file`` says it is one of the command's own (the caller checked
    its content), and only if it is a regular file. What is approved is remembered: the swap of
    ``replacing`` replaces only that very file or directory, or writes only while the target is
    still absent.
    """
    target = Path(target)
    _APPROVED.pop(_key(target), None)
    if kind is not None:
        _marker(kind)
    for given in inputs:
        a, b = _resolved(target), _resolved(Path(given))
        if a == b or a in b.parents or b in a.parents:
            raise OutputError(Problem(f"{target}: is (or holds, or is inside) {given}, an input "
                                      "of this command", "out"))
    identity = _identity(target)
    if identity is None:
        _APPROVED[_key(target)] = _ABSENT
        return
    mode = identity[2]
    if kind is None:
        if stat.S_ISDIR(mode):
            raise OutputError(Problem(f"{target}: is a directory; expected a file name", "out"))
        if not stat.S_ISREG(mode):
            raise OutputError(Problem(f"{target}: is not a regular file; refusing to replace "
                                      "it", "out"))
        if not replace_file:
            raise OutputError(Problem(f"{target}: already exists and is not this command's "
                                      "output; refusing to replace it", "out"))
        _APPROVED[_key(target)] = (identity, None)
        return
    if not stat.S_ISDIR(mode):
        raise OutputError(Problem(f"{target}: exists and is not a directory; refusing to "
                                  "replace it", "out"))
    if not is_kind(target, kind):
        article = "an" if kind[0] in "aeiou" else "a"
        raise OutputError(Problem(f"{target}: already exists and is not {article} {kind} "
                                  f"directory (no {_marker(kind)[0]} of one); refusing to "
                                  "replace it", "out"))
    if not force:
        raise OutputError(Problem(f"{target}: already exists; {{}} replaces it", "out",
                                  mentions=("force",)))
    _APPROVED[_key(target)] = (identity, kind)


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
    if ``directory``, else a fresh empty file); when the block ends without error the temporary
    replaces ``target`` (``_swap``: only what ``check_output`` approved, or nothing); when it
    fails the temporary is removed. Check first with ``check_output``; unchecked, only an absent
    target, a regular file or a symbolic link (the link itself) is replaced."""
    target = Path(target)
    tmp = temporary_name(target)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        sweep(target.parent, target.name, follow=True)
        remove(tmp)
        if directory:
            tmp.mkdir()
        else:  # made here, so a link planted under the temporary's name is never written through
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW
                             | os.O_CLOEXEC, 0o644))
    except OSError as exc:
        raise _write_error(target, exc) from None
    try:
        yield tmp
        _swap(tmp, target, _APPROVED.pop(_key(target), None))
    except OSError as exc:
        remove(tmp)
        raise _write_error(target, exc) from None
    except BaseException:
        remove(tmp)
        raise


def _swap(tmp: Path, target: Path, approved: object) -> None:
    """Put the finished ``tmp`` at ``target``, replacing only what ``approved`` says
    (``check_output``): ``_ABSENT``, nothing at all; (identity, kind), that very file or
    directory, still of that kind; ``None`` (unchecked), a regular file or a link."""
    if approved is None:
        now = _identity(target)
        if now is None:
            approved = _ABSENT
        elif stat.S_ISREG(now[2]) or stat.S_ISLNK(now[2]):
            approved = (now, None)
        else:
            raise OutputError(Problem(f"{target}: is not a regular file and not this command's "
                                      "output; refusing to replace it", "out"))
    if approved == _ABSENT:
        _place(tmp, target)
        return
    expected, kind = approved  # type: ignore[misc]
    if _identity(target) != expected:
        raise _appeared(target, changed=True)
    mine = _identity(tmp)
    if not _renameat2(tmp, target, _RENAME_EXCHANGE):
        _exchange_by_renames(tmp, target, expected, kind)
        return
    # ``tmp`` now holds what was at ``target``
    if _same(_identity(tmp), expected) and (kind is None or is_kind(tmp, kind)):
        remove(tmp)
        return
    with contextlib.suppress(OSError):  # not what was checked: put it back
        _renameat2(tmp, target, _RENAME_EXCHANGE)
    if _same(_identity(tmp), mine):
        remove(tmp)
    raise _appeared(target, changed=True)


def _same(a: tuple[int, ...] | None, b: tuple[int, ...] | None) -> bool:
    """The same file or directory, across a rename (which changes its change time)."""
    return a is not None and b is not None and a[:3] == b[:3]


def _appeared(target: Path, changed: bool = False) -> OutputError:
    what = "changed" if changed else "appeared"
    return OutputError(Problem(f"{target}: {what} while this command ran and is not its "
                               "output; refusing to replace it (nothing written)", "out"))


def _place(tmp: Path, target: Path) -> None:
    """Rename ``tmp`` to ``target`` only while nothing is at ``target``."""
    try:
        if _renameat2(tmp, target, _RENAME_NOREPLACE):
            return
    except FileExistsError:
        raise _appeared(target) from None
    # without renameat2: a file by a hard link (fails if anything is there), a directory by a
    # plain rename, which fails over anything but an empty directory
    if os.path.lexists(target):
        raise _appeared(target)
    if not tmp.is_dir() or tmp.is_symlink():
        try:
            os.link(tmp, target, follow_symlinks=False)
        except FileExistsError:
            raise _appeared(target) from None
        except OSError:  # a file system without hard links
            if os.path.lexists(target):
                raise _appeared(target) from None
            os.rename(tmp, target)
            return
        os.unlink(tmp)
        return
    try:
        os.rename(tmp, target)
    except OSError as exc:
        if exc.errno in (errno.EEXIST, errno.ENOTEMPTY, errno.ENOTDIR, errno.EISDIR):
            raise _appeared(target) from None
        raise


def _exchange_by_renames(tmp: Path, target: Path, expected: tuple[int, ...],
                         kind: str | None) -> None:
    """``_swap``'s exchange without ``renameat2``: the old target is moved aside, checked, and
    put back if it is not what was approved; the new one is then placed as on an absent
    target."""
    old = temporary_name(target, "old")
    remove(old)
    try:
        os.rename(target, old)
    except FileNotFoundError:
        raise _appeared(target, changed=True) from None
    if not _same(_identity(old), expected) or (kind is not None and not is_kind(old, kind)):
        with contextlib.suppress(OSError, OutputError):
            _place(old, target)
        raise _appeared(target, changed=True)
    try:
        _place(tmp, target)
    except OutputError:
        with contextlib.suppress(OSError, OutputError):  # something new took the name: ours back
            _place(old, target)
        raise
    remove(old)


_AT_FDCWD = -100
_RENAME_NOREPLACE = 1
_RENAME_EXCHANGE = 2
_LIBC: list[Any] = []


def _renameat2(source: Path, target: Path, flags: int) -> bool:
    """``renameat2(2)`` with ``flags``; ``False`` where this system or file system has no such
    call (the caller then does without), ``OSError`` when it refuses."""
    if not _LIBC:
        try:
            fn = ctypes.CDLL(None, use_errno=True).renameat2
            fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p,
                           ctypes.c_uint]
            fn.restype = ctypes.c_int
        except (AttributeError, OSError):
            fn = None
        _LIBC.append(fn)
    fn = _LIBC[0]
    if fn is None:
        return False
    if fn(_AT_FDCWD, os.fsencode(source), _AT_FDCWD, os.fsencode(target), flags) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(target))


def write_text(target: Path, text: str) -> None:
    """``target`` replaced atomically by ``text`` (UTF-8)."""
    with replacing(target) as tmp:
        tmp.write_text(text, encoding="utf-8")


def copy_regular(source: Path, target: Path) -> None:
    """Copy file ``source`` to the new file ``target``: ``source`` must be a regular file and not
    a symbolic link (``OutputError`` naming it), so a planted link never copies what it points
    to into an output."""
    try:
        fd = os.open(source, os.O_RDONLY | _NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise _linked(Path(source)) from None
        raise OutputError(Problem(f"{source}: cannot read: {exc.strerror}", "out")) from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise OutputError(Problem(f"{source}: is not a regular file; refusing to copy it",
                                      "out"))
        with os.fdopen(fd, "rb", closefd=False) as src, open(target, "xb") as dst:
            shutil.copyfileobj(src, dst)
    finally:
        os.close(fd)


# --- locks ---------------------------------------------------------------------------------------


@contextlib.contextmanager
def lock(directory: Path, purpose: str = "") -> Iterator[None]:
    """Hold ``directory``'s lock for the block, or refuse naming its holder (``OutputError``).

    An advisory ``flock`` on ``directory/.roadmimic.lock``: the kernel releases it when the holder
    dies, so a killed command never leaves a stale lock. The file says who holds it. Neither the
    directory nor the lock file may be a symbolic link, and the lock must be a regular file with
    no other name (a hard link): it is overwritten.
    """
    directory = Path(directory)
    name = directory / LOCK_FILE
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _write_error(directory, exc) from None
    dfd = _open_dir(directory, follow=False)
    if dfd is None:
        raise OutputError(Problem(f"{directory}: cannot write there", "out"))
    try:
        fd = os.open(LOCK_FILE, os.O_RDWR | os.O_CREAT | _NOFOLLOW | os.O_NONBLOCK
                     | os.O_CLOEXEC, 0o644, dir_fd=dfd)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise _linked(name) from None
        raise _write_error(name, exc) from None
    finally:
        os.close(dfd)
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise OutputError(Problem(f"{name}: is not a regular file; refusing to use it as "
                                      "the lock", "out"))
        if st.st_nlink != 1:
            raise OutputError(Problem(f"{name}: has {st.st_nlink} names (hard links); "
                                      "refusing to overwrite it", "out"))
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
    107 bytes). A base that is a symbolic link (or, the shared one, not this user's) is
    refused."""
    base = _shared_scratch() if short else _scratch_base()
    for _ in range(1000):  # the shared base may be released by another process meanwhile
        _make_base(base)
        fd = _open_dir(base, follow=False)
        if fd is None:
            continue
        try:
            if base == _shared_scratch() and os.fstat(fd).st_uid != os.getuid():
                raise OutputError(Problem(f"{base}: belongs to another user; refusing to use "
                                          "it as scratch space", "out"))
            sweep(base)
            while True:  # a fresh name: one process may hold several (two SUMO envs, say)
                path = temporary_name(base / f"{prefix}-{next(_SCRATCH_NUMBERS)}")
                try:
                    path.mkdir(0o700)
                except FileExistsError:
                    continue
                made = os.lstat(path.name, dir_fd=fd)
                if (made.st_dev, made.st_ino) != _identity(path)[:2]:  # type: ignore[index]
                    raise _linked(base)  # the base became a link after it was checked
                return path
        except FileNotFoundError:  # released meanwhile
            continue
        finally:
            os.close(fd)
    raise OutputError(Problem(f"{base}: cannot make a scratch directory there", "out"))


def _make_base(base: Path) -> None:
    """``mkdir -p`` of a base that other processes remove once it is empty
    (``_drop_if_empty_and_shared``): it may exist when ``mkdir`` looks and be gone when the
    ``exist_ok`` check looks again, which ``Path.mkdir`` reports as ``FileExistsError``."""
    while True:
        if os.path.islink(base):
            raise _linked(base)
        try:
            base.mkdir(parents=True, exist_ok=True)
            return
        except FileExistsError:
            if base.exists() and not base.is_dir():  # a file in the way: not a race
                raise


def release_scratch(path: Path) -> None:
    """Remove a ``scratch_dir``, and the shared base under the system temporary directory once
    nothing is left in it (``rmdir`` refuses a base another process is using). Nothing is
    removed through a base that has become a symbolic link."""
    remove(Path(path), follow_parent=False)
    _drop_if_empty_and_shared(Path(path).parent)


def sweep_scratch() -> None:
    """Sweep the scratch base of dead processes' leftovers (``scratch_dir``'s sweep, without
    making a new one), and remove the shared base if that empties it: for a process whose workers
    were killed, so their working files do not wait for the next command. A base that is a
    symbolic link is left alone."""
    base = _scratch_base()
    with contextlib.suppress(OutputError):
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
