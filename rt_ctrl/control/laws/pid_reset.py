"""``pid_reset``: the PID of ``pid`` with its integrator reset where the arm crosses the set-point.

The reset rule is the zero-crossing reset of Beerens, Bisoffi, Zaccarian, Heemels,
Nijmeijer and van de Wouw ("Reset integral control for improved settling of
PID-based motion systems with friction", Automatica 107, 2019), a Clegg-type
integrator (Clegg 1958) applied to stick-slip: while the set-point is fixed, the
integrator state is set to zero when the position error changes sign. The integral
the arm wound up on its way in would otherwise carry it past the target (the
hunting of ``pid``); after the reset only kp e and friction act, so on a Coulomb arm
each crossing leaves a smaller error behind, and with Stribeck friction the overshoot
of a crossing is what the velocity weakening (Fs - Fc) adds to it.

A sign change is judged with a reset band (Kieft, HosseinNia and Saikumar 2020,
"Reset band for mitigation of quantization induced performance degradation"): the
error must leave +-``band_counts`` on the other side of the one it last left the band
on, so a count of quantisation or noise at the target does not reset the integrator
again and again. While q_ref moves (tracking) the rule is off and the law is ``pid``.

Beerens et al. (IEEE TCST 2021, "Reset PID design for motion systems with Stribeck
friction") show that with velocity weakening the zero-crossing rule alone does not
guarantee a rest, and add logic-based rules; docs/strategies.md measures what the
rule alone does on the thesis arm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

from rt_ctrl.config import Config
from rt_ctrl.control.law import Signal
from rt_ctrl.control.laws.pd_fc import QHAT
from rt_ctrl.control.laws.pid import PID_KEYS, U_I, PidCore, PidParams, pid_core
from rt_ctrl.params import spec


@dataclass(frozen=True)
class PidResetParams(PidParams):
    """Section ``controller.pid_reset``: the PID's gains (as ``controller.pid``) and the band."""

    band_counts: float = spec(
        2.0, "reset band: the error must leave +-band on the other side [counts]", ge=0.0
    )


class PidReset:
    """PID whose integrator resets when the error changes sign at a fixed set-point."""

    name: ClassVar[str] = "pid_reset"
    summary: ClassVar[str] = (
        "PID whose integrator is reset to zero where the error changes sign at a fixed "
        "set-point (Beerens et al. 2019), with a reset band against quantisation"
    )
    Params: ClassVar[type | None] = PidResetParams
    uses: ClassVar[tuple[str, ...]] = (*PID_KEYS, "encoder.counts_per_rev")
    signals: ClassVar[tuple[Signal, ...]] = (
        QHAT,
        U_I,
        Signal("resets", "integrator resets so far [-]", "resets"),
    )

    def __init__(self, core: PidCore, band_rad: float) -> None:
        self.core = core
        self._band = band_rad
        self._side = 0.0
        self._q_ref = math.nan
        self.qhat = 0.0
        self.u_i = 0.0
        self.resets = 0.0

    @classmethod
    def build(cls, cfg: Config, params: Any) -> PidReset:
        p = params if params is not None else PidResetParams()
        band = p.band_counts * 2.0 * math.pi / cfg.encoder.counts_per_rev
        return cls(pid_core(cfg, p), band)

    def reset(self, q_rad: float, t_s: float) -> None:
        self.core.reset(q_rad)
        self._side = 0.0
        self._q_ref = math.nan
        self.u_i = 0.0

    def update(self, q_rad: float, q_ref_rad: float, t_s: float, dt_s: float) -> float:
        c = self.core
        qhat = c.estimate(q_rad, dt_s)
        e = q_ref_rad - q_rad
        fixed = q_ref_rad == self._q_ref
        self._q_ref = q_ref_rad
        band = self._band
        if e > band or e < -band:
            side = 1.0 if e > 0.0 else -1.0
            if fixed and self._side != 0.0 and side != self._side:
                c.u_i = 0.0
                self.resets += 1.0
            self._side = side
        if not fixed:
            self._side = 0.0  # tracking: judge crossings afresh once the set-point holds
        u = c.command(e, qhat, dt_s, c.kp, c.ki)
        self.qhat = qhat
        self.u_i = c.u_i
        return u
