"""The control firmware: one ``step(counts, t)`` per tick, returning the torque command.

Per tick (docs/model.md, with the thesis' errata applied):

    counts --unwrap--> q [rad]
    observer:     qhat = z + L q           (z advanced from the last tick, exact ZOH)
    PD:           u_c  = kp (q_ref - q) - kd qhat
    compensator:  u_fc = r * g(qhat) sgn(qhat),  sgn(0) = 0
    command:      u    = clamp(u_c + u_fc, +-torque_limit)

Sign convention: positive torque accelerates q positively; counts increase with q.

Safety: a non-finite value anywhere in the chain, or |q| beyond the soft limit,
latches a fault. From that tick on the command is exactly 0.0 and ``fault_reason``
says why; only :meth:`Firmware.clear_fault` (an operator action) unlatches it.
Missing or malformed samples are tolerated ``max_bad_samples`` ticks in a row
(the last position is held); one more latches a fault.

Plausibility, on every sample before the unwrapper moves, and the fault latch
are :mod:`rt_ctrl.control.safety`'s (a jump the arm cannot make is a rejected sample; a
jump of whole turns latches ``Fault.SENSOR``).

The tick reads no clock, parses no config and creates no arrays: all gains and
coefficients are resolved to attributes at construction.
"""

from __future__ import annotations

import math

from rt_ctrl.config import Config
from rt_ctrl.config.checks import max_speed_rad_s as configured_max_speed_rad_s
from rt_ctrl.control.observer import ReducedOrderObserver
from rt_ctrl.control.reference import Reference
from rt_ctrl.control.safety import (
    SAMPLE_GOOD,
    SAMPLE_MISSING,
    SAMPLE_REJECTED,
    CountUnwrapper,
    Fault,
    TickSafety,
    plausibility_settings,
)
from rt_ctrl.friction.model import FrictionModel

#: what other modules import from here (the safety latch's names are re-exported)
__all__ = [
    "SAMPLE_GOOD",
    "SAMPLE_MISSING",
    "SAMPLE_REJECTED",
    "CountUnwrapper",
    "Fault",
    "Firmware",
    "sensor_name",
]


class Firmware(TickSafety):
    """Observer + PD + friction compensator + limits, stepped once per tick.

    Samples go through :class:`rt_ctrl.control.safety.TickSafety` (plausibility, bad samples,
    the fault latch), which it shares with the identification's experiments."""

    def __init__(
        self,
        *,
        inertia_kgm2: float,
        observer_b_nms_rad: float,
        friction: FrictionModel,
        kp: float,
        kd: float,
        L: float,
        r: float,
        counts_per_rev: int,
        wrap_bits: int,
        torque_limit_nm: float,
        soft_limit_rad: float,
        max_bad_samples: int,
        reference: Reference,
        max_speed_rad_s: float,
        jump_margin_counts: float = 16.0,
        sensor: str = "position sensor",
        observer_hold: str = "zoh",
        plausibility: dict[str, float] | None = None,
    ) -> None:
        self.kp = kp
        self.kd = kd
        self.r = r
        self.torque_limit_nm = torque_limit_nm
        self.soft_limit_rad = soft_limit_rad
        self.init_safety(
            counts_per_rev=counts_per_rev,
            wrap_bits=wrap_bits,
            max_bad_samples=max_bad_samples,
            max_speed_rad_s=max_speed_rad_s,
            jump_margin_counts=jump_margin_counts,
            sensor=sensor,
            **(plausibility or {}),
        )
        self.friction = friction
        self._ff = friction.dry  # single-valued compensator law g(v) sgn(v), sgn(0) = 0
        self._ref = reference.value
        self.observer = ReducedOrderObserver(inertia_kgm2, observer_b_nms_rad, L, observer_hold)
        self._t_prev = 0.0
        self._started = False
        # Last tick's values, read by the loop's record.
        self.q = 0.0
        self.qhat = 0.0
        self.q_ref = 0.0
        self.u_c = 0.0
        self.u_fc = 0.0

    @classmethod
    def from_config(cls, cfg: Config) -> Firmware:
        """Build the firmware from a validated run configuration."""
        c = cfg.controller
        return cls(
            inertia_kgm2=cfg.model.inertia_kgm2,
            observer_b_nms_rad=cfg.model.observer_b_nms_rad,
            friction=cfg.compensator_friction(),
            kp=c.kp,
            kd=c.kd,
            L=c.L,
            r=c.r,
            counts_per_rev=cfg.encoder.counts_per_rev,
            wrap_bits=cfg.encoder.wrap_bits,
            torque_limit_nm=c.torque_limit_nm,
            soft_limit_rad=c.soft_limit_rad,
            max_bad_samples=c.max_bad_samples,
            reference=Reference(cfg.reference),
            max_speed_rad_s=configured_max_speed_rad_s(cfg),
            jump_margin_counts=float(c.jump_margin_counts),
            sensor=sensor_name(cfg),
            observer_hold=c.observer_hold,
            plausibility=plausibility_settings(cfg),
        )

    # ------------------------------------------------------------------ the tick

    def step(self, counts: int, t_s: float) -> float:
        """One tick on a raw encoder reading at time t_s [s]; returns the command [Nm]."""
        if self.take_sample(counts, t_s):
            return self._control(self.counts * self.rad_per_count, t_s)
        return self._control(self.q, t_s)  # rejected: hold the last accepted position

    def step_missing(self, t_s: float) -> float:
        """One tick without a usable sample: hold the last position, or fault if too many."""
        self.missing_sample()
        return self._control(self.q, t_s)

    def _control(self, q: float, t_s: float) -> float:
        obs = self.observer
        if self._started:
            obs.propagate(self.q, self.u_c, t_s - self._t_prev, q)
        else:
            obs.reset(q)
            self._started = True
        self._t_prev = t_s
        qhat = obs.estimate(q)
        q_ref = self._ref(t_s)
        u_c = self.kp * (q_ref - q) - self.kd * qhat
        u_fc = self.r * self._ff(qhat)
        u = u_c + u_fc
        lim = self.torque_limit_nm
        u = lim if u > lim else (-lim if u < -lim else u)
        self.q = q
        self.qhat = qhat
        self.q_ref = q_ref
        self.u_c = u_c
        self.u_fc = u_fc
        if self.fault:
            self.u = 0.0
            return 0.0
        if not math.isfinite(u):
            # a NaN passes through the clamp unchanged, so checking u covers the chain
            self.latch(Fault.NON_FINITE, f"non-finite value at t={t_s:.4f} s (u={u!r})")
            return 0.0
        if abs(q) > self.soft_limit_rad:
            self.latch(
                Fault.SOFT_LIMIT,
                f"|q|={abs(q):.4f} rad beyond soft limit {self.soft_limit_rad:g} rad",
            )
            return 0.0
        self.u = u
        return u

    # ------------------------------------------------------------------ safety

    def clear_fault(self) -> None:
        """Operator action: unlatch the fault (the cause must be gone).

        The observer restarts from the next sample (assumed at rest), since its
        state may hold whatever caused the fault, and that sample is read as absolute.
        """
        self.clear_safety()
        self._started = False
        self.u_c = 0.0


def sensor_name(cfg: Config) -> str:
    """What the position comes from, for fault reasons."""
    d = cfg.driver
    if d.kind == "sim":
        return "encoder of the in-process rig"
    if d.position_source == "encoder":
        return f"serial encoder {d.encoder.port or '(in-process line)'}"
    return f"drive node {d.node_id} position 0x6064"
