"""Real-time settings of a control process: SCHED_FIFO, CPU affinity, locked memory, GC.

Each setting is a function that tries it and returns a :class:`RtOutcome`
saying what took effect (or why not, and how to fix it); it never raises for a
refusal by the OS. :class:`RealtimeSession` applies the settings of a
``loop.rt`` section (:class:`~rt_ctrl.config.RtConfig`) around a run, prints
one line per setting, raises :class:`~rt_ctrl.errors.RealtimeError` when
``require`` is set and one was refused, and undoes them on exit (GC back on,
memory unlocked, the previous policy and affinity back), so that writing the
log and the plot afterwards does not run at real-time priority.

Linux only for priority, affinity and memory locking; elsewhere they are
refused with a warning like any other refusal.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import gc
import os
import resource
import sys
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from rt_ctrl.config import RtConfig
from rt_ctrl.config.checks import parse_cpu_list
from rt_ctrl.errors import RealtimeError

MCL_CURRENT = 1  #: mlockall(2): lock the pages mapped now
MCL_FUTURE = 2  #: mlockall(2): lock pages mapped later, at the time they are mapped
M_TRIM_THRESHOLD = -1  #: mallopt(3): never give freed heap back to the OS (it stays locked)
M_MMAP_MAX = -4  #: mallopt(3): 0 = large blocks from the (touched) heap, not fresh mmaps

#: How to raise the limits the kernel checks, for the warnings.
FIX_RTPRIO = (
    "allow real-time priority: a line '<user> - rtprio 98' in /etc/security/limits.conf "
    "(log in again), LimitRTPRIO=98 in the systemd unit (tools/rt-ctrl.service), or "
    "'setcap cap_sys_nice+ep' on the python binary"
)
FIX_MEMLOCK = (
    "allow locking memory: a line '<user> - memlock unlimited' in /etc/security/limits.conf, "
    "LimitMEMLOCK=infinity in the systemd unit, or 'setcap cap_ipc_lock+ep' on the python binary"
)
FIX_AFFINITY = "name CPUs this machine has and this process may use (see nproc, taskset -p $$)"


@dataclass(frozen=True)
class RtOutcome:
    """What one setting did: ``ok`` if it took effect as asked; ``text`` says what took effect."""

    setting: str
    ok: bool
    text: str
    fix: str = ""

    def line(self, who: str = "rt-ctrl") -> str:
        """One line for stderr."""
        if self.ok:
            return f"{who}: rt: {self.setting}: {self.text}"
        return f"{who}: rt: warning: {self.setting}: {self.text}; fix: {self.fix}"


def _libc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    try:
        return ctypes.CDLL(name, use_errno=True)
    except OSError:
        return None


def _limit_text(which: int) -> str:
    soft, hard = resource.getrlimit(which)

    def fmt(v: int) -> str:
        return "unlimited" if v == resource.RLIM_INFINITY else str(v)

    return f"{fmt(soft)} (hard {fmt(hard)})"


# --------------------------------------------------------------------------- settings


def set_fifo_priority(
    priority: int,
    *,
    setscheduler: Callable[[int, int, object], None] | None = None,
) -> RtOutcome:
    """Run this process under SCHED_FIFO at ``priority`` (1..99)."""
    name = "priority"
    if not hasattr(os, "sched_setscheduler"):
        return RtOutcome(name, False, f"SCHED_FIFO {priority} not available here", "use Linux")
    if not 1 <= priority <= 99:
        return RtOutcome(name, False, f"SCHED_FIFO {priority} out of range", "use 1..99")
    call = setscheduler or os.sched_setscheduler
    try:
        call(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        why = os.strerror(exc.errno) if exc.errno else str(exc)
        limit = _limit_text(resource.RLIMIT_RTPRIO)
        return RtOutcome(
            name, False, f"SCHED_FIFO {priority} refused ({why}; RLIMIT_RTPRIO {limit})", FIX_RTPRIO
        )
    return RtOutcome(name, True, f"SCHED_FIFO priority {priority}")


def cpu_list_text(cpus: Iterable[int]) -> str:
    """CPUs in the kernel's list form, runs as ranges: ``0-3,8``."""
    runs: list[list[int]] = []
    for c in sorted(set(cpus)):
        if runs and c == runs[-1][1] + 1:
            runs[-1][1] = c
        else:
            runs.append([c, c])
    return ",".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs)


