"""The identification experiments as control laws behind the firmware's safety shell.

Each experiment is a law (:mod:`rt_ctrl.control.law`) run by the same loop and the
same shell as the firmware (:class:`rt_ctrl.control.firmware.Firmware`: sample
plausibility, bad samples, the fault latch, the torque clamp, the soft limit). It
generates its own set-point (``own_reference``: the record's q_ref is the
experiment's) and records the law signals ``qhat_rad_s``, ``u_c_nm`` (the velocity
loop's feedback) and ``u_fc_nm`` (the planned part). Per tick:

    velocity observer: qhat, the firmware's reduced-order observer with b = 0 and no
        torque input (first-order hold, exact): qhat' = L (q' - qhat), an unbiased
        filtered derivative. No friction model enters it: that is what is measured.
    limits:  |q - q_start| > travel, |q| > soft limit, |qhat| > speed -> latched fault
    command: the experiment's state machine gives the feedback part u_c and the
        planned part u_fc (ramp, feed-forward, multisine); u = u_c + u_fc, clamped.

Sign convention as the firmware's: positive torque accelerates q positively.
The velocity loop is u_c = kx (q_ref - q) + kv (v_ref - qhat), q_ref the integral
of v_ref (kept as a position, so the arm's mean velocity is v_ref exactly).

An experiment ends itself by latching ``Fault.STOPPED`` with :data:`END_OF_PLAN`
(the loop's one early exit, which commands zero torque and disables the drive);
:attr:`Experiment.finished` tells that apart from a limit, a fault or Ctrl-C.
``phase`` and ``segment`` (ints) say where the plan is; the runner turns their
changes into record events and progress lines, outside the tick.
"""

from __future__ import annotations

import enum
import math
from typing import Any, ClassVar

from rt_ctrl.config import Config
from rt_ctrl.control.law import Latch, Signal
from rt_ctrl.control.observer import ReducedOrderObserver
from rt_ctrl.control.safety import Fault
from rt_ctrl.friction.stribeck import Stribeck
from rt_ctrl.identify.plan import Plan

END_OF_PLAN = "identify: end of the experiment's plan"


class Phase(enum.IntEnum):
    """What an experiment does now; logged as the ``phase`` of a record event."""

    START = 0
    MOVE = 1  #: velocity loop to the next ramp position
    SETTLE = 2  #: zero torque, the arm comes to rest
    RAMP = 3  #: torque ramp from rest
    RELEASE = 4  #: zero torque after a breakaway
    SPEED = 5  #: velocity loop at one constant velocity
    EXCITE = 6  #: multisine around an offset velocity
    HOLD = 7  #: velocity loop holds the position (end of plan)
    DONE = 8
    SINE = 9  #: torque sinusoid at rest, below breakaway (presliding)


def _ignore_latch(fault: Fault, reason: str) -> None:
    """Before the shell attaches its latch (an experiment stepped on its own, in tests)."""


