"""``pd_fc``: the seed's law, PD on the observer's velocity plus model-based compensation.

After Mallon, van de Wouw, Putra, Nijmeijer, IEEE TCST 14(2), 2006 (docs/model.md,
with the thesis' errata applied):

    observer:     qhat = z + L q           (z advanced from the last tick, exact ZOH/FOH)
    PD:           u_c  = kp (q_ref - q) - kd qhat
    compensator:  u_fc = r * Ff(qhat),  Ff(v) = the compensator's dry friction, sgn(0) = 0
    command:      u    = u_c + u_fc

The observer is built on the compensated model J q'' + b q' = u_c
(:class:`~rt_ctrl.control.observer.ReducedOrderObserver`), so u_c is its input. At
rest qhat decays towards 0 without changing sign and u_fc tends to r Fs: with r = 1
the law holds the full breakaway torque for as long as the arm rests (README);
``pd_fc_rest`` is the variant that releases it.
"""

from __future__ import annotations

from typing import Any, ClassVar

from rt_ctrl.config import Config
from rt_ctrl.control.law import Signal
from rt_ctrl.control.observer import ReducedOrderObserver
from rt_ctrl.friction.law import FrictionLaw
from rt_ctrl.friction.stribeck_dry import StribeckDry

#: the shared keys the observer-PD laws read
OBSERVER_PD_KEYS = (
    "controller.kp", "controller.kd", "controller.L", "controller.observer_hold",
    "model.inertia_kgm2", "model.*.b_nms_rad",
)  # fmt: skip
#: ... and the model-based compensation
COMPENSATION_KEYS = ("controller.r", "controller.friction_law", "controller.friction_set")


def observer_pd_arguments(cfg: Config) -> dict[str, Any]:
    """What every law on the thesis observer and PD takes from ``cfg``: the inertia
    [kg m^2], the observer's viscous b [Nm s/rad], the compensator's friction law, kp
    [Nm/rad], kd [Nm s/rad] and the observer gain L [1/s] (the keys OBSERVER_PD_KEYS)."""
    c = cfg.controller
    return {
        "inertia_kgm2": cfg.model.inertia_kgm2,
        "observer_b_nms_rad": cfg.model.observer_b_nms_rad,
        "friction": cfg.compensator_friction(),
        "kp": c.kp,
        "kd": c.kd,
        "L": c.L,
    }


QHAT = Signal("qhat_rad_s", "observer velocity estimate [rad/s]", "qhat")
U_C = Signal("u_c_nm", "PD command kp (q_ref - q) - kd qhat [Nm]", "u_c")
U_FC = Signal("u_fc_nm", "friction compensation r Ff(qhat) [Nm]", "u_fc")


class PdFc:
    """Observer, PD and compensation r Ff(qhat); see the module docstring."""

    name: ClassVar[str] = "pd_fc"
    summary: ClassVar[str] = (
        "PD on the observer's velocity plus the compensation r Ff(qhat) (the seed's law, "
        "Mallon et al. 2006)"
    )
    Params: ClassVar[type | None] = None
    uses: ClassVar[tuple[str, ...]] = OBSERVER_PD_KEYS + COMPENSATION_KEYS
    signals: ClassVar[tuple[Signal, ...]] = (QHAT, U_C, U_FC)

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
        observer_hold: str = "zoh",
    ) -> None:
        self.kp = kp
        self.kd = kd
        self.r = r
        self.friction = friction
        self._ff = friction.dry
        # The seed's law: compiled with the tick (rt_ctrl.native), a call it can make
        # directly instead of through Python's call protocol (6 % of a moving tick)
        dry = friction.dry
        self._stribeck_dry = dry if isinstance(dry, StribeckDry) else None
        self.observer = ReducedOrderObserver(inertia_kgm2, observer_b_nms_rad, L, observer_hold)
        self._q = 0.0
        self.qhat = 0.0
        self.u_c = 0.0
        self.u_fc = 0.0

    @classmethod
    def build(cls, cfg: Config, params: Any = None) -> PdFc:
        c = cfg.controller
        return cls(
            **observer_pd_arguments(cfg),
            r=c.r,
            observer_hold=c.observer_hold,
        )

    def reset(self, q_rad: float, t_s: float) -> None:
        self.observer.reset(q_rad)
        self._q = q_rad
        self.u_c = 0.0

    def update(self, q_rad: float, q_ref_rad: float, t_s: float, dt_s: float) -> float:
        obs = self.observer
        # propagate returns the estimate at q_rad (one call a tick)
        qhat = obs.propagate(self._q, self.u_c, dt_s, q_rad) if dt_s > 0.0 else obs.estimate(q_rad)
        u_c = self.kp * (q_ref_rad - q_rad) - self.kd * qhat
        sd = self._stribeck_dry
        u_fc = self.r * (sd.__call__(qhat) if sd is not None else self._ff(qhat))
        self._q = q_rad
        self.qhat = qhat
        self.u_c = u_c
        self.u_fc = u_fc
        return u_c + u_fc
