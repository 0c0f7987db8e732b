"""The sample intake and fault latch of the safety shell: plausibility, bad samples, faults.

The shell every control law runs behind (:class:`rt_ctrl.control.firmware.Firmware`:
the thesis' law, the other strategies, the identification's experiments) takes its
samples through one :class:`TickSafety`:

* Plausibility, on every sample and on the raw difference before the unwrapper moves:
  the arm cannot move further than ``max_speed_rad_s * dt`` plus ``jump_margin_counts``
  in the time dt since the last accepted sample (the window grows with every rejected
  or missing tick). A sample beyond that is rejected like a bad sample (the last
  accepted position is held), never used as motion; a jump within that window of a
  whole, non-zero number of revolutions (a multi-turn counter reset, a wrong turn
  count) latches ``Fault.SENSOR``.
* Missing or rejected samples are tolerated ``max_bad_samples`` ticks in a row; one
  more latches ``Fault.BAD_SAMPLES``.
* A latched fault keeps its first reason; from then on the command is exactly 0.0.

No allocation on the tick's normal path: a fault's reason is the one string built,
when it happens.
"""

from __future__ import annotations

import enum
import math


class Fault(enum.IntEnum):
    """Why the firmware latched a fault (0 = none). Logged per tick as this int."""

    NONE = 0
    NON_FINITE = 1  #: NaN or inf in the measurement, estimate or command
    SOFT_LIMIT = 2  #: |q| beyond controller.soft_limit_rad
    BAD_SAMPLES = 3  #: more consecutive bad or missing samples than tolerated
    DRIVER = 4  #: the driver reported a device fault or lost the link
    STOPPED = 5  #: an operator or the loop stopped the run (Ctrl-C, a signal)
    SENSOR = 6  #: the position sensor jumped by whole revolutions (multi-turn discontinuity)
    INTERNAL = 7  #: an unexpected exception in the loop (a bug): stopped and named
    OVERRUN = 8  #: the loop skipped more periods than loop.max_missed_ticks / _per_s allow


#: the firmware's verdict on a tick's sample (``Firmware.sample``, recorded per tick)
SAMPLE_GOOD, SAMPLE_MISSING, SAMPLE_REJECTED = 0, 1, 2


class CountUnwrapper:
    """Turns a raw counter that wraps modulo 2**bits into an unbounded count.

    The first raw value is read as a two's-complement signed number (an absolute
    encoder's position); later values add the shortest signed difference, so
    motion of less than half the counter range per tick is tracked exactly.
    """

    __slots__ = ("_half", "_last", "_mask", "_mod", "count", "primed", "rejected")

    def __init__(self, bits: int) -> None:
        self._mod = 1 << bits
        self._mask = self._mod - 1
        self._half = self._mod >> 1
        self._last = 0
        self.count = 0
        self.primed = False
        self.rejected = 0  #: the difference of the last reading update_within refused

    def update_within(self, raw: int, limit: float) -> bool:
        """Feed raw only if it is within +-limit counts of the last reading; True if taken.

        Otherwise nothing moves and the shortest signed difference is left in
        ``rejected``. Needs a first reading (``primed``).
        """
        raw &= self._mask
        d = (raw - self._last) & self._mask
        if d >= self._half:
            d -= self._mod
        if d > limit or -d > limit:
            self.rejected = d
            return False
        self.count += d
        self._last = raw
        return True

    def update(self, raw: int) -> int:
        """Feed one raw reading; return the unwrapped count."""
        raw &= self._mask
        if self.primed:
            d = (raw - self._last) & self._mask
            if d >= self._half:
                d -= self._mod
            self.count += d
        else:
            self.count = raw - self._mod if raw >= self._half else raw
            self.primed = True
        self._last = raw
        return self.count