class Experiment:
    """The shared tick of the experiments: the velocity observer, their limits, the loop.

    A control law (:class:`~rt_ctrl.control.law.ControlLaw`) with its own set-point;
    the safety shell takes the samples and clamps and latches as it does for the
    firmware's law."""

    name: ClassVar[str] = "experiment"
    summary: ClassVar[str] = "an identification experiment (rt-ctrl identify)"
    Params: ClassVar[type | None] = None
    uses: ClassVar[tuple[str, ...]] = ("model.inertia_kgm2", "model.positive", "model.negative")
    signals: ClassVar[tuple[Signal, ...]] = (
        Signal("qhat_rad_s", "velocity estimate (b = 0, no torque input) [rad/s]", "qhat"),
        Signal("u_c_nm", "the experiment's velocity-loop feedback [Nm]", "u_c"),
        Signal("u_fc_nm", "the experiment's planned torque (ramp, feed-forward) [Nm]", "u_fc"),
    )
    #: the set-point is the experiment's (the record's q_ref), not the configured one
    own_reference: ClassVar[bool] = True
    #: its ramps push until the arm breaks away: the shell's stuck-sensor check is off
    seeks_breakaway: ClassVar[bool] = True

    def __init__(self, cfg: Config, plan: Plan, period_s: float) -> None:
        c = cfg.controller
        self.plan = plan
        self.period_s = period_s
        self._counts_per_rad = cfg.encoder.counts_per_rev / (2.0 * math.pi)
        J = cfg.model.inertia_kgm2
        lp = plan.loop
        self.observer = ReducedOrderObserver(J, 0.0, lp.observer_gain_per_s, "foh")
        w = lp.bandwidth_rad_s
        self.kx = J * w * w
        self.kv = 2.0 * lp.damping * J * w + lp.extra_damping_nms_rad
        self.accel = lp.accel_rad_s2
        self.v_ref = 0.0  #: velocity reference of the loop [rad/s]
        self.v_target = 0.0
        self._t_ref = 0.0
        self.prior = Stribeck(cfg.model.positive.to_branch(), cfg.model.negative.to_branch())
        self._ff_share = lp.feedforward
        lim = plan.limits
        self.torque_limit_nm = min(lim.torque_nm, c.torque_limit_nm)
        self.speed_limit = lim.speed_rad_s
        self.travel_limit = lim.travel_rad
        self.soft_limit_rad = c.soft_limit_rad
        self.saturated_ticks = 0  #: ticks whose command was clamped at the torque limit
        self.finished = False
        self.phase = Phase.START
        self.segment = 0
        self.q_start = 0.0
        self._latch: Latch = _ignore_latch
        self.stopped = False  #: the experiment latched a fault itself (a limit, the end)
        # Last tick's values, for the record and the state machines.
        self.counts = 0  #: the position as the shell's unwrapped count [counts]
        self._q = 0.0
        self.qhat = 0.0
        self.q_ref = 0.0
        self.u_c = 0.0
        self.u_fc = 0.0
        self.u = 0.0  #: the last command returned [Nm]

    @classmethod
    def build(cls, cfg: Config, params: Any) -> Experiment:
        """Not from a configuration alone: ``EXPERIMENT_CLASSES[name](cfg, plan, period_s)``."""
        raise TypeError(f"the {cls.name} experiment is built with its plan, not by controller.law")

    def attach(self, latch: Latch) -> None:
        """The shell's latch: an experiment ends or stops itself through it."""
        self._latch = latch

    def latch(self, fault: Fault, reason: str) -> None:
        self.stopped = True
        self.u = 0.0
        self._latch(fault, reason)

    # ------------------------------------------------------------------ the law

    def reset(self, q_rad: float, t_s: float) -> None:
        self.observer.reset(q_rad)
        self._q = q_rad
        self.q_start = q_rad
        self.q_ref = q_rad
        self._begin(q_rad, t_s)

    def _beyond(self, what: str, value: float, key: str, limit: float, unit: str) -> float:
        """Latch SOFT_LIMIT for ``what`` = ``value`` past the ``key`` limit; command 0."""
        self.latch(
            Fault.SOFT_LIMIT,
            f"{self.name}: {what} = {value:.3f} {unit} beyond {key} = {limit:g} {unit}",
        )
        return 0.0

    def update(self, q_rad: float, q_ref_rad: float, t_s: float, dt_s: float) -> float:
        """The tick: ``q_ref_rad`` (the configured reference) is not used."""
        q = q_rad
        obs = self.observer
        if dt_s > 0.0:
            obs.propagate(self._q, 0.0, dt_s, q)
        qhat = obs.estimate(q)
        self._q = q
        self.qhat = qhat
        self.counts = round(q * self._counts_per_rad)
        if self.stopped:
            return 0.0
        # the checks inline (plain comparisons each tick), the words only on a stop
        if abs(q - self.q_start) > self.travel_limit:
            return self._beyond(
                "travel |q - q_start|", abs(q - self.q_start), "limits.travel_rad",
                self.travel_limit, "rad",
            )  # fmt: skip
        if abs(q) > self.soft_limit_rad:
            return self._beyond(
                "|q|", abs(q), "controller.soft_limit_rad", self.soft_limit_rad, "rad"
            )
        if abs(qhat) > self.speed_limit:
            return self._beyond(
                "speed |qhat|", abs(qhat), "limits.speed_rad_s", self.speed_limit, "rad/s"
            )
        u_c, u_fc = self._command(q, qhat, t_s)
        if self.finished:
            self.u_c = self.u_fc = 0.0
            self.latch(Fault.STOPPED, END_OF_PLAN)
            return 0.0
        if self.stopped:  # the state machine latched (a ramp at the torque limit)
            return 0.0
        u = u_c + u_fc
        lim = self.torque_limit_nm
        if u > lim or u < -lim:
            u = lim if u > lim else -lim
            self.saturated_ticks += 1
        self.u_c = u_c
        self.u_fc = u_fc
        self.u = u
        return u

    # ------------------------------------------------------------------ helpers

    def loop(self, q: float, qhat: float, q_ref: float, v_ref: float) -> float:
        """The velocity loop's feedback torque [Nm] toward (q_ref, v_ref)."""
        return self.kx * (q_ref - q) + self.kv * (v_ref - qhat)

    def feedforward(self, v_ref: float) -> float:
        """The prior model's friction at v_ref [Nm] (dry + viscous), times the plan's share."""
        if v_ref == 0.0:
            return 0.0
        b = self.prior.branch(v_ref).b_nms_rad
        return self._ff_share * (self.prior.dry(v_ref) + b * v_ref)

    def start_profile(self, t_s: float, v_target: float) -> None:
        """Start the velocity profile at rest at q_ref, heading for v_target [rad/s]."""
        self._t_ref = t_s
        self.v_ref = 0.0
        self.v_target = v_target

    def profile(self, t_s: float) -> float:
        """Advance v_ref toward v_target at the acceleration limit and q_ref by its integral."""
        dt = t_s - self._t_ref
        self._t_ref = t_s
        v0 = self.v_ref
        dv = self.accel * dt
        d = self.v_target - v0
        v1 = self.v_target if -dv <= d <= dv else (v0 + dv if d > 0.0 else v0 - dv)
        self.q_ref += 0.5 * (v0 + v1) * dt  # exact but for the step where v_ref arrives
        self.v_ref = v1
        return v1

    def enter(self, phase: Phase, t_s: float) -> None:
        self.phase = phase
        self._t_phase = t_s

    # ------------------------------------------------------------------ for subclasses

    def _begin(self, q: float, t_s: float) -> None:
        """First tick: q is the start position."""

    def _command(self, q: float, qhat: float, t_s: float) -> tuple[float, float]:
        """(u_c, u_fc) [Nm] for this tick; set ``finished`` at the end of the plan."""
        raise NotImplementedError

    def duration_bound_s(self) -> float:
        """Control time the plan can take at most [s] (the loop's run length)."""
        raise NotImplementedError

    def progress_line(self, last_phase: int, last_segment: int) -> str:
        """The line for the step just entered ("" if none); called outside the tick."""
        return ""


