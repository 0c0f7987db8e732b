"""The control firmware: one ``step(counts, t)`` per tick, returning the torque command.

Per tick (docs/model.md, with the thesis' errata applied):

    counts --unwrap--> q [rad]
    observer:     qhat = z + L q           (z advanced from the last tick, exact ZOH)
    PD:           u_c  = kp (q_ref - q) - kd qhat
    compensator:  u_fc = r * g(qhat) sgn(qhat),  sgn(0) = 0
    command:      u    = clamp(u_c + u_fc, +-torque_limit)

Sign convention: positive torque accelerates q positively; counts increase with q.

Safety: a non-finite value anywhere in the chain, or |q| beyond the soft limit,
latches a fault. From that tick on the command is exactly 0.0 and ``fault_reason``
says why; only :meth:`Firmware.clear_fault` (an operator action) unlatches it.
Missing or malformed samples are tolerated ``max_bad_samples`` ticks in a row
(the last position is held); one more latches a fault.

Plausibility, on every sample and on the raw difference before the unwrapper
moves: the arm cannot move further than ``max_speed_rad_s * dt`` plus
``jump_margin_counts`` in the time dt since the last accepted sample (so the
window grows with every rejected or missing tick). A sample beyond that is
rejected like a bad sample (the last accepted position is held), never used as
motion; a jump within that window of a whole, non-zero number of revolutions
(a multi-turn counter reset, a wrong turn count) latches ``Fault.SENSOR``.

The tick reads no clock, parses no config and creates no arrays: all gains and
coefficients are resolved to attributes at construction.
"""

from __future__ import annotations

import enum
import math

from rt_ctrl.config import Config
from rt_ctrl.config import max_speed_rad_s as configured_max_speed_rad_s
from rt_ctrl.model import FrictionModel
from rt_ctrl.observer import ReducedOrderObserver
from rt_ctrl.reference import Reference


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


