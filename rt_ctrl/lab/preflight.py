"""Can this PC hold a wall-clock loop? Measured at the start of a run and by ``doctor``.

A tick of the cross-process loop wakes at its deadline, sends SYNC and waits at most
``loop.read_timeout_s`` for the drive's answer, all within one period. So a wake-up
may be late by at most ``period - read_timeout`` (the tick's *slack*) before its read
runs into the next period; a wake-up a whole period late skips a tick. :func:`measure_fit`
paces the loop's own :class:`~rt_ctrl.runtime.loop.RealtimeClock` (the configured rate,
spin and, as the process runs it, scheduling) with no device and compares its p99
lateness with that slack: a PC whose scheduler keeps the loop waiting longer than that
one tick in a hundred (a normal-priority process beside CPU hogs on a desktop kernel:
ms) will lose samples, and the run would end in exit 4 or a fault after it has moved
the arm. ``loop.preflight_s`` makes the run refuse at its start instead, in one line
that says what was measured and which setting fixes it (:func:`check_start`);
``rt-ctrl doctor`` measures the same, also at SCHED_FIFO where it may, and recommends.

Over the rig's SLCAN pty a tick also needs two pty hops, which the kernel delivers
from a worker thread at normal priority (:func:`pty_hop_us`): the preflight measures
them too and names the shared bus (configs/bus.yaml) as the fix. Against the virtual
rig the first fix named is the desk profile (configs/desk.yaml): its paced loop runs
simulated time against an arm stepped by SYNC, so lateness delays it and loses nothing.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from rt_ctrl.config import Config
from rt_ctrl.config.checks import RIG_INTERFACES
from rt_ctrl.drivers.rundir import resolve
from rt_ctrl.errors import HostError
from rt_ctrl.lab.host import Check, _fail, _pass, _warn
from rt_ctrl.lab.latency import LatencyResult, measure

#: the priority the fixes name (README, docs/lab.md), and the rig's just below it
FIFO_PRIORITY, RIG_PRIORITY = 80, 70
#: rates a fix may name, fastest first [Hz]
RATES_HZ = (1000.0, 500.0, 250.0, 200.0, 100.0, 50.0)

Measure = Callable[[float, float, float], LatencyResult]


@dataclass(frozen=True)
class Fit:
    """One measurement against a configuration's slack; times in microseconds."""

    rate_hz: float
    slack_us: float  #: how late a tick may wake and still read within its period
    p99_us: float
    max_us: float
    missed: int  #: periods skipped during the measurement
    duration_s: float
    scheduling: str  #: "normal scheduling", "SCHED_FIFO 80"

    @property
    def ok(self) -> bool:
        return self.missed == 0 and self.p99_us <= self.slack_us

    def figures(self) -> str:
        missed = f", {self.missed} period(s) skipped" if self.missed else ""
        return (
            f"at {self.scheduling} the loop woke up to {_ms(self.p99_us)} late (p99 of "
            f"{self.duration_s:g} s; worst {_ms(self.max_us)}{missed}), where a "
            f"{self.rate_hz:g} Hz tick may be {_ms(self.slack_us)} late"
        )


def _ms(us: float) -> str:
    return f"{us / 1e3:.1f} ms" if us >= 1e3 else f"{us:.0f} us"


def slack_us(cfg: Config) -> float:
    """How late a tick of ``cfg`` may start: one period less the read timeout [us]."""
    lp = cfg.loop
    return max(0.0, 1e6 / lp.rate_hz - lp.read_timeout_s * 1e6)


def scheduling() -> str:
    """This process's scheduling, as the fixes name it."""
    with contextlib.suppress(AttributeError, OSError):
        if os.sched_getscheduler(0) == os.SCHED_FIFO:
            return f"SCHED_FIFO {os.sched_getparam(0).sched_priority}"
    return "normal scheduling"


def measure_fit(cfg: Config, duration_s: float, meter: Measure | None = None) -> Fit:
    """Pace the loop's clock for ``duration_s`` [s] as this process is scheduled now."""
    lp = cfg.loop
    res = (meter or measure)(lp.rate_hz, duration_s, lp.spin_s)
    lat = res.lateness
    return Fit(
        lp.rate_hz, slack_us(cfg), lat.percentile(99.0), res.max_late_us, res.missed_ticks,
        duration_s, scheduling(),
    )  # fmt: skip


def slower_rate(cfg: Config, fit: Fit) -> float | None:
    """The fastest rate of :data:`RATES_HZ` below the configured one whose slack (the
    read timeout scaled with the period) covers twice the measured p99; None if none."""
    share = cfg.loop.read_timeout_s * cfg.loop.rate_hz  # the read timeout's share of a period
    for rate in RATES_HZ:
        if rate < cfg.loop.rate_hz and (1.0 - share) * 1e6 / rate >= 2.0 * fit.p99_us:
            return rate
    return None


def fixes(cfg: Config, fit: Fit) -> str:
    """Which settings would let this PC hold the loop, by what was measured; against the
    virtual rig first the desk profile, which needs no wall-clock slack at all."""
    out = []
    if cfg.driver.kind == "cia402" and cfg.driver.can.interface in RIG_INTERFACES:
        out.append(
            "the desk profile, --config desk (with sim-plant serve --config desk: simulated "
            "time paced by the wall clock, a late tick run late, no priority needed)"
        )
    if fit.scheduling == "normal scheduling":
        out.append(
            f"--rt-priority {FIFO_PRIORITY} --cpus 1 (SCHED_FIFO; the rig beside it: sim-plant "
            f"serve --rt-priority {RIG_PRIORITY} --cpus 1)"
        )
    else:
        out.append("a PREEMPT_RT kernel and an isolated CPU (docs/lab.md)")
    rate = slower_rate(cfg, fit)
    if rate is not None:
        share = cfg.loop.read_timeout_s * cfg.loop.rate_hz
        out.append(
            f"a slower loop: --set loop.rate_hz={rate:g} --set loop.read_timeout_s={share / rate:g}"
        )
    return "; or ".join(out)