# --------------------------------------------------------------------------- breakaway


class Ev(enum.IntEnum):
    """Events of the breakaway state machine."""

    TIMEOUT = 0  #: the phase's time is up
    MOVED = 1  #: motion confirmed on the encoder


#: The breakaway state machine: (phase, event) -> next phase. RELEASE then goes to
#: MOVE when the next ramp is elsewhere, SETTLE when it is here, DONE after the last.
BREAKAWAY_TABLE: dict[tuple[Phase, Ev], Phase] = {
    (Phase.MOVE, Ev.TIMEOUT): Phase.SETTLE,
    (Phase.SETTLE, Ev.TIMEOUT): Phase.RAMP,
    (Phase.RAMP, Ev.MOVED): Phase.RELEASE,
    (Phase.RELEASE, Ev.TIMEOUT): Phase.MOVE,  # resolved by _after_release
}


def breakaway_ramps(plan: Plan) -> list[tuple[float, float]]:
    """(position from the start [rad], direction +-1) of every ramp, in order."""
    b = plan.breakaway
    return [(p, d) for p in b.positions_rad for _ in range(b.repeats) for d in (1.0, -1.0)]


class Breakaway(Experiment):
    """Slow torque ramps from rest; the onset of motion on the encoder ends each ramp.

    Ramps: for each position, ``repeats`` times a positive then a negative ramp. Each
    starts at ``start_fraction`` of the prior Fs, rises at ``rate_nm_s`` to a knee at
    ``knee_fraction`` of the breakaway torque expected (the prior Fs for the first
    ramp of a direction, then the lowest seen), then at ``slow_rate_nm_s``: the onset
    is measured on the slow part, whose rate sets the detection's torque error.
    ``segment`` is the ramp's index. A ramp that reaches the torque limit without
    motion latches SOFT_LIMIT.
    """

    name: ClassVar[str] = "breakaway"

    def __init__(self, cfg: Config, plan: Plan, period_s: float) -> None:
        super().__init__(cfg, plan, period_s)
        b = plan.breakaway
        self.bp = b
        self.ramps = breakaway_ramps(plan)
        self._start_nm = [b.start_fraction * self.prior.branch(d).fs_nm for _, d in self.ramps]
        #: expected breakaway torque per direction: the prior Fs, then the lowest seen
        self._expect = {1.0: self.prior.positive.fs_nm, -1.0: self.prior.negative.fs_nm}
        self._seen: dict[float, float] = {}
        self._knee = 0.0
        self._t_knee = 0.0
        self._t_phase = 0.0
        self._c0 = 0
        self._n_beyond = 0
        self._move_from = 0.0
        self._move_to = 0.0
        self._move_s = 0.0
        self.last_breakaway_nm = math.nan  #: |u| when the last ramp ended (progress only)

    def duration_bound_s(self) -> float:
        b = self.bp
        ramp_s = max(self.torque_limit_nm - s for s in self._start_nm) / b.slow_rate_nm_s
        moves = sum(
            abs(p1 - p0) for p0, p1 in zip((0.0, *b.positions_rad), b.positions_rad, strict=False)
        )
        n = len(self.ramps)
        return (
            n * (b.settle_s + ramp_s + b.release_s)
            + moves / b.move_speed_rad_s
            + len(b.positions_rad) * (2 * b.settle_s + 1.0)
            + 1.0
        )

    def progress_line(self, last_phase: int, last_segment: int) -> str:
        if last_phase != Phase.RAMP:
            return ""
        pos, d = self.ramps[last_segment]
        return (
            f"breakaway  ramp {last_segment + 1}/{len(self.ramps)} ({'+' if d > 0 else '-'}, "
            f"at {pos:+.2f} rad): moved at {self.last_breakaway_nm:.4f} Nm"
        )

    def _begin(self, q: float, t_s: float) -> None:
        self.segment = 0
        self._start_move(q, t_s)

    def _start_move(self, q_from: float, t_s: float) -> None:
        self._move_from = q_from
        self._move_to = self.q_start + self.ramps[self.segment][0]
        self._move_s = abs(self._move_to - self._move_from) / self.bp.move_speed_rad_s
        self.enter(Phase.MOVE, t_s)

    def _fire(self, ev: Ev, t_s: float) -> None:
        nxt = BREAKAWAY_TABLE[(self.phase, ev)]
        if self.phase == Phase.RELEASE:
            self.segment += 1
            if self.segment == len(self.ramps):
                self.enter(Phase.DONE, t_s)
                self.finished = True
                return
            if self.ramps[self.segment][0] != self.ramps[self.segment - 1][0]:
                self._start_move(self.q_ref, t_s)
                return
            nxt = Phase.SETTLE
        if nxt == Phase.RAMP:
            self._c0 = self.counts
            self._n_beyond = 0
            d = self.ramps[self.segment][1]
            start = self._start_nm[self.segment]
            self._knee = max(start, self.bp.knee_fraction * self._seen.get(d, self._expect[d]))
            self._t_knee = (self._knee - start) / self.bp.rate_nm_s
        self.enter(nxt, t_s)

    def _command(self, q: float, qhat: float, t_s: float) -> tuple[float, float]:
        ph = self.phase
        dt = t_s - self._t_phase
        b = self.bp
        if ph == Phase.MOVE:
            if dt >= self._move_s + b.settle_s:
                self._fire(Ev.TIMEOUT, t_s)
                return 0.0, 0.0
            frac = min(1.0, dt / self._move_s) if self._move_s > 0.0 else 1.0
            self.q_ref = self._move_from + frac * (self._move_to - self._move_from)
            v_ref = (
                0.0
                if frac >= 1.0
                else math.copysign(b.move_speed_rad_s, self._move_to - self._move_from)
            )
            return self.loop(q, qhat, self.q_ref, v_ref), self.feedforward(v_ref)
        if ph == Phase.SETTLE:
            self.q_ref = q
            if dt >= b.settle_s:
                self._fire(Ev.TIMEOUT, t_s)
            return 0.0, 0.0
        if ph == Phase.RAMP:
            d = self.ramps[self.segment][1]
            if d * (self.counts - self._c0) >= b.detect_counts:
                self._n_beyond += 1
                if self._n_beyond >= b.confirm_ticks:
                    self.last_breakaway_nm = abs(self.u)
                    self._seen[d] = min(abs(self.u), self._seen.get(d, math.inf))
                    self._fire(Ev.MOVED, t_s)
                    return 0.0, 0.0
            else:
                self._n_beyond = 0
            if dt <= self._t_knee:
                mag = self._start_nm[self.segment] + b.rate_nm_s * dt
            else:
                mag = self._knee + b.slow_rate_nm_s * (dt - self._t_knee)
            if mag >= self.torque_limit_nm:
                self.latch(
                    Fault.SOFT_LIMIT,
                    f"breakaway: no motion up to the torque limit "
                    f"{self.torque_limit_nm:g} Nm (ramp {self.segment + 1}, direction "
                    f"{'+' if d > 0 else '-'}): is the arm blocked, or is "
                    f"limits.torque_nm too low?",
                )
                return 0.0, 0.0
            return 0.0, d * mag
        if ph == Phase.RELEASE:
            self.q_ref = q
            if dt >= b.release_s:
                self._fire(Ev.TIMEOUT, t_s)
                if self.phase == Phase.MOVE:
                    return self._command(q, qhat, t_s)
            return 0.0, 0.0
        return 0.0, 0.0


