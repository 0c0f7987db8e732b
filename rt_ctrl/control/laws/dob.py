"""``dob``: the seed's PD with a disturbance observer (a Q filter) instead of a friction model.

After Ohnishi ("A new servo method in mechatronics", Trans. JSEE 107-D, 1987) and
Umeno and Hori ("Robust speed control of DC servomotors using modern two
degrees-of-freedom controller design", IEEE TIE 38(5), 1991): whatever makes the
arm differ from the nominal model J q'' + b q' = u is one lumped disturbance d
(friction above all), estimated through a low-pass Q filter and added to the command:

    d_hat = Q(s) [u] - Q(s) (J s^2 + b s) [q],      Q(s) = w_q^2 / (s + w_q)^2
    u     = u_pd + clamp(d_hat, +-limit),            u_pd = kp e - kd qhat

Q has relative degree 2, so Q (J s^2 + b s) is proper and the observer needs only the
measured position: both filters are the same critically damped second-order filter,
discretised exactly under a zero-order hold. qhat is the thesis observer on the
nominal model with input u_pd (what the nominal plant sees once d_hat cancels d).

What it meets: below w_q the arm behaves as the nominal model (Coulomb and viscous
friction cancelled) without a friction model. What it contradicts: stiction is not a
disturbance a low-pass estimate can cancel. While the arm sticks, q does not move and
d_hat follows Q[u]: the loop u = u_pd + Q[u] integrates u_pd with gain about w_q / 2,
an integrator in disguise, so against Stribeck friction it hunts as a PI does
(Armstrong-Helouvry et al. 1994 warn of exactly this). ``limit`` bounds that integral.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

from rt_ctrl.config import Config
from rt_ctrl.control.law import Signal
from rt_ctrl.control.laws.pd_fc import OBSERVER_PD_KEYS, QHAT, U_C
from rt_ctrl.control.observer import ReducedOrderObserver
from rt_ctrl.params import spec


@dataclass(frozen=True)
class DobParams:
    """Section ``controller.dob``."""

    omega_q: float = spec(
        200.0, "bandwidth w_q of the Q filter w_q^2/(s + w_q)^2 [rad/s]", gt=0.0, le=1e4
    )
    limit_nm: float = spec(1.0, "the largest disturbance estimate applied [Nm]", ge=0.0, le=1e3)


class Filter2:
    """x'' = w^2 (in - x) - 2 w x': the critically damped low-pass, exact under a ZOH."""

    __slots__ = ("_g0", "_g1", "_h", "_p00", "_p01", "_p10", "_p11", "v", "w", "x")

    def __init__(self, w: float) -> None:
        self.w = w
        self._h = -1.0
        self._p00 = self._p01 = self._p10 = self._p11 = self._g0 = self._g1 = 0.0
        self.x = 0.0
        self.v = 0.0

    def reset(self, x: float) -> None:
        self.x = x
        self.v = 0.0

    def step(self, inp: float, h: float) -> None:
        """Advance over h [s] with ``inp`` held."""
        if h != self._h:
            w = self.w
            ex = math.exp(-w * h)
            # exp(A h) = exp(-w h) [[1 + w h, h], [-w^2 h, 1 - w h]]; Gamma = A^-1 (Phi - I) B
            self._p00 = ex * (1.0 + w * h)
            self._p01 = ex * h
            self._p10 = -ex * w * w * h
            self._p11 = ex * (1.0 - w * h)
            self._g0 = -2.0 * w * self._p01 - (self._p11 - 1.0)
            self._g1 = w * w * self._p01
            self._h = h
        x, v = self.x, self.v
        self.x = self._p00 * x + self._p01 * v + self._g0 * inp
        self.v = self._p10 * x + self._p11 * v + self._g1 * inp

    def accel(self, inp: float) -> float:
        """x'' now for the input ``inp``."""
        w = self.w
        return w * w * (inp - self.x) - 2.0 * w * self.v


class Dob:
    """PD plus the clamped disturbance estimate; see the module docstring."""

    name: ClassVar[str] = "dob"
    summary: ClassVar[str] = (
        "the seed's PD plus a disturbance observer with a Q filter (Ohnishi 1987): "
        "friction cancelled without a model, an integrator while the arm sticks"
    )
    Params: ClassVar[type | None] = DobParams
    uses: ClassVar[tuple[str, ...]] = OBSERVER_PD_KEYS
    signals: ClassVar[tuple[Signal, ...]] = (
        QHAT,
        U_C,
        Signal("d_hat_nm", "disturbance estimate applied [Nm]", "d_hat"),
    )

    def __init__(
        self,
        *,
        inertia_kgm2: float,
        b_nms_rad: float,
        kp: float,
        kd: float,
        L: float,
        params: DobParams,
        observer_hold: str = "zoh",
    ) -> None:
        self.kp = kp
        self.kd = kd
        self._J = inertia_kgm2
        self._b = b_nms_rad
        self._limit = params.limit_nm
        self.observer = ReducedOrderObserver(inertia_kgm2, b_nms_rad, L, observer_hold)
        self._fq = Filter2(params.omega_q)
        self._fu = Filter2(params.omega_q)
        self._q = 0.0
        self._u = 0.0
        self.qhat = 0.0
        self.u_c = 0.0
        self.d_hat = 0.0

    @classmethod
    def build(cls, cfg: Config, params: Any) -> Dob:
        c = cfg.controller
        return cls(
            inertia_kgm2=cfg.model.inertia_kgm2,
            b_nms_rad=cfg.model.observer_b_nms_rad,
            kp=c.kp,
            kd=c.kd,
            L=c.L,
            params=params if params is not None else DobParams(),
            observer_hold=c.observer_hold,
        )

    def reset(self, q_rad: float, t_s: float) -> None:
        self.observer.reset(q_rad)
        self._fq.reset(q_rad)
        self._fu.reset(0.0)
        self._q = q_rad
        self._u = 0.0
        self.u_c = 0.0
        self.d_hat = 0.0

    def update(self, q_rad: float, q_ref_rad: float, t_s: float, dt_s: float) -> float:
        obs = self.observer
        fq, fu = self._fq, self._fu
        if dt_s > 0.0:
            obs.propagate(self._q, self.u_c, dt_s, q_rad)
            fq.step(self._q, dt_s)
            fu.step(self._u, dt_s)
        d = fu.x - (self._J * fq.accel(q_rad) + self._b * fq.v)
        lim = self._limit
        d = lim if d > lim else (-lim if d < -lim else d)
        qhat = obs.estimate(q_rad)
        u_c = self.kp * (q_ref_rad - q_rad) - self.kd * qhat
        self._q = q_rad
        self.qhat = qhat
        self.u_c = u_c
        self.d_hat = d
        self._u = u_c + d
        return self._u
