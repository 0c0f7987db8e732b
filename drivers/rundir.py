"""The per-user runtime directory where ``sim-plant serve`` puts its links and its bus.

``$XDG_RUNTIME_DIR/rt-ctrl`` where the session has one (systemd's /run/user/UID:
tmpfs, the user's own, removed at logout), else ``$XDG_CACHE_HOME/rt-ctrl/run``
(``~/.cache``). Before anything is put there, the directory is checked: not a
symlink, a directory, owned by this user, mode 0700 (a wider mode on a directory
of ours is narrowed). So no other local user can create it first, swap a link in
it, or plant one that makes the rig delete a file of ours.

A configuration names the rig's devices by their names in this directory
(``can``, ``encoder``, ``bus``), resolved here by :func:`resolve` (the ``rtslcan``
and ``rtbus`` interfaces and the encoder client do), so one configs/hil.yaml
serves every user.

``serve.lock`` (held with ``flock`` while a rig serves) makes a second ``sim-plant
serve`` on the same directory refuse instead of swapping the links under the first.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import stat
import termios
from collections.abc import Mapping
from pathlib import Path

from rt_ctrl.errors import DriverInitError

LOCK_NAME = "serve.lock"


def default_dir(env: Mapping[str, str] | None = None) -> Path:
    """The per-user runtime directory (not created): see the module docstring."""
    env = os.environ if env is None else env
    run = env.get("XDG_RUNTIME_DIR", "")
    if run and os.path.isabs(run) and os.path.isdir(run):
        return Path(run) / "rt-ctrl"
    cache = env.get("XDG_CACHE_HOME", "")
    base = Path(cache) if cache and os.path.isabs(cache) else Path.home() / ".cache"
    return base / "rt-ctrl" / "run"


def private_dir(path: str | Path) -> Path:
    """``path`` as a private directory of this user, created (mode 0700) if missing.

    Raises DriverInitError naming the path when it is a symlink, not a directory, or
    another user's."""
    p = Path(path)
    try:
        p.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        with contextlib.suppress(FileExistsError):
            p.mkdir(mode=0o700)
        fd = os.open(p, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW)
    except OSError as exc:
        if exc.errno in (errno.ELOOP, errno.ENOTDIR):
            what = "a symlink" if p.is_symlink() else "not a directory"
            raise DriverInitError(
                f"link directory {p}: expected a directory of your own, found {what}"
            ) from None
        raise DriverInitError(f"link directory {p}: {exc.strerror}") from None
    try:
        st = os.fstat(fd)
        if st.st_uid != os.geteuid():
            raise DriverInitError(
                f"link directory {p}: expected a directory owned by uid {os.geteuid()}, "
                f"found uid {st.st_uid} (another user made it: remove it or use --link-dir)"
            )
        if stat.S_IMODE(st.st_mode) & 0o077:
            os.fchmod(fd, 0o700)  # ours: no one else may enter it
    finally:
        os.close(fd)
    return p


#: the rig's devices in its directory (sim_plant/serve.py links them under these names)
RIG_NAMES = ("can", "encoder", "bus")


def resolve(name: str, directory: str | Path | None = None) -> str:
    """One of the rig's device names (:data:`RIG_NAMES`) as its path in the runtime
    directory; anything else (``/dev/ttyUSB0``, ``loop://``, ``COM3``) unchanged."""
    if name not in RIG_NAMES:
        return name
    return str((Path(directory) if directory is not None else default_dir()) / name)


def exclusive(fd: int, on: bool = True) -> bool:
    """TIOCEXCL (or TIOCNXCL) on the terminal ``fd``: while set, open() of the device
    fails with EBUSY for every program without CAP_SYS_ADMIN (root is not kept out).
    False where ``fd`` is not a terminal that allows it."""
    try:
        fcntl.ioctl(fd, termios.TIOCEXCL if on else termios.TIOCNXCL)
    except OSError:
        return False
    return True


class DirLock:
    """``serve.lock`` in ``directory``, held with flock until :meth:`release`.

    Raises DriverInitError (one line, the other rig's pid) when another process
    holds it."""

    def __init__(self, directory: Path) -> None:
        path = directory / LOCK_NAME
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600)
        except OSError as exc:
            raise DriverInitError(
                f"link directory {directory}: {LOCK_NAME}: {exc.strerror}"
            ) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            other = os.read(fd, 32).decode("ascii", "replace").strip() or "?"
            os.close(fd)
            raise DriverInitError(
                f"another sim-plant serve (pid {other}) serves {directory}: stop it first, "
                "or give this one its own --link-dir"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd: int | None = fd
        self.path = path

    def release(self) -> None:
        """Unlock and remove the lock file; safe twice."""
        if self._fd is None:
            return
        with contextlib.suppress(OSError):
            os.unlink(self.path)
        os.close(self._fd)
        self._fd = None


def link(directory: Path, name: str, target: str) -> Path:
    """Symlink ``directory/name`` to ``target``, replacing a stale link of ours."""
    p = directory / name
    with contextlib.suppress(FileNotFoundError):
        if not p.is_symlink() and p.exists():
            raise DriverInitError(f"link directory {directory}: {name} exists and is not a link")
        p.unlink()
    p.symlink_to(target)
    return p


def unlink_if(path: Path, target: str) -> None:
    """Remove the link ``path`` if it still points at ``target`` (never anything else)."""
    with contextlib.suppress(OSError):
        if path.is_symlink() and os.readlink(path) == target:
            path.unlink()