# --------------------------------------------------------------------------- velocity


def segment_travel_s(plan: Plan, speed: float, longest_s: float) -> float:
    """A segment's length at ``speed``: longest_s, or less if the travel would exceed."""
    share = plan.velocity.travel_fraction * plan.limits.travel_rad
    return min(longest_s, share / speed)


class ConstantVelocity(Experiment):
    """The velocity loop holds each speed of the plan, +v then -v, ascending speeds.

    ``segment`` 2 i is +v_i, 2 i + 1 is -v_i. v_ref changes between segments at the
    loop's acceleration limit; after that and ``settle_s`` more, the rest of the
    segment is where the fit takes the mean torque (:func:`velocity_windows`).
    """

    name: ClassVar[str] = "velocity"

    def __init__(self, cfg: Config, plan: Plan, period_s: float) -> None:
        super().__init__(cfg, plan, period_s)
        self.vp = plan.velocity
        self.segments = velocity_segments(plan)
        self._t_seg = 0.0

    def duration_bound_s(self) -> float:
        end = sum(dur for _, dur in self.segments)
        return end + self.vp.end_hold_s + self.plan.velocity.v_max_rad_s / self.accel + 1.0

    def progress_line(self, last_phase: int, last_segment: int) -> str:
        if self.phase != Phase.SPEED:
            return ""
        v = self.segments[self.segment][0]
        return f"velocity   segment {self.segment + 1}/{len(self.segments)}: {v:+.4f} rad/s"

    def _begin(self, q: float, t_s: float) -> None:
        self.segment = 0
        self._t_seg = t_s
        self.start_profile(t_s, self.segments[0][0])
        self.enter(Phase.SPEED, t_s)

    def _command(self, q: float, qhat: float, t_s: float) -> tuple[float, float]:
        if self.phase == Phase.SPEED:
            dur = self.segments[self.segment][1]
            if t_s - self._t_seg >= dur - 0.5 * self.period_s:
                self._t_seg = t_s
                self.segment += 1
                if self.segment == len(self.segments):
                    self.v_target = 0.0
                    self.enter(Phase.HOLD, t_s)
                else:
                    self.v_target = self.segments[self.segment][0]
        elif t_s - self._t_seg >= self.vp.end_hold_s + abs(self.v_ref) / self.accel:
            self.finished = True
        v = self.profile(t_s)
        return self.loop(q, qhat, self.q_ref, v), self.feedforward(v)


