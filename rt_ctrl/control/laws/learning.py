"""``learning``: the seed's law plus a feedforward table learned over repeated motions.

Repetitive control (Inoue, Nakano, Kubo, Matsumoto and Baba, "High accuracy control
of a proton synchrotron magnet power supply", IFAC 1981; Hara, Yamamoto, Omata and
Nakano, IEEE TAC 33(7), 1988), in its plug-in, discrete form (Tomizuka, Tsao and
Chew, ASME J. Dyn. Sys. Meas. Control 111, 1989): where the reference repeats with a
period T, so does the friction it meets and the part of it the model gets wrong, and
a table T[i] over the N = T / h ticks of a period learns the torque the loop lacks.
Per tick at phase i, e = q_ref - q:

    u            = kp e - kd qhat + r Ff(qhat) + T[i]            (pd_fc plus the table)
    T[i - lead] <- alpha * (T[i-lead-1] + 2 T[i-lead] + T[i-lead+1]) / 4 + gamma e

The update lands ``lead`` ticks back, on the entry that acted when this error was
caused (the phase lead of the learning filter); the three-tap average and alpha < 1
are the Q filter that keeps the learning robust to what it cannot learn (noise, the
high-frequency part of the stick-slip). With the seed's PD the learning converges
only for gamma below about 2 kp (the loop from the table's torque to the error is
-1/kp at low frequency): a table that learns a breakaway from kp e alone would take
tens of periods, so the table sits on the seed's compensation (``controller.r``; set
it to 0 for the table alone) and learns its model error. T is the reference's period
(:attr:`rt_ctrl.control.reference.Reference.period_s`: a sine or the p2p moves); a
reference that does not repeat (a set-point, a ramp) gives the table nothing to
learn, and the law is then pd_fc (``learning_active`` = 0).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from rt_ctrl.config import Config
from rt_ctrl.control.law import Signal
from rt_ctrl.control.laws.pd_fc import (
    COMPENSATION_KEYS,
    OBSERVER_PD_KEYS,
    QHAT,
    U_C,
    U_FC,
    observer_pd_arguments,
)
from rt_ctrl.control.observer import ReducedOrderObserver
from rt_ctrl.control.reference import Reference
from rt_ctrl.friction.law import FrictionLaw
from rt_ctrl.params import spec


@dataclass(frozen=True)
class LearningParams:
    """Section ``controller.learning``."""

    gamma: float = spec(0.05, "learning gain gamma [Nm/rad]", ge=0.0, le=1e5)
    alpha: float = spec(0.995, "forgetting of the Q filter alpha [-]", ge=0.0, le=1.0)
    lead_s: float = spec(0.1, "phase lead of the update [s]", ge=0.0, le=1.0)
    limit_nm: float = spec(1.0, "the largest table entry [Nm]", ge=0.0, le=1e3)


class Learning:
    """pd_fc plus a table over the reference's period; see the module docstring."""

    name: ClassVar[str] = "learning"
    summary: ClassVar[str] = (
        "pd_fc plus repetitive control: a torque table over the reference's period learned "
        "from the error (Hara et al. 1988); pd_fc alone if the reference does not repeat"
    )
    Params: ClassVar[type | None] = LearningParams
    uses: ClassVar[tuple[str, ...]] = (
        *OBSERVER_PD_KEYS, *COMPENSATION_KEYS, "reference.*", "loop.rate_hz",
    )  # fmt: skip
    signals: ClassVar[tuple[Signal, ...]] = (
        QHAT,
        U_C,
        U_FC,
        Signal("u_learned_nm", "the table's torque T[i] [Nm]", "u_learned"),
        Signal("learning_active", "1 if the reference repeats and the table learns [-]", "active"),
    )

    def __init__(
        self,
        *,
        inertia_kgm2: float,
        observer_b_nms_rad: float,
        friction: FrictionLaw,
        kp: float,
        kd: float,
        L: float,
        r: float,
        period_s: float | None,
        start_s: float,
        rate_hz: float,
        params: LearningParams,
        observer_hold: str = "zoh",
    ) -> None:
        self.kp = kp
        self.kd = kd
        self.r = r
        self._ff = friction.dry
        self.observer = ReducedOrderObserver(inertia_kgm2, observer_b_nms_rad, L, observer_hold)
        n = round(period_s * rate_hz) if period_s else 0
        self._n = n if n >= 4 else 0
        self._table = [0.0] * self._n
        self._rate = rate_hz
        self._start = start_s
        self._lead = round(params.lead_s * rate_hz)
        self._gamma = params.gamma
        self._alpha = params.alpha
        self._limit = params.limit_nm
        self.active = 1.0 if self._n else 0.0
        self._q = 0.0
        self.qhat = 0.0
        self.u_c = 0.0
        self.u_fc = 0.0
        self.u_learned = 0.0

    @classmethod
    def build(cls, cfg: Config, params: Any) -> Learning:
        c = cfg.controller
        return cls(
            **observer_pd_arguments(cfg),
            r=c.r,
            period_s=Reference(cfg.reference).period_s,
            start_s=cfg.reference.start_s,
            rate_hz=cfg.loop.rate_hz,
            params=params if params is not None else LearningParams(),
            observer_hold=c.observer_hold,
        )

    def reset(self, q_rad: float, t_s: float) -> None:
        self.observer.reset(q_rad)
        self._q = q_rad
        self.u_c = 0.0

    def update(self, q_rad: float, q_ref_rad: float, t_s: float, dt_s: float) -> float:
        obs = self.observer
        if dt_s > 0.0:
            obs.propagate(self._q, self.u_c, dt_s, q_rad)
        self._q = q_rad
        qhat = obs.estimate(q_rad)
        e = q_ref_rad - q_rad
        u_c = self.kp * e - self.kd * qhat
        u_fc = self.r * self._ff(qhat)
        n = self._n
        ff = 0.0
        if n and t_s >= self._start:
            tab = self._table
            i = round((t_s - self._start) * self._rate) % n
            ff = tab[i]
            j = (i - self._lead) % n
            new = self._alpha * 0.25 * (tab[j - 1] + 2.0 * tab[j] + tab[(j + 1) % n])
            new += self._gamma * e
            lim = self._limit
            tab[j] = lim if new > lim else (-lim if new < -lim else new)
        self.qhat = qhat
        self.u_c = u_c
        self.u_fc = u_fc
        self.u_learned = ff
        return u_c + u_fc + ff
