"""``lugre_fc``: PD (or PID) with LuGre-model compensation from a friction-state observer.

The observer-based scheme of Canudas de Wit, Olsson, Astrom, Lischinsky (IEEE TAC
40(3), 1995, sec. V), with the velocity from the firmware's reduced-order observer
because only the position is measured (docs/friction_models.md, "Compensation"):

    velocity:   qhat, the reduced-order observer on J q'' + b q' = u_c (as pd_fc's)
    friction:   zhat' = qhat - sigma0 |qhat| zhat / g(qhat) + k e,      e = q_ref - q
                Fhat  = sigma0 zhat + sigma1 zhat'
    command:    u = kp e - kd qhat + ki integral(e) + r Fhat

sigma0, sigma1 and g are the compensator's LuGre model (``model.dynamic``, the
Stribeck branches of ``controller.friction_set``); the viscous sigma2 qhat is left to
the observer's b and the PD, as in pd_fc. k [1/s] (``controller.lugre_fc.k_per_s``)
is the observer's correction by the position error: the paper's "- k e" with its
e = x - x_d; CdW prove that with it the estimation and tracking errors converge when
the loop from the friction error to e is strictly positive real. While the arm
rests (qhat = 0) the correction integrates e into zhat, so sigma0 k acts as an
integral gain on the error that drives the estimate towards the torque that breaks
the arm away. ki (``controller.lugre_fc.ki_nm_rad_s``, default 0: a PD as pd_fc's) is
the PID's integral gain of the paper's example.

Per tick, zhat advances exactly over dt with qhat and e held (linear in zhat):
zhat_next = exp(-x) zhat + dt (1 - exp(-x))/x (qhat + k e), x = sigma0 |qhat| dt / g(qhat).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from rt_ctrl.config import Config
from rt_ctrl.control.law import Signal
from rt_ctrl.control.laws.pd_fc import OBSERVER_PD_KEYS, QHAT, U_C
from rt_ctrl.control.observer import ReducedOrderObserver
from rt_ctrl.friction.dynamic import relax
from rt_ctrl.friction.law import FrictionSet
from rt_ctrl.friction.lugre import LuGre
from rt_ctrl.params import spec


@dataclass(frozen=True)
class LugreFcParams:
    """Section ``controller.lugre_fc``."""

    k_per_s: float = spec(
        1e-2, "the friction observer's correction gain k on the position error [1/s]",
        ge=0.0, le=1e3, why="sigma0 k is an integral gain: beyond 1e3 /s it is no observer",
    )  # fmt: skip
    ki_nm_rad_s: float = spec(
        0.0, "integral gain ki on the position error [Nm/(rad s)] (0: PD)", ge=0.0, le=1e4,
        why="an integral gain beyond 1e4 Nm/(rad s) saturates the drive at once",
    )  # fmt: skip


class LugreFc:
    """Observer, PD (PID), and the friction-state observer's LuGre compensation r Fhat."""

    name: ClassVar[str] = "lugre_fc"
    summary: ClassVar[str] = (
        "PD (PID) plus r Fhat from a LuGre friction-state observer corrected by the "
        "position error (Canudas de Wit et al. 1995), on the observer's velocity"
    )
    Params: ClassVar[type | None] = LugreFcParams
    uses: ClassVar[tuple[str, ...]] = (
        *OBSERVER_PD_KEYS, "controller.r", "controller.friction_set", "model.*.fs_nm",
        "model.*.fc_nm", "model.*.vs_rad_s", "model.*.beta", "model.dynamic.sigma0_nm_rad",
        "model.dynamic.sigma1_nms_rad",
    )  # fmt: skip
    signals: ClassVar[tuple[Signal, ...]] = (
        QHAT,
        U_C,
        Signal("u_fc_nm", "LuGre compensation r Fhat [Nm]", "u_fc"),
        Signal("zhat_rad", "friction observer's bristle deflection zhat [rad]", "zhat"),
    )

    def __init__(
        self,
        *,
        inertia_kgm2: float,
        observer_b_nms_rad: float,
        model: LuGre,
        kp: float,
        kd: float,
        L: float,
        r: float,
        k_per_s: float,
        ki_nm_rad_s: float = 0.0,
        observer_hold: str = "zoh",
    ) -> None:
        self.kp, self.kd, self.ki, self.r, self.k = kp, kd, ki_nm_rad_s, r, k_per_s
        self.model = model
        self.s0, self.s1 = model.sigma0_nm_rad, model.sigma1_nms_rad
        self._g = model.g
        self.observer = ReducedOrderObserver(inertia_kgm2, observer_b_nms_rad, L, observer_hold)
        self._q = 0.0
        self.integral = 0.0  #: integral of the error [rad s]
        self.qhat = 0.0
        self.zhat = 0.0
        self.u_c = 0.0
        self.u_fc = 0.0

    @classmethod
    def build(cls, cfg: Config, params: Any = None) -> LugreFc:
        c = cfg.controller
        p = params if params is not None else LugreFcParams()
        model = cfg.model.friction_law("lugre", FrictionSet(c.friction_set))
        assert isinstance(model, LuGre)
        return cls(
            inertia_kgm2=cfg.model.inertia_kgm2,
            observer_b_nms_rad=cfg.model.observer_b_nms_rad,
            model=model,
            kp=c.kp,
            kd=c.kd,
            L=c.L,
            r=c.r,
            k_per_s=p.k_per_s,
            ki_nm_rad_s=p.ki_nm_rad_s,
            observer_hold=c.observer_hold,
        )

    def reset(self, q_rad: float, t_s: float) -> None:
        self.observer.reset(q_rad)
        self._q = q_rad
        self.u_c = 0.0
        self.integral = 0.0
        self.zhat = 0.0

    def update(self, q_rad: float, q_ref_rad: float, t_s: float, dt_s: float) -> float:
        obs = self.observer
        if dt_s > 0.0:
            obs.propagate(self._q, self.u_c, dt_s, q_rad)
        qhat = obs.estimate(q_rad)
        e = q_ref_rad - q_rad
        # the friction observer over dt with qhat and e held: exact (module doc)
        lam = self.s0 * abs(qhat) / self._g(qhat)
        drive = qhat + self.k * e
        z = self.zhat
        if dt_s > 0.0:
            x = lam * dt_s
            f = relax(x)[0]
            z = (1.0 - x * f) * z + dt_s * f * drive
            self.integral += e * dt_s
        zdot = drive - lam * z
        u_fc = self.r * (self.s0 * z + self.s1 * zdot)
        u_c = self.kp * e - self.kd * qhat + self.ki * self.integral
        self._q = q_rad
        self.qhat = qhat
        self.zhat = z
        self.u_c = u_c
        self.u_fc = u_fc
        return u_c + u_fc
