"""``robust``: the seed's PD plus a switching compensation over a bound of friction, with a
boundary layer (sliding-mode control).

After Slotine and Li (Applied Nonlinear Control, 1991, ch. 7.1-7.2) and, for
friction, Bona and Indri's survey ("Friction compensation in robotics: an overview",
CDC-ECC 2005): friction is not modelled but bounded, |F_dry| <= K, and a switching
term of that size drives the sliding variable s to zero; a boundary layer of width
Phi replaces sgn(s) by a saturation so that the command does not chatter:

    s = lambda e + (qdot_ref - qhat)        e = q_ref - q, qdot_ref by difference
    u = kp e - kd qhat + K sat(s / Phi),    K = margin * max(Fs+, Fs-) of the model

Outside the layer the switching torque exceeds friction, so s reaches the layer in
finite time and the error then decays like e' = -lambda e. Inside it the law is a
high-gain PD (gain K lambda / Phi on e): the arm sticks only where that gain times
the error falls below the breakaway torque, within about Phi / lambda of the
target, and with Stribeck friction that high gain can start a small limit cycle
(the boundary layer's price). The velocity is the model-free filter (no model).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

from rt_ctrl.config import Config
from rt_ctrl.control.law import Signal
from rt_ctrl.control.laws.dither import PD_KEYS
from rt_ctrl.control.laws.pd_fc import QHAT
from rt_ctrl.control.motion import velocity_filter
from rt_ctrl.params import spec


@dataclass(frozen=True)
class RobustParams:
    """Section ``controller.robust``."""

    margin: float = spec(
        1.5, "switching torque K as a multiple of the model's largest Fs [-]", ge=0.0, le=10.0
    )
    lambda_per_s: float = spec(50.0, "slope lambda of the sliding surface [1/s]", gt=0.0, le=1e4)
    phi_rad_s: float = spec(0.005, "boundary layer width Phi on s [rad/s]", gt=0.0, le=1e3)


class Robust:
    """PD + K sat(s / Phi); see the module docstring."""

    name: ClassVar[str] = "robust"
    summary: ClassVar[str] = (
        "the seed's PD plus a sliding-mode switching torque over a friction bound, with a "
        "boundary layer (Slotine and Li 1991)"
    )
    Params: ClassVar[type | None] = RobustParams
    uses: ClassVar[tuple[str, ...]] = (
        *PD_KEYS, "model.*.fs_nm", "controller.friction_law", "controller.friction_set",
    )  # fmt: skip
    signals: ClassVar[tuple[Signal, ...]] = (
        QHAT,
        Signal("s_rad_s", "sliding variable lambda e + qdot_ref - qhat [rad/s]", "s"),
        Signal("u_sw_nm", "switching torque K sat(s / Phi) [Nm]", "u_sw"),
    )

    def __init__(
        self,
        *,
        kp: float,
        kd: float,
        L: float,
        hold: str,
        bound_nm: float,
        params: RobustParams,
    ) -> None:
        self.kp = kp
        self.kd = kd
        self.velocity = velocity_filter(L, hold)
        self._K = params.margin * bound_nm
        self._lam = params.lambda_per_s
        self._inv_phi = 1.0 / params.phi_rad_s
        self._q = 0.0
        self._q_ref = math.nan
        self.qhat = 0.0
        self.s = 0.0
        self.u_sw = 0.0

    @classmethod
    def build(cls, cfg: Config, params: Any) -> Robust:
        c = cfg.controller
        ff = cfg.compensator_friction()
        return cls(
            kp=c.kp,
            kd=c.kd,
            L=c.L,
            hold=c.observer_hold,
            bound_nm=max(ff.fs_pos_nm, ff.fs_neg_nm),
            params=params if params is not None else RobustParams(),
        )

    def reset(self, q_rad: float, t_s: float) -> None:
        self.velocity.reset(q_rad)
        self._q = q_rad
        self._q_ref = math.nan

    def update(self, q_rad: float, q_ref_rad: float, t_s: float, dt_s: float) -> float:
        vel = self.velocity
        if dt_s > 0.0:
            vel.propagate(self._q, 0.0, dt_s, q_rad)
        self._q = q_rad
        qhat = vel.estimate(q_rad)
        prev = self._q_ref
        dref = (q_ref_rad - prev) / dt_s if dt_s > 0.0 and prev == prev else 0.0
        self._q_ref = q_ref_rad
        e = q_ref_rad - q_rad
        s = self._lam * e + dref - qhat
        x = s * self._inv_phi
        sw = self._K * (1.0 if x > 1.0 else (-1.0 if x < -1.0 else x))
        self.qhat = qhat
        self.s = s
        self.u_sw = sw
        return self.kp * e - self.kd * qhat + sw