def set_affinity(
    cpus: frozenset[int],
    *,
    setaffinity: Callable[[int, frozenset[int]], None] | None = None,
) -> RtOutcome:
    """Pin this process to ``cpus``."""
    name = "cpus"
    text = cpu_list_text(cpus)
    if not hasattr(os, "sched_setaffinity"):
        return RtOutcome(name, False, f"CPU affinity {text} not available here", "use Linux")
    call = setaffinity or os.sched_setaffinity
    try:
        call(0, cpus)
    except OSError as exc:
        why = os.strerror(exc.errno) if exc.errno else str(exc)
        return RtOutcome(name, False, f"CPU affinity {text} refused ({why})", FIX_AFFINITY)
    got = text
    if setaffinity is None and hasattr(os, "sched_getaffinity"):
        got = cpu_list_text(os.sched_getaffinity(0))  # the kernel keeps the CPUs it has
    return RtOutcome(
        name, True, f"pinned to CPU {got}" + (f" (asked {text})" if got != text else "")
    )


def _mlockall_libc(flags: int) -> int:
    """mlockall(2) through ctypes: 0, or the errno of the refusal (ENOSYS without a libc)."""
    libc = _libc()
    if libc is None or not hasattr(libc, "mlockall"):
        return errno.ENOSYS
    return 0 if libc.mlockall(flags) == 0 else ctypes.get_errno()