def pty_hop_us(n: int = 200, period_s: float = 1e-3) -> list[float]:
    """One-way delivery times [us] of ``n`` 22-byte writes (an SLCAN TPDO line) across a
    fresh pseudo-terminal, one a period: what every SLCAN line to and from the rig pays.

    The kernel hands a pty's bytes to the reader from a worker thread (the tty flip
    buffer's work on the unbound workqueue) at normal priority, whatever the priority
    of the two ends: on a loaded PC this hop, not either process, is late."""
    import select
    import tty

    master, slave = os.openpty()
    out: list[float] = []
    try:
        tty.setraw(master)
        tty.setraw(slave)
        line = b"t1818" + b"0" * 16 + b"\r"
        for _ in range(n):
            time.sleep(period_s)
            t0 = time.perf_counter()
            os.write(master, line)
            got = 0
            while got < len(line):
                if not select.select([slave], [], [], 1.0)[0]:
                    break
                got += len(os.read(slave, 64))
            out.append((time.perf_counter() - t0) * 1e6)
    finally:
        os.close(master)
        os.close(slave)
    return out


def _on_a_pty(cfg: Config) -> bool:
    c = cfg.driver.can
    if cfg.driver.kind != "cia402" or c.interface not in ("slcan", "rtslcan"):
        return False
    return os.path.realpath(resolve(c.channel)).startswith("/dev/pts/")


def check_pty(cfg: Config, hops: Callable[[], list[float]] | None = None) -> None:
    """For a loop over an SLCAN pty (the rig's): raises HostError when two pty hops (SYNC
    out, TPDO back) take longer than ``loop.read_timeout_s`` one time in a hundred."""
    xs = sorted((hops or (lambda: pty_hop_us(200, 1.0 / cfg.loop.rate_hz)))())
    p99 = xs[min(len(xs) - 1, int(0.99 * len(xs)))]
    limit_us = cfg.loop.read_timeout_s * 1e6
    if 2.0 * p99 > limit_us:
        raise HostError(
            f"this PC delivers pseudo-terminal bytes up to {_ms(p99)} late (p99 of {len(xs)} "
            f"lines; worst {_ms(xs[-1])}), and a tick over the SLCAN pty needs two such "
            f"hops within loop.read_timeout_s {_ms(limit_us)} (a kernel worker at normal "
            "priority carries them, which SCHED_FIFO does not speed up); fix: the shared "
            "bus, --config bus (sim-plant serve serves both); loop.preflight_s 0 runs anyway"
        )


def check_start(cfg: Config, meter: Measure | None = None) -> Fit | None:
    """``loop.preflight_s`` of a wall-clock run: None when off or lockstep, the fit when it
    holds; raises HostError (one line: the figures and the fix) when it does not."""
    lp = cfg.loop
    if lp.clock != "realtime" or lp.preflight_s <= 0.0:
        return None
    fit = measure_fit(cfg, lp.preflight_s, meter)
    if not fit.ok:
        raise HostError(
            f"this PC cannot hold loop.rate_hz {lp.rate_hz:g} now: {fit.figures()} "
            f"(loop.read_timeout_s {lp.read_timeout_s * 1e3:g} ms of the period); fix: "
            f"{fixes(cfg, fit)}; loop.preflight_s 0 runs anyway"
        )
    if meter is None and _on_a_pty(cfg):
        check_pty(cfg)
    return fit


@contextlib.contextmanager
def fifo(priority: int) -> Iterator[bool]:
    """SCHED_FIFO at ``priority`` for the block, if the OS allows it; yields whether it did."""
    try:
        old = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError):
        yield False
        return
    try:
        yield True
    finally:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, old[0], old[1])


def check_latency(cfg: Config, duration_s: float, meter: Measure | None = None) -> Check:
    """``doctor``'s recommendation from the measured latency: the configuration as it is
    (normal scheduling holds it), with SCHED_FIFO (only that does), or not on this PC."""
    name = "loop latency"
    if cfg.loop.clock == "paced":
        return _pass(
            name, "paced: a late tick runs late and none is skipped; this PC's latency delays "
            "the run and loses nothing",
        )  # fmt: skip
    if cfg.loop.clock != "realtime":
        return _pass(name, "lockstep: the loop does not wait on the wall clock")
    if duration_s <= 0.0:
        return _pass(name, "not measured (--latency 0)")
    first = measure_fit(cfg, duration_s, meter)
    if first.ok:
        return _pass(
            name,
            f"{first.figures()}: this PC holds loop.rate_hz {cfg.loop.rate_hz:g} as configured",
        )
    rt = None
    if first.scheduling == "normal scheduling":
        with fifo(FIFO_PRIORITY) as allowed:
            rt = measure_fit(cfg, duration_s, meter) if allowed else None
    if rt is not None and rt.ok:
        return _warn(
            name,
            f"{first.figures()}; {rt.figures()}: only a real-time priority holds this loop here",
            fixes(cfg, first),
        )
    figures = first.figures() + (f"; {rt.figures()}" if rt is not None else "")
    return _fail(name, f"{figures}: this PC cannot hold the loop", fixes(cfg, rt or first))