def velocity_segments(plan: Plan) -> list[tuple[float, float]]:
    """(v_ref [rad/s], duration [s]) of every constant-velocity segment, in order."""
    out: list[tuple[float, float]] = []
    for v in plan.speeds_rad_s():
        dur = segment_travel_s(plan, v, plan.velocity.segment_s)
        out += [(v, dur), (-v, dur)]
    return out


def velocity_windows(plan: Plan) -> list[tuple[float, float, float]]:
    """(v_ref, start, end) [rad/s, s, s] of each segment's averaging window, from its start.

    The window starts once v_ref has reached the segment's speed (acceleration
    limit) and ``settle_s`` more have passed.
    """
    out = []
    v_prev = 0.0
    for v, dur in velocity_segments(plan):
        start = abs(v - v_prev) / plan.loop.accel_rad_s2 + plan.velocity.settle_s
        out.append((v, start, dur))
        v_prev = v
    return out


# --------------------------------------------------------------------------- inertia


def multisine_phases(harmonics: tuple[int, ...]) -> tuple[float, ...]:
    """Schroeder phases (a low crest factor): phi_k = -pi k (k - 1) / n for line k of n."""
    n = len(harmonics)
    return tuple(-math.pi * i * (i - 1) / n for i in range(1, n + 1))


