"""``learning``: the seed's PD plus a feedforward table learned over repeated motions.

Repetitive control (Inoue, Nakano, Kubo, Matsumoto and Baba, "High accuracy control
of a proton synchrotron magnet power supply", IFAC 1981; Hara, Yamamoto, Omata and
Nakano, IEEE TAC 33(7), 1988), in its plug-in, discrete form (Tomizuka, Tsao and
Chew, ASME J. Dyn. Sys. Meas. Control 111, 1989): where the reference repeats with a
period T, so does the friction it meets, and a table T[i] over the N = T / h ticks of
a period learns the torque that the PD lacks. Per tick at phase i, e = q_ref - q:

    u            = kp e - kd qhat + T[i]                 qhat = L s / (s + L) q
    T[i - lead] <- alpha * (T[i-lead-1] + 2 T[i-lead] + T[i-lead+1]) / 4 + gamma e

The update lands ``lead`` ticks back, on the entry that acted when this error was
caused (the phase lead of the learning filter); the three-tap average and alpha < 1
are the Q filter that keeps the learning robust to what it cannot learn (noise, the
high-frequency part of the stick-slip). T is the reference's period
(:attr:`rt_ctrl.control.reference.Reference.period_s`: a sine or the p2p moves). A
reference that does not repeat (a set-point, a ramp) gives the table nothing to
learn: the law is then the bare PD, and says so (``learning_active`` = 0).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from rt_ctrl.config import Config
from rt_ctrl.control.law import Signal
from rt_ctrl.control.laws.dither import PD_KEYS
from rt_ctrl.control.laws.pd_fc import QHAT
from rt_ctrl.control.motion import velocity_filter
from rt_ctrl.control.reference import Reference
from rt_ctrl.params import spec


@dataclass(frozen=True)
class LearningParams:
    """Section ``controller.learning``."""

    gamma: float = spec(0.2, "learning gain gamma [Nm/rad]", ge=0.0, le=1e5)
    alpha: float = spec(0.995, "forgetting of the Q filter alpha [-]", ge=0.0, le=1.0)
    lead_s: float = spec(0.0, "phase lead of the update [s]", ge=0.0, le=1.0)
    limit_nm: float = spec(1.0, "the largest table entry [Nm]", ge=0.0, le=1e3)


class Learning:
    """PD plus a table over the reference's period; see the module docstring."""

    name: ClassVar[str] = "learning"
    summary: ClassVar[str] = (
        "the seed's PD plus repetitive control: a torque table over the reference's period "
        "learned from the error (Hara et al. 1988); the bare PD if the reference does not repeat"
    )
    Params: ClassVar[type | None] = LearningParams
    uses: ClassVar[tuple[str, ...]] = (*PD_KEYS, "reference.*", "loop.rate_hz")
    signals: ClassVar[tuple[Signal, ...]] = (
        QHAT,
        Signal("u_learned_nm", "the table's torque T[i] [Nm]", "u_learned"),
        Signal("learning_active", "1 if the reference repeats and the table learns [-]", "active"),
    )

    def __init__(
        self,
        *,
        kp: float,
        kd: float,
        L: float,
        hold: str,
        period_s: float | None,
        start_s: float,
        rate_hz: float,
        params: LearningParams,
    ) -> None:
        self.kp = kp
        self.kd = kd
        self.velocity = velocity_filter(L, hold)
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
        self.u_learned = 0.0

    @classmethod
    def build(cls, cfg: Config, params: Any) -> Learning:
        c = cfg.controller
        return cls(
            kp=c.kp,
            kd=c.kd,
            L=c.L,
            hold=c.observer_hold,
            period_s=Reference(cfg.reference).period_s,
            start_s=cfg.reference.start_s,
            rate_hz=cfg.loop.rate_hz,
            params=params if params is not None else LearningParams(),
        )

    def reset(self, q_rad: float, t_s: float) -> None:
        self.velocity.reset(q_rad)
        self._q = q_rad

    def update(self, q_rad: float, q_ref_rad: float, t_s: float, dt_s: float) -> float:
        vel = self.velocity
        if dt_s > 0.0:
            vel.propagate(self._q, 0.0, dt_s, q_rad)
        self._q = q_rad
        qhat = vel.estimate(q_rad)
        e = q_ref_rad - q_rad
        u = self.kp * e - self.kd * qhat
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
        self.u_learned = ff
        return u + ff
