"""``fuzzy_pi``: a PI(D) whose gains are scheduled by fuzzy rules on the error and the velocity.

Fuzzy gain scheduling after Zhao, Tomizuka and Isaka ("Fuzzy gain scheduling of PID
controllers", IEEE TSMC 23(5), 1993), in Takagi-Sugeno form: two fuzzy sets per
input, SMALL with membership m(x) = max(0, 1 - x) and BIG with 1 - m(x), on
x_e = |e| / e_n and x_v = |qhat| / v_n, and four rules whose consequents scale the
base gains (kp, ki, kd are the law's own, as ``pid``'s):

    rule  error   velocity   kp factor     ki factor     what it does
    1     SMALL   SMALL      kp_near       ki_stuck      near the target and still: push
                                                         through stiction with a strong
                                                         integral (the arm is stuck)
    2     SMALL   BIG        kp_near       0             passing the target: no windup
    3     BIG     SMALL      1             1             far and slow: the base PI
    4     BIG     BIG        1             0             far and moving: no windup

    kp_s = sum(w_i kp_i) / sum(w_i),  w_i = product of the memberships (they sum to 1)

    u = kp_s e + I - kd qhat,    I' = ki_s e  (with pid's anti-windup),

qhat the model-free velocity filter. The rules encode the seed's remark on fuzzy PI
(ch. 3): integral action where friction sticks the arm near the target, and none
while it moves, which is where the integrator of a PID winds up into hunting.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from rt_ctrl.config import Config
from rt_ctrl.control.law import Signal
from rt_ctrl.control.laws.pd_fc import QHAT
from rt_ctrl.control.laws.pid import PID_KEYS, U_I, PidCore, pid_core
from rt_ctrl.params import spec


@dataclass(frozen=True)
class FuzzyPiParams:
    """Section ``controller.fuzzy_pi``."""

    kp: float = spec(48.75, "base proportional gain [Nm/rad]", ge=0.0, le=1e4)
    ki: float = spec(406.25, "base integral gain [Nm/(rad s)]", ge=0.0, le=1e5)
    kd: float = spec(1.869, "derivative gain on the velocity estimate [Nm s/rad]", ge=0.0, le=1e3)
    aw_time_s: float = spec(0.07, "anti-windup tracking time [s]", gt=0.0, le=100.0)
    e_n_rad: float = spec(0.005, "error scale: |e| beyond it is BIG [rad]", gt=0.0, le=10.0)
    v_n_rad_s: float = spec(0.02, "velocity scale: |qhat| beyond it is BIG [rad/s]", gt=0.0)
    kp_near: float = spec(1.0, "kp factor near the target (rules 1, 2) [-]", ge=0.0, le=100.0)
    ki_stuck: float = spec(
        1.0, "ki factor near the target and still (rule 1) [-]", ge=0.0, le=1000.0
    )


class FuzzyPi:
    """Takagi-Sugeno gain schedule of a PID by |e| and |qhat|; see the module docstring."""

    name: ClassVar[str] = "fuzzy_pi"
    summary: ClassVar[str] = (
        "PI(D) with kp and ki scheduled by four fuzzy rules on |e| and |qhat| "
        "(Zhao, Tomizuka and Isaka 1993): integral action only while the arm is slow"
    )
    Params: ClassVar[type | None] = FuzzyPiParams
    uses: ClassVar[tuple[str, ...]] = PID_KEYS
    signals: ClassVar[tuple[Signal, ...]] = (
        QHAT,
        U_I,
        Signal("ki_scheduled", "the scheduled integral gain [Nm/(rad s)]", "ki_s"),
    )

    def __init__(self, core: PidCore, p: FuzzyPiParams) -> None:
        self.core = core
        self._inv_e = 1.0 / p.e_n_rad
        self._inv_v = 1.0 / p.v_n_rad_s
        self._kp_near = p.kp_near
        self._ki_stuck = p.ki_stuck
        self.qhat = 0.0
        self.u_i = 0.0
        self.ki_s = 0.0

    @classmethod
    def build(cls, cfg: Config, params: Any) -> FuzzyPi:
        p = params if params is not None else FuzzyPiParams()
        return cls(pid_core(cfg, p), p)

    def reset(self, q_rad: float, t_s: float) -> None:
        self.core.reset(q_rad)
        self.u_i = 0.0

    def update(self, q_rad: float, q_ref_rad: float, t_s: float, dt_s: float) -> float:
        c = self.core
        qhat = c.estimate(q_rad, dt_s)
        e = q_ref_rad - q_rad
        xe = (e if e >= 0.0 else -e) * self._inv_e
        xv = (qhat if qhat >= 0.0 else -qhat) * self._inv_v
        es = 1.0 - xe if xe < 1.0 else 0.0  # SMALL error
        vs = 1.0 - xv if xv < 1.0 else 0.0  # SMALL velocity
        # rules 1-4 (weights es vs, es (1-vs), (1-es) vs, (1-es)(1-vs) sum to 1)
        kp_f = es * self._kp_near + (1.0 - es)
        ki_f = es * vs * self._ki_stuck + (1.0 - es) * vs
        kp = c.kp * kp_f
        ki = c.ki * ki_f
        u = c.command(e, qhat, dt_s, kp, ki)
        self.qhat = qhat
        self.u_i = c.u_i
        self.ki_s = ki
        return u
