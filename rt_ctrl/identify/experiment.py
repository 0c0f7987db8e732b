"""The identification experiments' shared tick: a control law behind the firmware's safety shell.

The experiments themselves (breakaway, constant velocity, inertia, presliding) are in
:mod:`rt_ctrl.identify.experiments`.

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