class Firmware:
    """Observer + PD + friction compensator + limits, stepped once per tick."""

    def __init__(
        self,
        *,
        inertia_kgm2: float,
        observer_b_nms_rad: float,
        friction: FrictionModel,
        kp: float,
        kd: float,
        L: float,
        r: float,
        counts_per_rev: int,
        wrap_bits: int,
        torque_limit_nm: float,
        soft_limit_rad: float,
        max_bad_samples: int,
        reference: Reference,
        max_speed_rad_s: float,
        jump_margin_counts: float = 16.0,
        sensor: str = "position sensor",
        observer_hold: str = "zoh",
    ) -> None:
        self.kp = kp
        self.kd = kd
        self.r = r
        self.torque_limit_nm = torque_limit_nm
        self.soft_limit_rad = soft_limit_rad
        self.max_bad_samples = max_bad_samples
        self.rad_per_count = 2.0 * math.pi / counts_per_rev
        self.friction = friction
        self._ff = friction.dry  # single-valued compensator law g(v) sgn(v), sgn(0) = 0
        self._ref = reference.value
        self.observer = ReducedOrderObserver(inertia_kgm2, observer_b_nms_rad, L, observer_hold)
        self.unwrapper = CountUnwrapper(wrap_bits)
        self.counts_per_rev = counts_per_rev
        self.max_speed_rad_s = max_speed_rad_s
        self.jump_margin_counts = jump_margin_counts
        self.sensor = sensor
        self._speed_counts_s = max_speed_rad_s / self.rad_per_count  # [counts/s]
        self._t_accepted = 0.0  # time of the last accepted sample [s]
        self._t_prev = 0.0
        self._started = False
        self.bad_samples = 0  #: consecutive bad or missing samples right now
        self.bad_samples_total = 0
        self.rejected_samples_total = 0  #: samples rejected as implausible jumps
        self.sample = SAMPLE_GOOD  #: this tick's sample: SAMPLE_GOOD, _MISSING or _REJECTED
        # Last tick's values, read by the loop's log buffer.
        self.counts = 0
        self.q = 0.0
        self.qhat = 0.0
        self.q_ref = 0.0
        self.u_c = 0.0
        self.u_fc = 0.0
        self.u = 0.0
        self.fault = Fault.NONE
        self.fault_reason = ""

    @classmethod
    def from_config(cls, cfg: Config) -> Firmware:
        """Build the firmware from a validated run configuration."""
        c = cfg.controller
        return cls(
            inertia_kgm2=cfg.model.inertia_kgm2,
            observer_b_nms_rad=cfg.model.observer_b_nms_rad,
            friction=cfg.compensator_friction(),
            kp=c.kp,
            kd=c.kd,
            L=c.L,
            r=c.r,
            counts_per_rev=cfg.encoder.counts_per_rev,
            wrap_bits=cfg.encoder.wrap_bits,
            torque_limit_nm=c.torque_limit_nm,
            soft_limit_rad=c.soft_limit_rad,
            max_bad_samples=c.max_bad_samples,
            reference=Reference(cfg.reference),
            max_speed_rad_s=configured_max_speed_rad_s(cfg),
            jump_margin_counts=float(c.jump_margin_counts),
            sensor=_sensor_name(cfg),
            observer_hold=c.observer_hold,
        )

    # ------------------------------------------------------------------ the tick

    def step(self, counts: int, t_s: float) -> float:
        """One tick on a raw encoder reading at time t_s [s]; returns the command [Nm]."""
        uw = self.unwrapper
        if uw.primed:
            # plausibility on the raw difference, before the unwrapper's state moves
            window = self._speed_counts_s * (t_s - self._t_accepted) + self.jump_margin_counts
            if not uw.update_within(counts, window):
                return self._implausible(uw.rejected, window, t_s)
        else:
            uw.update(counts)
        self._t_accepted = t_s
        self.bad_samples = 0
        self.sample = SAMPLE_GOOD
        c = self.counts = uw.count
        return self._control(c * self.rad_per_count, t_s)

    def _implausible(self, d: int, window: float, t_s: float) -> float:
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
        else:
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
        return self._control(self.q, t_s)

    def step_missing(self, t_s: float) -> float:
        """One tick without a usable sample: hold the last position, or fault if too many."""
        self.sample = SAMPLE_MISSING
        self.link_error()
        return self._control(self.q, t_s)

    def link_error(self) -> None:
        """Count a bad, missing or unsent frame; one more than tolerated in a row latches."""
        self.bad_samples += 1
        self.bad_samples_total += 1
        if self.bad_samples > self.max_bad_samples:
            self.latch(Fault.BAD_SAMPLES, f"{self.bad_samples} bad or missing frames in a row")

    def _control(self, q: float, t_s: float) -> float:
        obs = self.observer
        if self._started:
            obs.propagate(self.q, self.u_c, t_s - self._t_prev, q)
        else:
            obs.reset(q)
            self._started = True
        self._t_prev = t_s
        qhat = obs.estimate(q)
        q_ref = self._ref(t_s)
        u_c = self.kp * (q_ref - q) - self.kd * qhat
        u_fc = self.r * self._ff(qhat)
        u = u_c + u_fc
        lim = self.torque_limit_nm
        u = lim if u > lim else (-lim if u < -lim else u)
        self.q = q
        self.qhat = qhat
        self.q_ref = q_ref
        self.u_c = u_c
        self.u_fc = u_fc
        if self.fault:
            self.u = 0.0
            return 0.0
        if not math.isfinite(u):
            # a NaN passes through the clamp unchanged, so checking u covers the chain
            self.latch(Fault.NON_FINITE, f"non-finite value at t={t_s:.4f} s (u={u!r})")
            return 0.0
        if abs(q) > self.soft_limit_rad:
            self.latch(
                Fault.SOFT_LIMIT,
                f"|q|={abs(q):.4f} rad beyond soft limit {self.soft_limit_rad:g} rad",
            )
            return 0.0
        self.u = u
        return u

    # ------------------------------------------------------------------ safety

    def latch(self, fault: Fault, reason: str) -> None:
        """Latch a fault: from now on every tick commands 0.0 Nm. The first reason is kept."""
        if self.fault == Fault.NONE:
            self.fault = fault
            self.fault_reason = reason
        self.u = 0.0

    def clear_fault(self) -> None:
        """Operator action: unlatch the fault (the cause must be gone).

        The observer restarts from the next sample (assumed at rest), since its
        state may hold whatever caused the fault.
        """
        self.fault = Fault.NONE
        self.fault_reason = ""
        self.bad_samples = 0
        self._started = False
        # the next sample is read as absolute again: after a multi-turn fault the
        # old turn count is the one thing that cannot be trusted
        self.unwrapper.primed = False
        self.u_c = 0.0


def _sensor_name(cfg: Config) -> str:
    """What the position comes from, for fault reasons."""
    d = cfg.driver
    if d.kind == "sim":
        return "encoder of the in-process rig"
    if d.position_source == "encoder":
        return f"serial encoder {d.encoder.port or '(in-process line)'}"
    return f"drive node {d.node_id} position 0x6064"
