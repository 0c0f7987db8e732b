"""Creating files without following links: every file rt-ctrl writes is made here.

A planted symbolic link (``run.csv -> ~/.bashrc``) must never redirect a write, and
a file another program created in the meantime must never be written through.
Two ways, as the file's life asks:

* :func:`create_new` opens a new file with ``O_CREAT | O_EXCL | O_NOFOLLOW``: it
  fails if anything (a file, a link, a dangling link) is at the path. Records and
  their side files are made this way, while the run writes them;
* :func:`atomic_output` writes a private temporary file (``O_EXCL``, mode 0600, in
  the target's directory) and renames it over the target when the writing is done:
  a rename replaces a link, it never writes through one, and a reader never sees
  a half-written output. An existing link at the target is refused all the same.
  Outputs that are made once and may be made again (``--log``, ``--csv``, plots)
  are written this way.

An existing target that is not a regular file (``/dev/null``, a FIFO) is opened
for writing as it is, without ``O_CREAT``: that is not a file rt-ctrl creates.
Every refusal is an :class:`~rt_ctrl.errors.OutputPathError` (exit status 2).
"""

from __future__ import annotations

import contextlib
import datetime
import os
import stat
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

from rt_ctrl.errors import OutputPathError

_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
_CLOEXEC = getattr(os, "O_CLOEXEC", 0)
# the process's umask, read once at import (reading it means setting it: not in threads)
_UMASK = os.umask(0o022)
os.umask(_UMASK)
#: flags of a file made new: nothing may be at the path, not even a dangling link
NEW_FLAGS = os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW | _CLOEXEC


def _refused(
    path: str | Path, what: str, exc: OSError | None, problem: str = ""
) -> OutputPathError:
    why = problem or (exc.strerror if exc is not None and exc.strerror else str(exc))
    return OutputPathError(str(path), what, why)


def refuse_link(path: str | Path, what: str = "output") -> os.stat_result | None:
    """``lstat(path)``, or None if nothing is there; OutputPathError if it is a symbolic link."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise _refused(path, what, exc) from None
    if stat.S_ISLNK(st.st_mode):
        raise _refused(path, what, None, "is a symbolic link: refused (write to a real path)")
    return st


def create_new(path: str | Path, what: str = "output", mode: int = 0o644) -> int:
    """A new file at ``path``, opened for writing (a file descriptor).

    Fails with OutputPathError if anything is at the path already (a file, a link,
    even a dangling one): nothing is followed and nothing is overwritten."""
    try:
        return os.open(path, NEW_FLAGS, mode)
    except FileExistsError:
        link = os.path.islink(path)
        raise _refused(
            path, what, None, "is a symbolic link: refused" if link else "exists already"
        ) from None
    except OSError as exc:
        raise _refused(path, what, exc) from None


def replace_side_file(path: str | Path, what: str = "output", mode: int = 0o644) -> int:
    """A fresh file at ``path`` that belongs to another (``F.writer.log`` beside ``F``).

    A regular file left there by an earlier run is removed first; a link or anything
    other than a regular file is refused. Then :func:`create_new`, so a file planted
    between the two steps makes it fail instead of being written through."""
    st = refuse_link(path, what)
    if st is not None:
        if not stat.S_ISREG(st.st_mode):
            raise _refused(path, what, None, "exists and is not a regular file")
        try:
            os.unlink(path)
        except FileNotFoundError:
            pass
        except OSError as exc:
            raise _refused(path, what, exc) from None
    return create_new(path, what, mode)


def open_new(
    path: str | Path, what: str = "output", binary: bool = True, mode: int = 0o644
) -> IO[Any]:
    """:func:`create_new` as a file object (text: UTF-8)."""
    fd = create_new(path, what, mode)
    if binary:
        return os.fdopen(fd, "wb")
    return os.fdopen(fd, "w", encoding="utf-8", newline="")


def _fdopen(fd: int, binary: bool) -> IO[Any]:
    if binary:
        return os.fdopen(fd, "wb")
    return os.fdopen(fd, "w", encoding="utf-8")


def _existing_special(path: Path, what: str) -> bool:
    """True if ``path`` is there and is not a regular file (a device, a FIFO); a link: refused."""
    st = refuse_link(path, what)
    return st is not None and not stat.S_ISREG(st.st_mode) and not stat.S_ISDIR(st.st_mode)


@contextlib.contextmanager
def atomic_output(
    path: str | Path, what: str = "output", *, binary: bool = False, mode: int = 0o644
) -> Iterator[IO[Any]]:
    """Write ``path`` through a private temporary file renamed over it at the end.

    The temporary (``O_EXCL``, mode 0600, in the same directory) is removed if the
    body raises, so a failed write leaves the old file as it was. ``mode`` is the
    final file's permission bits (before the umask, as ``open`` would apply it)."""
    path = Path(path)
    if _existing_special(path, what):
        try:
            fd = os.open(path, os.O_WRONLY | _NOFOLLOW | _CLOEXEC)
        except OSError as exc:
            raise _refused(path, what, exc) from None
        with _fdopen(fd, binary) as fh:
            yield fh
        return
    directory = path.parent if str(path.parent) else Path(".")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    except OSError as exc:
        raise _refused(path, what, exc) from None
    try:
        with _fdopen(fd, binary) as fh:
            yield fh
        os.chmod(tmp, mode & ~_UMASK)
        refuse_link(path, what)  # planted since the start: still never written through
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_via(path: str | Path, save: Callable[[str], object], what: str = "output") -> None:
    """Let ``save(filename)`` (a library that takes only a file name) write ``path`` safely.

    It writes into a private directory (mode 0700) beside the target, whose file is
    then renamed over ``path`` (a link there is refused, never followed)."""
    path = Path(path)
    refuse_link(path, what)
    directory = path.parent if str(path.parent) else Path(".")
    try:
        private = tempfile.mkdtemp(prefix=f".{path.name}.", dir=directory)
    except OSError as exc:
        raise _refused(path, what, exc) from None
    inner = os.path.join(private, path.name)
    try:
        save(inner)
        refuse_link(path, what)
        os.replace(inner, path)
    finally:
        with contextlib.suppress(OSError):
            os.unlink(inner)
        with contextlib.suppress(OSError):
            os.rmdir(private)


