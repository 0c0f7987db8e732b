"""The fixed-rate loop: clock -> driver.read() -> firmware.step() -> driver.write() -> log.

Two clocks stand behind one interface. :class:`LockstepClock` hands out
simulated tick times at once (deterministic, as fast as the machine allows).
:class:`RealtimeClock` waits for absolute deadlines ``t0 + k * period`` on the
monotonic clock (sleep, then a short spin), so it does not drift over a long
run; a tick later than the threshold is counted with its lateness, and a tick
whose deadline is already a whole period gone is skipped (counted as missed)
rather than run in a burst. The firmware is given the tick's scheduled time, so
a skipped tick only lengthens its observer step. :class:`PacedClock` is simulated
time paced by the wall clock: tick k waits for ``t0 + k * period`` as the realtime
clock does, but a late tick runs late and none is skipped (the run falls behind and
catches up), for a rig whose arm advances one period per SYNC: there a stall of this
PC delays the run and changes nothing in it.

One safe way out: every error from the driver (bring-up, read, write), a
latched firmware fault, a stop request (:mod:`rt_ctrl.runtime.stop`: SIGINT, SIGTERM,
SIGHUP), Ctrl-C and any unexpected exception all reach one place,
:func:`_safe_stop`, which commands zero torque, disables the drive and closes
the link. Each latches a firmware fault (the first cause is kept); nothing is
raised over the result, so the summary and the log always exist. What fails
during the stop itself is logged and kept in ``RunResult.shutdown_errors``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar, Final

from rt_ctrl.control.firmware import Firmware
from rt_ctrl.control.safety import Fault
from rt_ctrl.drivers.base import Driver, Measurement
from rt_ctrl.errors import DriverError, DriverInitError
from rt_ctrl.record.recorder import (
    FLAG_WRITE_FAILED,
    MemorySink,
    Recorder,
    TickLayout,
    memory_of,
)
from rt_ctrl.record.sinks import TickLog
from rt_ctrl.runtime.stop import StopRequest

_logger = logging.getLogger(__name__)
_NAN: Final = float("nan")
# a module name, not Fault.STOPPED, at the loop's end: mypyc (mypy 2.5; rt_ctrl.native) emits
# C that does not compile for the enum member there, after the narrowing of fw.fault
_STOPPED: Final = Fault.STOPPED

#: Tick-lateness histogram of the realtime clock: LATENESS_BINS bins of 10 us.
LATENESS_BINS: Final = 1000
_PER_BIN: Final = 1e5  # bins per second


class Clock:
    """Tick pacing. ``wait(k)`` returns the index and scheduled time [s] of the next tick >= k."""

    def __init__(self, rate_hz: float) -> None:
        self.period_s = 1.0 / rate_hz
        self.late_ticks = 0
        self.missed_ticks = 0
        self.max_late_s = 0.0
        self.last_wake_s = 0.0  #: monotonic time [s] at which the last wait() returned
        self.last_late_s = 0.0  #: how late the last tick started [s] (0 in lockstep)

    def start(self) -> None:
        """Set tick 0 to now."""

    def lateness_percentile_s(self, p: float) -> float:
        """The p-th percentile of tick lateness [s] (0 for a clock that is never late)."""
        return 0.0

    def wait(self, k: int) -> tuple[int, float]:
        raise NotImplementedError


class LockstepClock(Clock):
    """Simulated time: tick k is at k * period, handed out at once.

    It still notes the monotonic time of each tick (``last_wake_s``), so a lockstep
    record says how long each tick took on the machine.
    """

    def __init__(self, rate_hz: float, *, monotonic: Callable[[], float] = time.monotonic) -> None:
        super().__init__(rate_hz)
        self._now = monotonic

    def wait(self, k: int) -> tuple[int, float]:
        self.last_wake_s = self._now()
        return k, k * self.period_s


class RealtimeClock(Clock):
    """Wall-clock pacing on absolute monotonic deadlines: sleep, then spin the last spin_s.

    ``monotonic`` and ``sleep`` are injected (defaults: the time module's) so the
    pacing logic can be tested on a fake clock without waiting. Every tick's
    lateness goes into a fixed histogram (10 us bins up to 10 ms, the last bin
    collects the rest), so a soak run of hours uses no more memory than a short one.
    """

    #: the histogram's bins per second of lateness (10 us bins)
    per_bin: ClassVar[float] = _PER_BIN

    def __init__(
        self,
        rate_hz: float,
        spin_s: float = 2e-4,
        late_threshold_s: float = 1e-4,
        *,
        monotonic: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        super().__init__(rate_hz)
        self.spin_s = spin_s
        self.late_threshold_s = late_threshold_s
        self._now = monotonic
        self._sleep = sleep
        self._t0 = 0.0
        self.lateness_hist = [0] * LATENESS_BINS

    def start(self) -> None:
        self._t0 = self._now()

    def wait(self, k: int) -> tuple[int, float]:
        period = self.period_s
        deadline = self._t0 + k * period
        now = self._now()
        if now - deadline >= period:
            # Already a whole period behind: skip to the current slot instead of bursting.
            k_now = int((now - self._t0) / period)
            self.missed_ticks += k_now - k
            k = k_now
            deadline = self._t0 + k * period
        else:
            now = self._sleep_until(deadline, now)
        self._note(now, deadline)
        return k, k * period

    def _sleep_until(self, deadline: float, now: float) -> float:
        """Sleep, then spin, until ``deadline``; the monotonic time then [s]."""
        ahead = deadline - now - self.spin_s
        if ahead > 0.0:
            self._sleep(ahead)
            now = self._now()
        while now < deadline:
            now = self._now()
        return now

    def _note(self, now: float, deadline: float) -> None:
        late = now - deadline
        self.last_wake_s = now
        self.last_late_s = late
        if late > self.late_threshold_s:
            self.late_ticks += 1
        if late > self.max_late_s:
            self.max_late_s = late
        i = int(late * self.per_bin)
        self.lateness_hist[
            i if 0 <= i < LATENESS_BINS else (0 if i < 0 else LATENESS_BINS - 1)
        ] += 1

    def lateness_percentile_s(self, p: float) -> float:
        """The p-th percentile (0..100) of tick lateness [s], to the bin's upper edge; in
        the last bin (LATENESS_BINS - 1 bins and more) the worst lateness, which bounds it."""
        n = sum(self.lateness_hist)
        if n == 0:
            return 0.0
        want, seen = p / 100.0 * n, 0
        for i, c in enumerate(self.lateness_hist[:-1]):
            seen += c
            if seen >= want:
                return (i + 1) / self.per_bin
        return max(self.max_late_s, (LATENESS_BINS - 1) / self.per_bin)


class PacedClock(RealtimeClock):
    """Simulated time (tick k at k * period) paced by the wall clock, never skipping.

    Each tick waits for its deadline ``t0 + k * period`` as :class:`RealtimeClock`
    does. A tick whose deadline has passed runs at once: it is counted late with its
    lateness (how far the run is behind the wall clock), and ``missed_ticks`` stays 0,
    so the ticks after a stall run back to back until the run is on time again. For a
    drive whose arm advances one period per SYNC (``sim-plant serve --mode sync``;
    bring-up checks 0x2011): the run's results are then a lockstep run's, whatever the
    scheduler does. Its lateness histogram has 100 us bins (to 100 ms): a paced run may
    fall that far behind.
    """

    per_bin: ClassVar[float] = 1e4

    def wait(self, k: int) -> tuple[int, float]:
        deadline = self._t0 + k * self.period_s
        self._note(self._sleep_until(deadline, self._now()), deadline)
        return k, k * self.period_s


@dataclass
class RunResult:
    """What a run did: tick counts, timing, the fault (if any) and the record.

    ``enabled``: the drive reached ACTIVE (False: the bring-up failed or was
    stopped). ``shutdown_errors``: what failed while stopping (disable, close).
    ``exception``: an unexpected, non-driver exception that ended the run
    (Fault.INTERNAL; its traceback is logged). ``recorder`` holds the running
    statistics and the last ticks for the summary; ``log`` the ticks in memory
    when the run kept them. ``skipped_periods`` counts the wall-clock periods the
    loop did not run (the clock's missed ticks); ``lost_record_rows`` rows the
    record could not take.
    """

    ticks: int
    period_s: float
    recorder: Recorder
    log: TickLog
    late_ticks: int = 0
    missed_ticks: int = 0
    #: the clock was paced: a late tick ran late (lateness: how far the run was behind)
    paced: bool = False
    max_late_s: float = 0.0
    p99_late_s: float = 0.0
    bad_samples: int = 0
    rejected_samples: int = 0
    fault: Fault = Fault.NONE
    fault_reason: str = ""
    wall_s: float = 0.0
    driver_errors: list[str] = field(default_factory=list)
    enabled: bool = False
    shutdown_errors: list[str] = field(default_factory=list)
    exception: BaseException | None = None
    lost_record_rows: int = 0
    #: the summary (rt_ctrl.runtime.summary.summarize), filled in by rt_ctrl.app.run_config
    summary: dict[str, Any] = field(default_factory=dict)

    @property
    def skipped_periods(self) -> int:
        return self.missed_ticks


@dataclass(frozen=True)
class OverrunPolicy:
    """What a skipped period means (wall-clock runs; ``rt_ctrl.config.LoopConfig.overrun``).

    ``skip``: skip whole periods and count them, as ros2_control's controller
    manager does with ``overruns.manage`` (it warns, at most once a second, and
    moves the next deadline on by the missed periods); the run goes on and its
    exit status says it lost ticks. ``fault``: the same, and latch Fault.OVERRUN
    once more than ``max_in_a_row`` periods are skipped at once or more than
    ``max_per_s`` within one second of control time (fixed one-second windows).
    """

    mode: str = "skip"
    max_in_a_row: int = 10
    max_per_s: int = 50


def _safe_stop(driver: Driver, fw: Firmware, result: RunResult) -> None:
    """The one place that makes the system safe: zero torque, drive off, link closed.

    Never raises: the driver's disable() and close() keep what failed in
    ``driver.shutdown_errors``; it goes into the result and, if the run had no
    fault yet, latches one (a drive not confirmed stopped is not a success).
    """
    fw.u = 0.0
    try:
        driver.disable()
        driver.close()
        errors = [str(e) for e in driver.shutdown_errors]
    except Exception as exc:  # a driver that overrode disable/close and broke their contract
        errors = [f"{type(driver).__name__}: stop raised {type(exc).__name__}: {exc}"]
        _logger.error("%s", errors[0], exc_info=exc)
    if errors:
        result.shutdown_errors = errors
        fw.latch(Fault.DRIVER, f"shutdown: {errors[0]}")


_MAX_ERRORS_KEPT: Final = 20


class _Events:
    """Events of a run into the record (and the log), with the control time they belong to."""

    def __init__(self, recorder: Recorder, result: RunResult) -> None:
        self.recorder = recorder
        self.result = result
        self.t_s = 0.0
        self.link_errors = 0

    #: the log level of each kind of event (the record keeps them all)
    LEVELS: ClassVar[dict[str, int]] = {
        "fault": logging.WARNING, "supervision": logging.WARNING, "emcy": logging.WARNING,
        "link_error": logging.INFO, "skipped": logging.INFO, "stale_frame": logging.INFO,
    }  # fmt: skip

    def __call__(self, kind: str, text: str) -> None:
        self.recorder.event(self.t_s, kind, text)
        _logger.log(self.LEVELS.get(kind, logging.INFO), "t=%.4f s %s: %s", self.t_s, kind, text)

    def link_error(self, exc: Exception) -> None:
        """Keep the first few link errors' texts (the count is the firmware's bad_samples)."""
        self.link_errors += 1
        if len(self.result.driver_errors) < _MAX_ERRORS_KEPT:
            self.result.driver_errors.append(str(exc))
            self("link_error", str(exc))
        elif self.link_errors == _MAX_ERRORS_KEPT + 1:
            self("link_error", "more link errors: counted, not kept")


def tick_layout(firmware: Firmware) -> TickLayout:
    """The record's tick layout for a firmware: the core fields and its law's signals."""
    return TickLayout.of_signals((s.name, s.doc) for s in firmware.signals)


class _StopRequestedError(Exception):
    """Internal: a stop request seen during the bring-up."""


def _bring_up(
    driver: Driver,
    clock: Clock,
    read_timeout_s: float,
    enable_timeout_s: float,
    events: _Events,
    stop_flag: list[bool],
) -> tuple[int, float, Measurement]:
    """Tick until the drive is enabled (one bring-up step per tick); return (k, t, sample).

    Samples are read every tick (states are readable while inactive); no torque
    is commanded before the drive reports enabled. Transient errors are retried
    until enable_timeout_s; any other driver error is raised.
    """
    k = 0
    while True:
        if stop_flag[0]:
            raise _StopRequestedError
        k, t = clock.wait(k)
        # bring-up events belong before control time 0: they are recorded at 0 (their
        # order is kept), with the bring-up tick in their text where it matters
        try:
            m = driver.read(t, read_timeout_s)
            if driver.enable_step(t):
                return k, t, m
        except DriverError as exc:
            if not exc.transient:
                raise
            events.link_error(exc)
        if t >= enable_timeout_s:
            raise DriverInitError(f"drive not enabled within {enable_timeout_s:g} s")
        k += 1


def run(
    driver: Driver,
    firmware: Firmware,
    clock: Clock,
    duration_s: float,
    *,
    read_timeout_s: float = 5e-4,
    enable_timeout_s: float = 1.0,
    recorder: Recorder | None = None,
    overrun: OverrunPolicy | None = None,
    stop: StopRequest | None = None,
    on_enabled: Callable[[], None] | None = None,
) -> RunResult:
    """Run the closed loop for duration_s [s] of control (after the drive is enabled).

    The driver is opened here and always disabled and closed on the way out;
    run() returns a result whatever happened (see the module docstring).
    Transient link errors (a timeout, a malformed frame: ``exc.transient``)
    count as bad samples for the firmware's safety layer; any other driver error
    latches Fault.DRIVER at once. Every tick goes into ``recorder`` (default: kept
    in memory, ``result.log``); the recorder is flushed, not closed: its owner
    closes it with the summary. ``overrun`` says what skipped periods mean.
    ``stop`` is checked once per tick (a request latches Fault.STOPPED with its
    reason); ``on_enabled`` is called once, when the drive is enabled and the
    control phase starts (not in the tick).
    """
    period = clock.period_s
    n_ticks = max(1, round(duration_s / period))
    layout = tick_layout(firmware)
    if recorder is None:
        recorder = Recorder(MemorySink(), period, layout=layout)
    elif recorder.layout != layout:
        raise ValueError(
            f"the recorder's tick layout has the signals {recorder.layout.signal_names}, "
            f"the control law {type(firmware.law).__name__} records {layout.signal_names}"
        )
    policy = overrun or OverrunPolicy()
    sink = recorder.sink
    result = RunResult(
        ticks=0,
        period_s=period,
        recorder=recorder,
        log=TickLog(memory_of(sink), recorder.layout),
    )
    events = _Events(recorder, result)
    driver.on_event = events
    wall0 = time.perf_counter()
    fw = firmware
    stop_flag = stop.flag if stop is not None else [False]
    ticks = 0
    try:
        if stop_flag[0]:
            raise _StopRequestedError
        driver.open()
        clock.start()
        k, t, m = _bring_up(driver, clock, read_timeout_s, enable_timeout_s, events, stop_flag)
        result.enabled = True
        events.t_s = 0.0
        events("bring_up", f"drive enabled after {k + 1} ticks")
        if on_enabled is not None:
            on_enabled()
        # The control phase. Locals only; the first tick's sample is already read.
        # control time counts ticks from enabling: k * period exactly, however long
        # the bring-up took (t - t_enabled would differ from it in the last bit)
        k_enabled = k
        wait, read, write = clock.wait, driver.read, driver.write
        tick = recorder.ticker(fw.law, [s.attr for s in fw.signals])
        step, step_missing = fw.step, fw.step_missing
        safety = fw.safety
        now = time.monotonic
        fault_on_overrun = policy.mode == "fault"
        max_row, max_per_s = policy.max_in_a_row, policy.max_per_s
        ticks_per_s = max(1, round(1.0 / period))
        window, missed_in_window = 0, 0
        ok = True
        while True:
            kc = k - k_enabled
            tc = kc * period
            u = step(m.counts, tc) if ok else step_missing(tc)
            flags = 0
            if not safety.fault:
                try:
                    write(u)
                except DriverError as exc:
                    if not exc.transient:
                        raise
                    events.t_s = tc
                    events.link_error(exc)
                    fw.link_error()
                    flags = FLAG_WRITE_FAILED
            wake = clock.last_wake_s
            fault = safety.fault  # (nothing below latches before the next tick's step)
            tick(
                kc, tc, wake, clock.last_late_s, now() - wake, m.counts if ok else 0,
                safety.counts, safety.sample, flags, fw.q, fw.q_ref, fw.u,
                m.status if ok else 0, m.torque_nm if ok else _NAN, fault,
            )  # fmt: skip
            ticks += 1
            if fault or ticks >= n_ticks or stop_flag[0]:
                break
            k_next, t = wait(k + 1)
            skipped = k_next - k - 1
            k = k_next
            if skipped:
                events.t_s = (k - k_enabled) * period
                events("skipped", f"{skipped} period(s) skipped (the loop was late)")
                if (k - k_enabled) // ticks_per_s != window:
                    window, missed_in_window = (k - k_enabled) // ticks_per_s, 0
                missed_in_window += skipped
                if fault_on_overrun and (skipped > max_row or missed_in_window > max_per_s):
                    fw.latch(
                        Fault.OVERRUN,
                        f"{skipped} period(s) skipped at once, {missed_in_window} in this second "
                        f"(loop.max_missed_ticks {max_row}, loop.max_missed_per_s {max_per_s})",
                    )
            try:
                m = read(t, read_timeout_s)
                ok = True
            except DriverError as exc:
                if not exc.transient:
                    raise
                events.t_s = (k - k_enabled) * period
                events.link_error(exc)
                ok = False
        if stop_flag[0] and not fw.fault:
            fw.latch(_STOPPED, stop.reason if stop is not None else "stopped")
    except DriverError as exc:
        fw.latch(Fault.DRIVER, str(exc))
    except _StopRequestedError:
        fw.latch(Fault.STOPPED, stop.reason if stop is not None else "stopped")
    except KeyboardInterrupt:
        fw.latch(Fault.STOPPED, "stopped by the operator (Ctrl-C)")
    except Exception as exc:
        # A bug (in the firmware, a driver, a callback) must not leave torque on or
        # lose the record: stop, name it, keep it, log its traceback; do not re-raise.
        fw.latch(Fault.INTERNAL, f"unexpected {type(exc).__name__}: {exc}")
        result.exception = exc
        _logger.error("run stopped by an unexpected exception", exc_info=exc)
    finally:
        result.ticks = ticks
        _safe_stop(driver, fw, result)
        driver.on_event = None
        if fw.fault:
            if ticks:
                events.t_s = tc  # the tick it latched in, the last one run
            events("fault", f"{fw.fault.name}: {fw.fault_reason}")
        recorder.flush()
    result.wall_s = time.perf_counter() - wall0
    result.late_ticks = clock.late_ticks
    result.missed_ticks = clock.missed_ticks
    result.paced = isinstance(clock, PacedClock)
    result.max_late_s = clock.max_late_s
    result.p99_late_s = clock.lateness_percentile_s(99.0)
    result.bad_samples = fw.bad_samples_total
    result.rejected_samples = fw.rejected_samples_total
    result.fault = fw.fault
    result.fault_reason = fw.fault_reason
    result.lost_record_rows = sink.lost_rows
    return result
