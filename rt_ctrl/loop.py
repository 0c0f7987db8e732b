"""The fixed-rate loop: clock -> driver.read() -> firmware.step() -> driver.write() -> log.

Two clocks stand behind one interface. :class:`LockstepClock` hands out
simulated tick times at once (deterministic, as fast as the machine allows).
:class:`RealtimeClock` waits for absolute deadlines ``t0 + k * period`` on the
monotonic clock (sleep, then a short spin), so it does not drift over a long
run; a tick later than the threshold is counted with its lateness, and a tick
whose deadline is already a whole period gone is skipped (counted as missed)
rather than run in a burst. The firmware is given the tick's scheduled time, so
a skipped tick only lengthens its observer step.

One safe way out: every error from the driver (bring-up, read, write), a
latched firmware fault, a stop request (:mod:`rt_ctrl.stop`: SIGINT, SIGTERM,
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

import numpy as np

from rt_ctrl.drivers.base import Driver, Measurement
from rt_ctrl.errors import DriverError, DriverInitError
from rt_ctrl.firmware import Fault, Firmware
from rt_ctrl.stop import StopRequest

_logger = logging.getLogger(__name__)

LOG_COLUMNS = ("t", "counts", "q", "qhat", "q_ref", "u_c", "u_fc", "u", "fault")


#: Tick-lateness histogram of the realtime clock: LATENESS_BINS bins of 10 us.
LATENESS_BINS = 1000
_PER_BIN = 1e5  # bins per second


class Clock:
    """Tick pacing. ``wait(k)`` returns the index and scheduled time [s] of the next tick >= k."""

    def __init__(self, rate_hz: float) -> None:
        self.period_s = 1.0 / rate_hz
        self.late_ticks = 0
        self.missed_ticks = 0
        self.max_late_s = 0.0

    def start(self) -> None:
        """Set tick 0 to now."""

    def lateness_percentile_s(self, p: float) -> float:
        """The p-th percentile of tick lateness [s] (0 for a clock that is never late)."""
        return 0.0

    def wait(self, k: int) -> tuple[int, float]:
        raise NotImplementedError


class LockstepClock(Clock):
    """Simulated time: tick k is at k * period, handed out at once."""

    def wait(self, k: int) -> tuple[int, float]:
        return k, k * self.period_s


class RealtimeClock(Clock):
    """Wall-clock pacing on absolute monotonic deadlines: sleep, then spin the last spin_s.

    ``monotonic`` and ``sleep`` are injected (defaults: the time module's) so the
    pacing logic can be tested on a fake clock without waiting. Every tick's
    lateness goes into a fixed histogram (10 us bins up to 10 ms, the last bin
    collects the rest), so a soak run of hours uses no more memory than a short one.
    """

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
            ahead = deadline - now - self.spin_s
            if ahead > 0.0:
                self._sleep(ahead)
            now = self._now()
            while now < deadline:
                now = self._now()
        late = now - deadline
        if late > self.late_threshold_s:
            self.late_ticks += 1
        if late > self.max_late_s:
            self.max_late_s = late
        i = int(late * _PER_BIN)
        self.lateness_hist[
            i if 0 <= i < LATENESS_BINS else (0 if i < 0 else LATENESS_BINS - 1)
        ] += 1
        return k, k * period

    def lateness_percentile_s(self, p: float) -> float:
        """The p-th percentile (0..100) of tick lateness [s], to the bin's upper edge."""
        n = sum(self.lateness_hist)
        if n == 0:
            return 0.0
        want, seen = p / 100.0 * n, 0
        for i, c in enumerate(self.lateness_hist):
            seen += c
            if seen >= want:
                return (i + 1) / _PER_BIN
        return LATENESS_BINS / _PER_BIN


class LogBuffer:
    """Per-tick log (columns :data:`LOG_COLUMNS`), preallocated for ``capacity`` ticks.

    Rows go into a flat preallocated list by slice assignment (about 0.3 us a
    tick, a quarter of a numpy row write); :attr:`rows` turns it into an array.
    """

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self._flat = [0.0] * (capacity * len(LOG_COLUMNS))
        self.n = 0

    def record(self, t: float, fw: Firmware) -> None:
        n = self.n
        if n < self.capacity:
            i = n * 9
            self._flat[i : i + 9] = (
                t,
                fw.counts,
                fw.q,
                fw.qhat,
                fw.q_ref,
                fw.u_c,
                fw.u_fc,
                fw.u,
                fw.fault,
            )
            self.n = n + 1

    @property
    def rows(self) -> np.ndarray:
        """The recorded ticks as a (n, 9) float64 array."""
        return np.array(self._flat[: self.n * 9], dtype=np.float64).reshape(self.n, 9)

    def column(self, name: str) -> np.ndarray:
        return np.array(self._flat[LOG_COLUMNS.index(name) : self.n * 9 : 9], dtype=np.float64)

    def to_csv(self, path: str) -> None:
        """Write the log as CSV: header, then one row a tick (counts and fault as integers)."""
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(",".join(LOG_COLUMNS) + "\n")
            f = self._flat
            for i in range(0, self.n * 9, 9):
                fh.write(
                    f"{f[i]!r},{int(f[i + 1])},{f[i + 2]!r},{f[i + 3]!r},{f[i + 4]!r},"
                    f"{f[i + 5]!r},{f[i + 6]!r},{f[i + 7]!r},{int(f[i + 8])}\n"
                )


@dataclass
class RunResult:
    """What a run did: tick counts, timing, the fault (if any) and the log.

    ``enabled``: the drive reached ACTIVE (False: the bring-up failed or was
    stopped). ``shutdown_errors``: what failed while stopping (disable, close).
    ``exception``: an unexpected, non-driver exception that ended the run
    (Fault.INTERNAL; its traceback is logged).
    """

    ticks: int
    period_s: float
    log: LogBuffer
    late_ticks: int = 0
    missed_ticks: int = 0
    max_late_s: float = 0.0
    p99_late_s: float = 0.0
    bad_samples: int = 0
    fault: Fault = Fault.NONE
    fault_reason: str = ""
    wall_s: float = 0.0
    driver_errors: list[str] = field(default_factory=list)
    enabled: bool = False
    shutdown_errors: list[str] = field(default_factory=list)
    exception: BaseException | None = None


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


_MAX_ERRORS_KEPT = 20


def _note(result: RunResult, exc: Exception) -> None:
    """Keep the first few link errors' texts (the count is the firmware's bad_samples)."""
    if len(result.driver_errors) < _MAX_ERRORS_KEPT:
        result.driver_errors.append(str(exc))


class _StopRequestedError(Exception):
    """Internal: a stop request seen during the bring-up."""


def _bring_up(
    driver: Driver,
    clock: Clock,
    read_timeout_s: float,
    enable_timeout_s: float,
    result: RunResult,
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
        try:
            m = driver.read(t, read_timeout_s)
            if driver.enable_step(t):
                return k, t, m
        except DriverError as exc:
            if not exc.transient:
                raise
            _note(result, exc)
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
    log: LogBuffer | None = None,
    stop: StopRequest | None = None,
    on_enabled: Callable[[], None] | None = None,
) -> RunResult:
    """Run the closed loop for duration_s [s] of control (after the drive is enabled).

    The driver is opened here and always disabled and closed on the way out;
    run() returns a result whatever happened (see the module docstring).
    Transient link errors (a timeout, a malformed frame: ``exc.transient``)
    count as bad samples for the firmware's safety layer; any other driver error
    latches Fault.DRIVER at once. ``stop`` is checked once per tick (a request
    latches Fault.STOPPED with its reason); ``on_enabled`` is called once, when
    the drive is enabled and the control phase starts (not in the tick).
    """
    n_ticks = max(1, round(duration_s / clock.period_s))
    log = log if log is not None else LogBuffer(n_ticks)
    result = RunResult(ticks=0, period_s=clock.period_s, log=log)
    wall0 = time.perf_counter()
    fw = firmware
    stop_flag = stop.flag if stop is not None else [False]
    ticks = 0
    try:
        if stop_flag[0]:
            raise _StopRequestedError
        driver.open()
        clock.start()
        k, t, m = _bring_up(driver, clock, read_timeout_s, enable_timeout_s, result, stop_flag)
        result.enabled = True
        if on_enabled is not None:
            on_enabled()
        # The control phase. Locals only; the first tick's sample is already read.
        # control time counts ticks from enabling: k * period exactly, however long
        # the bring-up took (t - t_enabled would differ from it in the last bit)
        k_enabled, period = k, clock.period_s
        wait, read, write, record = clock.wait, driver.read, driver.write, log.record
        step, step_missing = fw.step, fw.step_missing
        ok = True
        while True:
            tc = (k - k_enabled) * period
            u = step(m.counts, tc) if ok else step_missing(tc)
            if fw.fault:
                record(tc, fw)
                ticks += 1
                break
            try:
                write(u)
            except DriverError as exc:
                if not exc.transient:
                    raise
                _note(result, exc)
                fw.link_error()
            record(tc, fw)
            ticks += 1
            if ticks >= n_ticks or stop_flag[0]:
                break
            k, t = wait(k + 1)
            try:
                m = read(t, read_timeout_s)
                ok = True
            except DriverError as exc:
                if not exc.transient:
                    raise
                _note(result, exc)
                ok = False
        if stop_flag[0] and not fw.fault:
            fw.latch(Fault.STOPPED, stop.reason if stop is not None else "stopped")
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
    result.wall_s = time.perf_counter() - wall0
    result.late_ticks = clock.late_ticks
    result.missed_ticks = clock.missed_ticks
    result.max_late_s = clock.max_late_s
    result.p99_late_s = clock.lateness_percentile_s(99.0)
    result.bad_samples = fw.bad_samples_total
    result.fault = fw.fault
    result.fault_reason = fw.fault_reason
    return result