def timestamped_new(
    directory: str | Path, prefix: str, suffix: str, what: str = "output"
) -> tuple[Path, int]:
    """A new file ``DIR/PREFIX-YYYYmmddTHHMMSSZ[-N]SUFFIX`` (UTC), created exclusively.

    Returns its path and an open descriptor. Two starts in the same second get
    ``-1``, ``-2``, ...: the name is taken by the exclusive create itself, not by a
    check before it."""
    d = Path(directory)
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%SZ")
    for n in range(1000):
        p = d / f"{prefix}-{stamp}{'' if n == 0 else f'-{n}'}{suffix}"
        try:
            return p, os.open(p, NEW_FLAGS, 0o644)
        except FileExistsError:
            continue
        except OSError as exc:
            raise _refused(p, what, exc) from None
    raise _refused(d, what, None, "a thousand records started in this second: refused")


def save_figure(fig: Any, path: str | Path, what: str = "--plot", **kw: Any) -> None:
    """``fig.savefig`` (matplotlib) into ``path`` through :func:`atomic_output`, in the
    format its extension names (``.png``, ``.pdf``, ``.svg``, ...)."""
    fmt = Path(path).suffix.lstrip(".").lower() or None
    with atomic_output(path, what, binary=True) as fh:
        fig.savefig(fh, format=fmt, **kw)


def open_append(path: str | Path, what: str = "output") -> IO[str]:
    """A text file to append lines to (a status file others read as it grows): created
    if missing, never through a link (``O_NOFOLLOW``), only if it is a regular file."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | _NOFOLLOW | _CLOEXEC, 0o644)
    except OSError as exc:
        if os.path.islink(path):
            raise _refused(path, what, None, "is a symbolic link: refused") from None
        raise _refused(path, what, exc) from None
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise _refused(path, what, None, "exists and is not a regular file")
    return os.fdopen(fd, "a", encoding="utf-8")
