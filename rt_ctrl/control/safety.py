"""The sample intake and fault latch of the safety shell: plausibility, bad samples, faults.

The shell every control law runs behind (:class:`rt_ctrl.control.firmware.Firmware`:
the thesis' law, the other strategies, the identification's experiments) takes its
samples through one :class:`TickSafety`:

* Plausibility, on every sample and on the raw difference before the unwrapper moves:
  from the last accepted (trusted) sample the arm travels at most ``v dt + a dt^2 / 2``
  in the time dt since, plus ``jump_margin_counts`` (quantisation, noise), where v
  bounds its speed at the trusted sample (from the trusted samples of the last
  :data:`RING` ticks: their mean speed, widened by the quantisation, by the sample
  instants' jitter and by what the torque commanded then could change of it) and a is
  the acceleration of the largest torque commanded since (friction only slows the
  arm). So a rejected sample does not widen the next window beyond what the arm could
  travel from the trusted state: a persistent step of the reading is rejected tick
  after tick until it latches ``Fault.BAD_SAMPLES``, never taken as motion. The
  window never exceeds ``max_speed_rad_s * dt`` plus the margin (the only bound while
  the speed is not known yet: the first ticks). A sample beyond it is rejected like a
  bad sample (the last accepted position is held), never used as motion; a jump
  within it of a whole, non-zero number of revolutions (a multi-turn counter reset, a
  wrong turn count) latches ``Fault.SENSOR``.
* Missing or rejected samples are tolerated ``max_bad_samples`` ticks in a row; one
  more latches ``Fault.BAD_SAMPLES``.
* A latched fault keeps its first reason; from then on the command is exactly 0.0.

No allocation on the tick's normal path: a fault's reason is the one string built,
when it happens.
"""

from __future__ import annotations

import enum
import math
from typing import Any, Final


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
SAMPLE_GOOD: Final = 0
SAMPLE_MISSING: Final = 1
SAMPLE_REJECTED: Final = 2

#: trusted samples the speed bound of the plausibility window is taken over
RING: Final = 8
#: factor on the accelerations of the window: the model's inertia may be too large
ACCEL_MARGIN: Final = 2.0


def friction_floor(branches: Any, v_max: float, n: int = 256) -> tuple[tuple[float, ...], ...]:
    """(speeds [rad/s], floors [Nm]): the least friction the arm meets at any speed in
    (0, v], the larger of the branches' g(v) + b v: below it a push can slow the arm to a
    stop, above it the arm cannot stop (so a reading that stops is stuck)."""
    speeds = [v_max * (i / (n - 1)) ** 2 for i in range(n)]  # dense at low speed
    floors = []
    low = math.inf
    for v in speeds:
        f = max(b.g(v) + b.b_nms_rad * v for b in branches)
        low = min(low, f)
        floors.append(low)
    return tuple(speeds), tuple(floors)


