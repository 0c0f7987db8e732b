"""``pid``: PID with back-calculation anti-windup, no friction model.

The high-gain answer to friction of the seed's survey (ch. 3): integral action
pushes until the arm breaks away, whatever its friction. Per tick, e = q_ref - q:

    u_unsat = kp e + I - kd qhat                qhat = L s / (s + L) q  (no model)
    u       = clamp(u_unsat, +-torque_limit)
    I      += h (ki e + (u - u_unsat) / aw_time)  (back-calculation, Astrom & Hagglund,
                                                   Advanced PID Control, 2006, 3.5;
                                                   none with ki = 0: PD alone)

The derivative acts on the measured motion (as the seed's PD), so a set-point
change kicks nothing. The velocity estimate is the model-free filter of
:mod:`rt_ctrl.control.motion` (a PID has no friction model to cancel, so the
compensated-model observer would misread stiction as motion).

Theory it meets: with static friction above the Coulomb level (Fs > Fc) a PID
position loop hunts, i.e. ends in a stick-slip limit cycle about the set-point, for
every stabilising kp, ki, kd (Armstrong-Helouvry and Amin, Automatica 32(5), 1996):
the integrator must wind up to Fs to break the arm away, the friction then drops to
Fc and the wound-up integrator carries the arm past the target, where it sticks
again. ``pid_reset`` resets the integrator to break that cycle.

Default gains (docs/strategies.md, tools/tune_strategies.py): the linear part placed at
a triple pole -w on the model, J s^3 + (b + kd) s^2 + kp s + ki = J (s + w)^3, on the
thesis arm (J = 0.026, b = 0.081): kp = 3 J w^2, ki = J w^3, kd = 3 J w - b. The search
over w = 5 ... 30 rad/s kept improving with w; w = 25 rad/s is the fastest the velocity
filter allows by the rule w <= L / 3 (its pole at L = 80 /s three times faster than the
loop): kp = 48.75, ki = 406.25, kd = 1.869. The anti-windup time follows Astrom and
Hagglund's rule aw_time = sqrt(Ti Td) = sqrt(kd / ki) = 0.07 s.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from rt_ctrl.config import Config
from rt_ctrl.control.law import Signal
from rt_ctrl.control.laws.pd_fc import QHAT
from rt_ctrl.control.motion import velocity_filter
from rt_ctrl.params import spec

#: the shared keys a PID-type law reads (its gains are its own)
PID_KEYS = ("controller.L", "controller.observer_hold", "controller.torque_limit_nm")

U_I = Signal("u_i_nm", "integral action I [Nm]", "u_i")


@dataclass(frozen=True)
class PidParams:
    """Section ``controller.pid``."""

    kp: float = spec(48.75, "proportional gain [Nm/rad]", ge=0.0, le=1e4)
    ki: float = spec(406.25, "integral gain [Nm/(rad s)]", ge=0.0, le=1e5)
    kd: float = spec(1.869, "derivative gain on the velocity estimate [Nm s/rad]", ge=0.0, le=1e3)
    aw_time_s: float = spec(
        0.07, "anti-windup tracking time: the integrator follows the clamp within it [s]",
        gt=0.0, le=100.0,
    )  # fmt: skip


class PidCore:
    """The PID arithmetic shared by the PID-type laws (pid, pid_reset, fuzzy_pi)."""

    def __init__(
        self, kp: float, ki: float, kd: float, aw_time_s: float, L: float, hold: str, limit: float
    ) -> None:
        self.kp = kp
        self.ki = ki
        self.kd = kd
        # no integrator (ki = 0: PD alone) has nothing to wind up or back-calculate
        self._aw = 1.0 / aw_time_s if ki > 0.0 else 0.0
        self._limit = limit
        self.velocity = velocity_filter(L, hold)
        self._q = 0.0
        self.qhat = 0.0
        self.u_i = 0.0

    def reset(self, q_rad: float) -> None:
        self.velocity.reset(q_rad)
        self._q = q_rad
        self.qhat = 0.0
        self.u_i = 0.0

    def estimate(self, q_rad: float, dt_s: float) -> float:
        """Advance the velocity filter to this tick; qhat [rad/s]."""
        vel = self.velocity
        if dt_s > 0.0:
            vel.propagate(self._q, 0.0, dt_s, q_rad)
        self._q = q_rad
        qhat = vel.estimate(q_rad)
        self.qhat = qhat
        return qhat

    def command(self, e: float, qhat: float, dt_s: float, kp: float, ki: float) -> float:
        """u with gains kp, ki this tick; the integrator advanced over dt_s [s]."""
        u_unsat = kp * e + self.u_i - self.kd * qhat
        lim = self._limit
        u = lim if u_unsat > lim else (-lim if u_unsat < -lim else u_unsat)
        self.u_i += dt_s * (ki * e + (u - u_unsat) * self._aw)
        return u


class Pid:
    """PID with anti-windup on a model-free velocity estimate; see the module docstring."""

    name: ClassVar[str] = "pid"
    summary: ClassVar[str] = (
        "PID with back-calculation anti-windup, no friction model (hunts on a Stribeck arm: "
        "Armstrong-Helouvry and Amin 1996)"
    )
    Params: ClassVar[type | None] = PidParams
    uses: ClassVar[tuple[str, ...]] = PID_KEYS
    signals: ClassVar[tuple[Signal, ...]] = (QHAT, U_I)

    def __init__(self, core: PidCore) -> None:
        self.core = core
        self.qhat = 0.0
        self.u_i = 0.0

    @classmethod
    def build(cls, cfg: Config, params: Any) -> Pid:
        p = params if params is not None else PidParams()
        return cls(pid_core(cfg, p))

    def reset(self, q_rad: float, t_s: float) -> None:
        self.core.reset(q_rad)
        self.u_i = 0.0

    def update(self, q_rad: float, q_ref_rad: float, t_s: float, dt_s: float) -> float:
        c = self.core
        qhat = c.estimate(q_rad, dt_s)
        u = c.command(q_ref_rad - q_rad, qhat, dt_s, c.kp, c.ki)
        self.qhat = qhat
        self.u_i = c.u_i
        return u


def pid_core(cfg: Config, p: Any) -> PidCore:
    """The PID core of a law's ``kp``, ``ki``, ``kd``, ``aw_time_s`` and the shared keys."""
    c = cfg.controller
    return PidCore(p.kp, p.ki, p.kd, p.aw_time_s, c.L, c.observer_hold, c.torque_limit_nm)