class Inertia(Experiment):
    """A multisine torque on top of a soft velocity loop at +-offset, segments alternating.

    The multisine restarts at each segment's first tick, so every period of every
    segment has the same excitation phase (the fit averages spectra over them).
    """

    name: ClassVar[str] = "inertia"

    def __init__(self, cfg: Config, plan: Plan, period_s: float) -> None:
        super().__init__(cfg, plan, period_s)
        ip = plan.inertia
        self.ip = ip
        # A soft loop: it holds the mean velocity but lets the multisine through (a stiff
        # one would cancel the low lines, leaving the loop's noise in u there). No extra
        # damping: at the offset velocity the friction's slope is that of b.
        w = ip.loop_bandwidth_rad_s
        J = cfg.model.inertia_kgm2
        self.kx = J * w * w
        self.kv = 2.0 * ip.loop_damping * J * w
        self.n_periods = ip.periods_per_segment(plan.limits.travel_rad)
        self.segment_s = self.n_periods * ip.period_s
        self._w = tuple(2.0 * math.pi * k / ip.period_s for k in ip.harmonics)
        self._phi = multisine_phases(ip.harmonics)
        self._t_seg = 0.0

    def duration_bound_s(self) -> float:
        return (
            self.ip.segments * self.segment_s
            + self.ip.end_hold_s
            + self.ip.offset_rad_s / self.accel
            + 1.0
        )

    def direction(self, segment: int) -> float:
        return 1.0 if segment % 2 == 0 else -1.0

    def excitation(self, tau_s: float) -> float:
        """The multisine [Nm] at time tau_s [s] from the segment's start."""
        a = self.ip.amplitude_nm
        s = 0.0
        for w, p in zip(self._w, self._phi, strict=True):
            s += math.sin(w * tau_s + p)
        return a * s

    def progress_line(self, last_phase: int, last_segment: int) -> str:
        if self.phase != Phase.EXCITE:
            return ""
        v = self.ip.offset_rad_s * self.direction(self.segment)
        return (
            f"inertia    segment {self.segment + 1}/{self.ip.segments}: multisine at {v:+.2f} rad/s"
        )

    def _begin(self, q: float, t_s: float) -> None:
        self.segment = 0
        self._t_seg = t_s
        self.start_profile(t_s, self.ip.offset_rad_s * self.direction(0))
        self.enter(Phase.EXCITE, t_s)

    def _command(self, q: float, qhat: float, t_s: float) -> tuple[float, float]:
        if self.phase == Phase.EXCITE:
            if t_s - self._t_seg >= self.segment_s - 0.5 * self.period_s:
                self._t_seg = t_s
                self.segment += 1
                if self.segment == self.ip.segments:
                    self.v_target = 0.0
                    self.enter(Phase.HOLD, t_s)
                else:
                    self.v_target = self.ip.offset_rad_s * self.direction(self.segment)
        elif t_s - self._t_seg >= self.ip.end_hold_s + abs(self.v_ref) / self.accel:
            self.finished = True
        v = self.profile(t_s)
        u_fc = self.feedforward(v)
        if self.phase == Phase.EXCITE:
            u_fc += self.excitation(t_s - self._t_seg)
        return self.loop(q, qhat, self.q_ref, v), u_fc