class TickSafety:
    """Sample intake and the fault latch of one controller.

    Per tick :meth:`take_sample` (True: ``counts`` holds the new unwrapped count) or
    :meth:`missing_sample`, and :meth:`latch` for any fault. ``sample`` is this
    tick's verdict (SAMPLE_*).
    """

    def __init__(
        self,
        *,
        counts_per_rev: int,
        wrap_bits: int,
        max_bad_samples: int,
        max_speed_rad_s: float,
        jump_margin_counts: float,
        sensor: str,
    ) -> None:
        self.counts_per_rev = counts_per_rev
        self.rad_per_count = 2.0 * math.pi / counts_per_rev
        self.unwrapper = CountUnwrapper(wrap_bits)
        self.max_bad_samples = max_bad_samples
        self.max_speed_rad_s = max_speed_rad_s
        self.jump_margin_counts = jump_margin_counts
        self.sensor = sensor
        self._speed_counts_s = max_speed_rad_s / self.rad_per_count  # [counts/s]
        self._t_accepted = 0.0  # time of the last accepted sample [s]
        self.bad_samples = 0  #: consecutive bad or missing samples right now
        self.bad_samples_total = 0
        self.rejected_samples_total = 0  #: samples rejected as implausible jumps
        self.sample = SAMPLE_GOOD  #: this tick's sample: SAMPLE_GOOD, _MISSING or _REJECTED
        self.counts = 0  #: the last accepted sample, unwrapped [counts]
        self.fault = Fault.NONE
        self.fault_reason = ""

    def take_sample(self, counts: int, t_s: float) -> bool:
        """Check and unwrap a raw reading taken at t_s [s]; True if it is accepted."""
        uw = self.unwrapper
        if uw.primed:
            # plausibility on the raw difference, before the unwrapper's state moves
            window = self._speed_counts_s * (t_s - self._t_accepted) + self.jump_margin_counts
            if not uw.update_within(counts, window):
                self._implausible(uw.rejected, window, t_s)
                return False
        else:
            uw.update(counts)
        self._t_accepted = t_s
        self.bad_samples = 0
        self.sample = SAMPLE_GOOD
        self.counts = uw.count
        return True

    def _implausible(self, d: int, window: float, t_s: float) -> None:
        """A sample further than the arm can move: a multi-turn fault or a rejected sample."""
        self.sample = SAMPLE_REJECTED
        cpr = self.counts_per_rev
        turns = math.floor(d / cpr + 0.5)
        if turns != 0 and abs(d - turns * cpr) <= window:
            self.latch(
                Fault.SENSOR,
                f"{self.sensor}: position jumped {turns:+d} rev ({d:+d} counts) in "
                f"{(t_s - self._t_accepted) * 1e3:.3g} ms at t={t_s:.4f} s: a multi-turn "
                f"reset or a wrong turn count (plausible: {window:.0f} counts)",
            )
            return
        self.rejected_samples_total += 1
        self.bad_samples += 1
        self.bad_samples_total += 1
        if self.bad_samples > self.max_bad_samples:
            self.latch(
                Fault.BAD_SAMPLES,
                f"{self.bad_samples} bad or missing samples in a row, the last an "
                f"implausible jump of {d:+d} counts from {self.sensor} "
                f"(plausible: {window:.0f} counts)",
            )

    def missing_sample(self) -> None:
        """This tick has no usable sample: counted like a bad one."""
        self.sample = SAMPLE_MISSING
        self.link_error()

    def link_error(self) -> None:
        """Count a bad, missing or unsent frame; one more than tolerated in a row latches."""
        self.bad_samples += 1
        self.bad_samples_total += 1
        if self.bad_samples > self.max_bad_samples:
            self.latch(Fault.BAD_SAMPLES, f"{self.bad_samples} bad or missing frames in a row")

    def latch(self, fault: Fault, reason: str) -> None:
        """Latch a fault: from now on every tick commands 0.0 Nm. The first reason is kept."""
        if self.fault == Fault.NONE:
            self.fault = fault
            self.fault_reason = reason

    def clear_safety(self) -> None:
        """Unlatch (an operator action); the next sample is read as absolute again."""
        self.fault = Fault.NONE
        self.fault_reason = ""
        self.bad_samples = 0
        # after a multi-turn fault the old turn count is the one thing not to trust
        self.unwrapper.primed = False