def plausibility_settings(cfg: Any, stuck: bool = True) -> dict[str, Any]:
    """The applied-torque bound and the stuck-sensor check of :class:`TickSafety` from a
    run configuration.

    The model's inertia and the torque limit; the sample instants' jitter is 0 in
    lockstep (samples at exactly k periods) and one period on the wall clock (a tick
    later than that is skipped, so a sample is never further off). A stuck sensor: the
    larger breakaway torque Fs of the model plus ``safety.stuck_torque_margin_nm``, for
    ``safety.stuck_s`` (``stuck=False``: off, for the identification's breakaway ramps)."""
    m, sf = cfg.model, cfg.safety
    branches = (m.positive.to_branch(), m.negative.to_branch())
    from rt_ctrl.config.checks import max_speed_rad_s  # (the config's derived speed limit)

    return {
        "inertia_kgm2": m.inertia_kgm2,
        "torque_limit_nm": cfg.controller.torque_limit_nm,
        # simulated time (lockstep, paced against a SYNC-stepped arm): the sample is the tick's
        "jitter_s": 0.0 if cfg.loop.clock != "realtime" else 1.0 / cfg.loop.rate_hz,
        "stuck_torque_nm": max(m.positive.fs_nm, m.negative.fs_nm) + sf.stuck_torque_margin_nm,
        "stuck_margin_nm": sf.stuck_torque_margin_nm,
        "stuck_floor": friction_floor(branches, max_speed_rad_s(cfg)),
        "stuck_s": sf.stuck_s if stuck else 0.0,
        "still_max_s": sf.still_max_s if stuck else 0.0,
    }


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
        inertia_kgm2: float = 0.0,
        torque_limit_nm: float = 0.0,
        jitter_s: float = 0.0,
        stuck_torque_nm: float = 0.0,
        stuck_s: float = 0.0,
        stuck_margin_nm: float = 0.0,
        stuck_floor: tuple[tuple[float, ...], ...] = ((), ()),
        still_max_s: float = 0.0,
    ) -> None:
        """``inertia_kgm2`` [kg m^2] and ``torque_limit_nm`` [Nm] bound the arm's travel from
        its trusted state (0: the speed limit alone bounds it); ``jitter_s`` [s] how far a
        sample's instant may be off its tick's time. A reading that stays exactly the same
        for ``stuck_s`` [s] (0: off) while the arm cannot stand still is a stuck sensor:
        |u| > ``stuck_torque_nm`` [Nm] (above any breakaway), or, when the reading froze
        in the middle of a motion, u pushing that way with more than the least friction
        on the way down to rest (``stuck_floor``, :func:`friction_floor`) plus
        ``stuck_margin_nm`` [Nm]: the arm cannot have stopped. ``still_max_s`` [s] (0: off):
        a reading exactly unchanged this long whatever the torque (an encoder whose noise
        never leaves it still)."""
        self.counts_per_rev = counts_per_rev
        self.rad_per_count = 2.0 * math.pi / counts_per_rev
        self.unwrapper = CountUnwrapper(wrap_bits)
        self.max_bad_samples = max_bad_samples
        self.max_speed_rad_s = max_speed_rad_s
        self.jump_margin_counts = jump_margin_counts
        self.sensor = sensor
        self._speed_counts_s = max_speed_rad_s / self.rad_per_count  # [counts/s]
        self._t_accepted = 0.0  # time of the last accepted sample [s]
        # the applied-torque bound: counts/s^2 per Nm, and of the torque limit
        per_nm = ACCEL_MARGIN / (inertia_kgm2 * self.rad_per_count) if inertia_kgm2 > 0 else 0.0
        self._acc_per_nm = per_nm
        self._torque_limit_nm = torque_limit_nm
        self._jitter_s = jitter_s
        self._ring_t = [0.0] * RING  # the last trusted samples: times [s], counts
        self._ring_c = [0] * RING
        self._ring_u = [0.0] * RING  # largest |command| acting in the tick before each [Nm]
        self._ring_i = 0
        self._ring_n = 0
        self._u_since = 0.0  # largest |command| acting since the last trusted sample [Nm]
        self.stuck_torque_nm = stuck_torque_nm
        self.stuck_margin_nm = stuck_margin_nm
        self._floor_v, self._floor_nm = stuck_floor
        self._inertia_kgm2 = inertia_kgm2
        self._moving_nm = math.inf  # what u must exceed to keep the frozen motion going [Nm]
        self.still_max_s = still_max_s
        self._frozen_since = 0.0  # since when the reading has not changed [s]
        self.stuck_s = stuck_s
        #: the stuck-sensor checks are on (set here: stuck_s and still_max_s are fixed)
        self._watch_still = stuck_s > 0.0 or still_max_s > 0.0
        self._still_since = -1.0  # since when the reading stands still under that torque [s]
        self._still_dir = 0  # the direction the arm moved in when the reading froze (0: rest)
        self._frozen = False  # the reading is the same as the last one
        self.bad_samples = 0  #: consecutive bad or missing samples right now
        self.bad_samples_total = 0
        self.rejected_samples_total = 0  #: samples rejected as implausible jumps
        self.sample = SAMPLE_GOOD  #: this tick's sample: SAMPLE_GOOD, _MISSING or _REJECTED
        self.counts = 0  #: the last accepted sample, unwrapped [counts]
        self.fault = Fault.NONE
        self.fault_reason = ""
        #: the command the shell sent last tick [Nm] (the shell keeps it here): the
        #: applied-torque bound of the window and the stuck-sensor check read it
        self.u = 0.0

    def take_sample(self, counts: int, t_s: float) -> bool:
        """Check and unwrap a raw reading taken at t_s [s]; True if it is accepted."""
        uw = self.unwrapper
        u = self.u if self.u >= 0.0 else -self.u  # last tick's command, acting from now
        if u > self._u_since:
            self._u_since = u
        if uw.primed:
            # plausibility on the raw difference, before the unwrapper's state moves; a
            # step within the margin is inside every window (the common case: no window)
            if not uw.update_within(counts, self.jump_margin_counts):
                window = self._window(t_s)
                if not uw.update_within(counts, window):
                    self._implausible(uw.rejected, window, t_s)
                    return False
        else:
            uw.update(counts)
        count = uw.count
        if self._watch_still:
            if count != self.counts:  # the reading moved: nothing is frozen
                self._frozen = False
                self._still_since = -1.0
            else:
                self._stuck(count, u, t_s)
        # keep it in the ring of the last RING trusted samples
        self._t_accepted = t_s
        i = self._ring_i
        self._ring_t[i] = t_s
        self._ring_c[i] = count
        self._ring_u[i] = self._u_since  # what acted between the previous trusted one and this
        self._ring_i = (i + 1) % RING
        if self._ring_n < RING:
            self._ring_n += 1
        self._u_since = u
        self.bad_samples = 0
        self.sample = SAMPLE_GOOD
        self.counts = count
        return True

    def _window(self, t_s: float) -> float:
        """How far the reading may be from the last trusted one at t_s [counts]."""
        dt = t_s - self._t_accepted
        window = self._speed_counts_s * dt + self.jump_margin_counts
        vb = self._speed_bound()
        if vb >= 0.0:
            reach = (
                vb * (dt + 2.0 * self._jitter_s)
                + 0.5 * self._acc_per_nm * self._u_since * dt * dt
                + self.jump_margin_counts
            )
            if reach < window:
                window = reach
        return window

    def _stuck(self, count: int, u: float, t_s: float) -> None:
        """A reading exactly still while the torque cannot let the arm stand still: a stuck
        sensor (the arm moves, or is blocked: either way not what the reading says).
        Called with a reading equal to the last one (:meth:`take_sample` clears the frozen
        state of one that moved)."""
        if not self._frozen:  # it froze now: was the arm moving, and which way?
            self._frozen = True
            self._frozen_since = self._t_accepted
            self._froze(u)
        still = self.still_max_s
        if still > 0.0 and t_s - self._frozen_since >= still:
            self.latch(
                Fault.SENSOR,
                f"{self.sensor}: no change at all for {t_s - self._frozen_since:.3g} s at "
                f"{count} counts, where noise is expected (safety.still_max_s {still:g})",
            )
            return
        if self.stuck_s <= 0.0:
            return
        cmd = self.u  # (u is |cmd|)
        pushing = self._still_dir != 0 and cmd * self._still_dir > self._moving_nm
        if not (pushing or u > self.stuck_torque_nm):
            self._still_since = -1.0
            return
        if self._still_since < 0.0:
            self._still_since = t_s
        elif t_s - self._still_since >= self.stuck_s:
            why = (
                f"u = {cmd:+.3g} Nm pushes on the motion it froze in (above the least "
                f"friction on the way to rest with the margin, {self._moving_nm:.3g} Nm)"
                if pushing
                else f"|u| >= {self.stuck_torque_nm:.3g} Nm, above any breakaway torque"
            )
            self.latch(
                Fault.SENSOR,
                f"{self.sensor}: stuck at {count} counts for {t_s - self._still_since:.3g} s "
                f"while {why}: the arm moves or is blocked, not what the reading says",
            )

    def _froze(self, u: float) -> None:
        """The reading just stopped: from the trusted samples before, the slowest the arm
        can have been moving then, and the push it would take to keep it from stopping."""
        self._still_dir = 0
        self._moving_nm = math.inf
        n = self._ring_n
        if n < 2 or not self._floor_v or self._inertia_kgm2 <= 0.0:
            return
        j = self._ring_i if n == RING else 0
        span = self._t_accepted - self._ring_t[j]
        moved = self.counts - self._ring_c[j]
        if span <= 0.0 or moved == 0:
            return
        v = (moved if moved > 0 else -moved) * self.rad_per_count / span
        # decelerating at most by the largest friction and torque, with the margin on J
        v -= ACCEL_MARGIN * (self.stuck_torque_nm + u) / self._inertia_kgm2 * span
        if v <= 0.0:
            return  # it may have been about to stop anyway
        speeds, floors = self._floor_v, self._floor_nm
        i = 0
        while i + 1 < len(speeds) and speeds[i + 1] <= v:
            i += 1
        self._still_dir = 1 if moved > 0 else -1
        self._moving_nm = floors[i] + self.stuck_margin_nm

    def _speed_bound(self) -> float:
        """A bound on |v| at the last trusted sample from the ring [counts/s]; < 0: unknown.

        Worked out only when a step leaves the margin (rare), from the ring as it stands."""
        n = self._ring_n
        if n < 2 or self._acc_per_nm <= 0.0:
            return -1.0
        j = self._ring_i if n == RING else 0  # the oldest trusted sample
        newest = (self._ring_i - 1) % RING
        span = self._ring_t[newest] - self._ring_t[j]
        sure = span - 2.0 * self._jitter_s  # the shortest the span can really have been
        if sure <= 0.5 * span or sure <= 0.0:
            return -1.0  # too short against the jitter: the speed is not known yet
        d = self._ring_c[newest] - self._ring_c[j]
        if d < 0:
            d = -d
        # the mean speed over the span (quantisation and noise: the margin at both ends),
        # and what the torque applied in the span (at most the limit) could change of it
        u_span = max(self._ring_u) if n == RING else self._torque_limit_nm  # (not all seen)
        return (d + 2.0 * self.jump_margin_counts) / sure + self._acc_per_nm * u_span * span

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
        u = self.u if self.u >= 0.0 else -self.u
        if u > self._u_since:
            self._u_since = u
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
        self._ring_n = 0
        self._ring_u = [0.0] * RING