def _locked_kib() -> int | None:
    """VmLck of this process [KiB] from /proc/self/status, None where there is none."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmLck:"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return None


def lock_memory(*, mlockall: Callable[[int], int] = _mlockall_libc) -> RtOutcome:
    """mlockall(MCL_CURRENT | MCL_FUTURE): no page of this process is paged out, and pages
    mapped later are faulted in when they are mapped, not on first touch in a tick.

    ``mlockall`` returns 0 or an errno (injectable for tests).
    """
    name = "lock_memory"
    err = mlockall(MCL_CURRENT | MCL_FUTURE)
    if err:
        limit = _limit_text(resource.RLIMIT_MEMLOCK)
        return RtOutcome(
            name,
            False,
            f"mlockall refused ({os.strerror(err)}; RLIMIT_MEMLOCK {limit} bytes)",
            FIX_MEMLOCK,
        )
    kib = _locked_kib()
    size = f", {kib / 1024:.0f} MiB locked" if kib is not None else ""
    return RtOutcome(name, True, f"mlockall(MCL_CURRENT|MCL_FUTURE){size}")


def unlock_memory() -> None:
    libc = _libc()
    if libc is not None and hasattr(libc, "munlockall"):
        libc.munlockall()


def prefault_heap(mib: int) -> RtOutcome:
    """Grow the C heap by ``mib`` MiB, touch every page, and keep it (no trim, no mmap).

    The recipe of the Linux real-time wiki ("memory for real-time applications"):
    with memory locked and glibc told never to trim the heap nor to serve large
    blocks by mmap, later allocations come from pages that are already resident.
    Python's small-object arenas are separate mmaps; MCL_FUTURE faults those in
    when they are mapped.
    """
    name = "prefault"
    libc = _libc()
    if libc is None or not hasattr(libc, "mallopt"):
        return RtOutcome(name, False, "mallopt not available (not glibc)", "use glibc Linux")
    libc.mallopt(M_TRIM_THRESHOLD, -1)
    libc.mallopt(M_MMAP_MAX, 0)
    n = mib << 20
    if n:
        try:
            buf = bytearray(n)  # zero-filled: every page written once
        except MemoryError:
            return RtOutcome(
                name, False, f"{mib} MiB of heap could not be allocated",
                "set loop.rt.prefault_mib below the free memory (16 is plenty for a run)",
            )  # fmt: skip
        for i in range(0, n, 4096):
            buf[i] = 1
        del buf
    return RtOutcome(name, True, f"{mib} MiB of heap touched and kept (no trim, no mmap)")


def freeze_gc() -> RtOutcome:
    """gc.freeze() then gc.disable(): no collector pause in the run; undone by :func:`thaw_gc`.

    Frozen objects move to a permanent generation the collector never scans;
    with automatic collection off, a tick never pays for a generation-2 sweep.
    Cyclic garbage made during the run waits until :func:`thaw_gc`.
    """
    gc.collect()
    gc.freeze()
    gc.disable()
    return RtOutcome("freeze_gc", True, f"gc frozen ({gc.get_freeze_count()} objects) and off")


def thaw_gc() -> None:
    gc.unfreeze()
    gc.enable()


# --------------------------------------------------------------------------- session


class RealtimeSession:
    """Apply ``loop.rt`` settings on enter, undo them on exit; ``outcomes`` says what took effect.

    ``report`` gets one line per setting asked for (default: stderr). With
    ``cfg.require`` a refused setting undoes the others and raises
    :class:`~rt_ctrl.errors.RealtimeError` naming every refusal and its fix.
    """

    def __init__(
        self, cfg: RtConfig, report: Callable[[str], None] | None = None, who: str = "rt-ctrl"
    ) -> None:
        self.cfg = cfg
        self.who = who
        self._report = report or (lambda line: print(line, file=sys.stderr, flush=True))
        self.outcomes: list[RtOutcome] = []
        self._old_policy: tuple[int, int] | None = None
        self._old_affinity: set[int] | None = None
        self._locked = False
        self._frozen = False

    @property
    def active(self) -> bool:
        """Whether any setting is asked for."""
        c = self.cfg
        return bool(c.priority or c.cpus or c.lock_memory or c.freeze_gc)

    def __enter__(self) -> RealtimeSession:
        c = self.cfg
        if c.cpus:
            if hasattr(os, "sched_getaffinity"):
                self._old_affinity = os.sched_getaffinity(0)
            self._add(set_affinity(parse_cpu_list(c.cpus)))
        if c.lock_memory:
            self._locked = self._add(lock_memory())
            if c.prefault_mib:
                self._add(prefault_heap(c.prefault_mib))
        if c.priority:
            if hasattr(os, "sched_getscheduler"):
                self._old_policy = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
            self._add(set_fifo_priority(c.priority))
        if c.freeze_gc:
            self._frozen = self._add(freeze_gc())
        refused = [o for o in self.outcomes if not o.ok]
        if refused and c.require:
            self.restore()
            raise RealtimeError("; ".join(f"{o.setting}: {o.text}; fix: {o.fix}" for o in refused))
        return self

    def _add(self, outcome: RtOutcome) -> bool:
        self.outcomes.append(outcome)
        self._report(outcome.line(self.who))
        return outcome.ok

    def restore(self) -> None:
        """Undo what took effect (safe to call twice)."""
        if self._frozen:
            thaw_gc()
            self._frozen = False
        if self._old_policy is not None:
            policy, prio = self._old_policy
            self._old_policy = None
            # going back down needs no privilege; if it fails there is nothing left to do
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, policy, os.sched_param(prio))
        if self._locked:
            unlock_memory()
            self._locked = False
        if self._old_affinity is not None:
            old, self._old_affinity = self._old_affinity, None
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, old)

    def __exit__(self, *exc: object) -> None:
        self.restore()

    def summary(self) -> dict[str, object]:
        """The outcomes as JSON-ready data: setting -> {ok, text}."""
        return {o.setting: {"ok": o.ok, "text": o.text} for o in self.outcomes}
