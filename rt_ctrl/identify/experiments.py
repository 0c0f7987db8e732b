"""The identification experiments, each a state machine over the shared tick of
:class:`~rt_ctrl.identify.experiment.Experiment`: breakaway (torque ramps from rest),
constant velocity (the friction curve), inertia (a multisine) and presliding (a torque
sinusoid below breakaway). :data:`EXPERIMENT_CLASSES` names them for the plan.
"""

from __future__ import annotations

import enum
import math
from typing import ClassVar

from rt_ctrl.config import Config
from rt_ctrl.control.safety import Fault
from rt_ctrl.identify.experiment import Experiment, Phase
from rt_ctrl.identify.plan import Plan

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
