"""``adaptive``: pd_fc with the level of its friction model adapted on line (Friedland and Park).

Friedland and Park ("On adaptive friction compensation", IEEE TAC 37(10), 1992)
estimate the Coulomb level a of J w' = u - a sgn(w) with a reduced-order observer,

    a_hat = z - k |w|^mu,        z' = k mu |w|^(mu-1) sgn(w) (u - a_hat sgn(w)) / J,

whose error obeys e_a' = -(k mu |w|^(mu-1) / J) e_a: it converges while the arm moves
and freezes (no drift) while it rests. Here the regressor is the compensator's whole
dry friction Ff(w) (controller.friction_law: the Stribeck model by default, so a is
its scale theta, 1 when the model is right), with the model's viscous b:

    theta_hat = z - k |w|^mu
    z'        = k mu |w|^(mu-1) sgn(w) (u - theta_hat Ff(w) - b w) / J
    u         = kp e - kd qhat + theta_hat Ff(qhat)            (e = q_ref - q)

With theta_hat d/dt -(k mu |w|^(mu-1) Ff(w) sgn(w) / J)(theta_hat - theta), which is
a decay since Ff(w) has the sign of w. Only the position is measured, so w is the
thesis observer's qhat (on the compensated model, as pd_fc), not the true speed:
Friedland and Park assume a measured velocity, and the observer's estimate is itself
biased while theta_hat is wrong. theta_hat starts at controller.r and is kept within
[theta_min, theta_max]. Like pd_fc it holds theta_hat Fs while the arm rests.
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
from rt_ctrl.friction.law import FrictionLaw
from rt_ctrl.params import spec


@dataclass(frozen=True)
class AdaptiveParams:
    """Section ``controller.adaptive``."""

    k: float = spec(20.0, "observer gain k of the adaptation [s^mu/rad^mu]", ge=0.0, le=1e6)
    mu: float = spec(2.0, "exponent mu of the adaptation (> 1: frozen at rest) [-]", ge=1.0, le=4.0)
    theta_min: float = spec(0.0, "lower bound of the friction scale estimate [-]", ge=0.0)
    theta_max: float = spec(2.0, "upper bound of the friction scale estimate [-]", gt=0.0, le=10.0)


class Adaptive:
    """PD + theta_hat Ff(qhat), theta_hat by Friedland-Park; see the module docstring."""

    name: ClassVar[str] = "adaptive"
    summary: ClassVar[str] = (
        "pd_fc with the scale of its friction model adapted on line by a Friedland-Park "
        "observer (1992)"
    )
    Params: ClassVar[type | None] = AdaptiveParams
    uses: ClassVar[tuple[str, ...]] = OBSERVER_PD_KEYS + COMPENSATION_KEYS
    signals: ClassVar[tuple[Signal, ...]] = (
        QHAT,
        U_C,
        U_FC,
        Signal("theta_hat", "adapted scale of the friction model [-]", "theta"),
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
        theta0: float,
        params: AdaptiveParams,
        observer_hold: str = "zoh",
    ) -> None:
        self.kp = kp
        self.kd = kd
        self._ff = friction.dry
        self._J = inertia_kgm2
        self._b = observer_b_nms_rad
        self.observer = ReducedOrderObserver(inertia_kgm2, observer_b_nms_rad, L, observer_hold)
        self._k = params.k
        self._mu = params.mu
        self._lo = params.theta_min
        self._hi = params.theta_max
        self._theta0 = min(max(theta0, self._lo), self._hi)
        self.theta = self._theta0
        self._z = self._theta0
        self._u = 0.0
        self._q = 0.0
        self.qhat = 0.0
        self.u_c = 0.0
        self.u_fc = 0.0

    @classmethod
    def build(cls, cfg: Config, params: Any) -> Adaptive:
        c = cfg.controller
        return cls(
            **observer_pd_arguments(cfg),
            theta0=c.r,
            params=params if params is not None else AdaptiveParams(),
            observer_hold=c.observer_hold,
        )

    def reset(self, q_rad: float, t_s: float) -> None:
        self.observer.reset(q_rad)
        self._q = q_rad
        self.u_c = 0.0
        self._u = 0.0
        self.theta = self._theta0
        self._z = self._theta0

    def update(self, q_rad: float, q_ref_rad: float, t_s: float, dt_s: float) -> float:
        obs = self.observer
        w_prev = self.qhat
        if dt_s > 0.0:
            obs.propagate(self._q, self.u_c, dt_s, q_rad)
            # the adaptation over the last period, on the command that acted in it
            aw = w_prev if w_prev >= 0.0 else -w_prev
            if aw > 0.0:
                k, mu = self._k, self._mu
                gain = k * mu * aw ** (mu - 1.0)
                sgn = 1.0 if w_prev > 0.0 else -1.0
                resid = self._u - self.theta * self._ff(w_prev) - self._b * w_prev
                self._z += dt_s * gain * sgn * resid / self._J
        qhat = obs.estimate(q_rad)
        aq = qhat if qhat >= 0.0 else -qhat
        theta = self._z - self._k * aq**self._mu
        if theta < self._lo or theta > self._hi:
            theta = self._lo if theta < self._lo else self._hi
            self._z = theta + self._k * aq**self._mu  # no windup against the bound
        u_c = self.kp * (q_ref_rad - q_rad) - self.kd * qhat
        u_fc = theta * self._ff(qhat)
        self._q = q_rad
        self.qhat = qhat
        self.theta = theta
        self.u_c = u_c
        self.u_fc = u_fc
        self._u = u_c + u_fc
        return self._u