# --------------------------------------------------------------------------- presliding


class Presliding(Experiment):
    """A slow torque sinusoid from rest, well below breakaway: the arm's presliding.

    SETTLE (zero torque, ``settle_s``: the rest level and noise), SINE (u = A sin(2 pi f
    tau) for ``periods`` periods, A = ``amplitude_fraction`` x the prior's smaller Fs),
    RELEASE (zero torque, ``release_s``), done. Open loop: no feedback holds the arm,
    the friction alone does (a static law's arm does not move at all). Motion beyond
    ``max_motion_rad`` (at least 3 counts) from the rest means the arm broke away (the
    amplitude is above its breakaway torque): the run ends at zero torque with
    SOFT_LIMIT and says so.
    """

    name: ClassVar[str] = "presliding"

    def __init__(self, cfg: Config, plan: Plan, period_s: float) -> None:
        super().__init__(cfg, plan, period_s)
        self.pp = plan.presliding
        fs = min(self.prior.positive.fs_nm, self.prior.negative.fs_nm)
        #: the sinusoid's amplitude [Nm]
        self.amplitude_nm = min(self.pp.amplitude_fraction * fs, self.torque_limit_nm)
        self._w = 2.0 * math.pi * self.pp.frequency_hz
        self.sine_s = self.pp.periods / self.pp.frequency_hz
        self._t_phase = 0.0
        self._c0 = 0
        self.max_moved_counts = 0  #: the largest |counts - rest| under the sinusoid
        #: motion from the rest that says the arm broke away [counts]
        self.limit_counts = max(self.pp.max_motion_rad * self._counts_per_rad, 3.0)

    def duration_bound_s(self) -> float:
        return self.pp.settle_s + self.sine_s + self.pp.release_s + 1.0

    def progress_line(self, last_phase: int, last_segment: int) -> str:
        if self.phase != Phase.SINE:
            return ""
        return (
            f"presliding sinusoid of {self.amplitude_nm:.4f} Nm at {self.pp.frequency_hz:g} Hz, "
            f"{self.pp.periods} periods"
        )

    def _begin(self, q: float, t_s: float) -> None:
        self.enter(Phase.SETTLE, t_s)

    def _command(self, q: float, qhat: float, t_s: float) -> tuple[float, float]:
        dt = t_s - self._t_phase
        pp = self.pp
        if self.phase == Phase.SETTLE:
            if dt >= pp.settle_s - 0.5 * self.period_s:
                self._c0 = self.counts
                self.enter(Phase.SINE, t_s)
                return 0.0, 0.0  # sin(0)
            return 0.0, 0.0
        if self.phase == Phase.SINE:
            moved = abs(self.counts - self._c0)
            if moved > self.max_moved_counts:
                self.max_moved_counts = moved
            if moved > self.limit_counts:
                self.latch(
                    Fault.SOFT_LIMIT,
                    f"presliding: the arm moved {moved} counts under the sinusoid of "
                    f"{self.amplitude_nm:.4g} Nm (beyond presliding.max_motion_rad = "
                    f"{pp.max_motion_rad:g} rad, {self.limit_counts:.0f} counts): it broke "
                    f"away, its breakaway torque is below the amplitude: lower "
                    f"presliding.amplitude_fraction",
                )
                return 0.0, 0.0
            if dt >= self.sine_s - 0.5 * self.period_s:
                self.enter(Phase.RELEASE, t_s)
                return 0.0, 0.0
            return 0.0, self.amplitude_nm * math.sin(self._w * dt)
        if self.phase == Phase.RELEASE and dt >= pp.release_s:
            self.enter(Phase.DONE, t_s)
            self.finished = True
        return 0.0, 0.0


EXPERIMENT_CLASSES: dict[str, type[Experiment]] = {
    "breakaway": Breakaway,
    "presliding": Presliding,
    "velocity": ConstantVelocity,
    "inertia": Inertia,
}
