"""The firmware: one safety shell around a control law, one ``step(counts, t)`` per tick.

Per tick:

    counts --plausibility, unwrap (TickSafety)--> q [rad], or the last trusted q held
    q_ref  = the reference at t
    u      = law.update(q, q_ref, t, dt)            (the control law: rt_ctrl.control.law)
    command: clamp(u, +-torque_limit); 0.0 once a fault is latched

Sign convention: positive torque accelerates q positively; counts increase with q.

Safety, whatever the law: a non-finite command or |q| beyond the soft limit latches
a fault. From that tick on the command is exactly 0.0 and ``fault_reason`` says
why; only :meth:`Firmware.clear_fault` (an operator action) unlatches it. Missing
or malformed samples are tolerated ``max_bad_samples`` ticks in a row (the last
position is held); one more latches a fault. Plausibility, on every sample before
the unwrapper moves, and the fault latch are :class:`~rt_ctrl.control.safety.TickSafety`'s
(a jump the arm cannot make is a rejected sample; a jump of whole turns latches
``Fault.SENSOR``). The law keeps being updated after a fault (the record shows
what it would do) but nothing it returns reaches the drive.

The tick reads no clock, parses no config and creates no arrays: all gains and
coefficients are resolved to attributes at construction.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from rt_ctrl.config import Config
from rt_ctrl.config.checks import max_speed_rad_s as configured_max_speed_rad_s
from rt_ctrl.control.law import ControlLaw, Signal
from rt_ctrl.control.reference import Reference
from rt_ctrl.control.safety import Fault, TickSafety, plausibility_settings
from rt_ctrl.plugins import CONTROL_LAWS

__all__ = ["Firmware", "build_law", "sensor_name"]

_isfinite = math.isfinite


class Firmware:
    """The safety shell: samples through :class:`TickSafety`, the law, the limits.

    ``safety`` is the intake and fault latch (the loop reads its ``counts``,
    ``sample`` and ``fault`` each tick); ``law`` the control law; ``q``, ``q_ref`` and
    ``u`` the last tick's position used, set-point and command; the law's ``signals``
    are its attributes the record reads each tick (:meth:`Recorder.ticker`).
    """

    def __init__(
        self,
        law: ControlLaw,
        safety: TickSafety,
        *,
        reference: Callable[[float], float],
        torque_limit_nm: float,
        soft_limit_rad: float,
    ) -> None:
        self.law = law
        self.safety = safety
        self.signals: tuple[Signal, ...] = tuple(type(law).signals)
        self.torque_limit_nm = torque_limit_nm
        self.soft_limit_rad = soft_limit_rad
        self._ref = reference
        self._take_sample = safety.take_sample
        self._rad_per_count = safety.rad_per_count
        self._update = law.update
        #: a law with its own set-point (an identification experiment): the record's q_ref
        self._own_reference = bool(getattr(law, "own_reference", False))
        self._started = False
        self._t_prev = 0.0
        attach = getattr(law, "attach", None)
        if attach is not None:
            attach(self.latch)
        # Last tick's values, read by the loop's record.
        self.q = 0.0
        self.q_ref = 0.0
        self.u = 0.0

    @classmethod
    def from_config(cls, cfg: Config, law: ControlLaw | None = None) -> Firmware:
        """The firmware of a validated configuration: ``controller.law`` (or ``law``)
        behind the shell configured by ``controller.*`` and ``encoder.*``."""
        c = cfg.controller
        law = build_law(cfg) if law is None else law
        # a law whose torque seeks the breakaway (an identification ramp) would look like
        # a stuck sensor to the shell: the check is off for it
        stuck = not getattr(law, "seeks_breakaway", False)
        safety = TickSafety(
            counts_per_rev=cfg.encoder.counts_per_rev,
            wrap_bits=cfg.encoder.wrap_bits,
            max_bad_samples=c.max_bad_samples,
            max_speed_rad_s=configured_max_speed_rad_s(cfg),
            jump_margin_counts=float(c.jump_margin_counts),
            sensor=sensor_name(cfg),
            **plausibility_settings(cfg, stuck=stuck),
        )
        return cls(
            law,
            safety,
            reference=Reference(cfg.reference).value,
            torque_limit_nm=c.torque_limit_nm,
            soft_limit_rad=c.soft_limit_rad,
        )

    # ------------------------------------------------------------------ the tick

    def step(self, counts: int, t_s: float) -> float:
        """One tick on a raw encoder reading at time t_s [s]; returns the command [Nm]."""
        if self._take_sample(counts, t_s):
            return self._control(self.safety.counts * self._rad_per_count, t_s)
        return self._control(self.q, t_s)  # rejected: hold the last accepted position

    def step_missing(self, t_s: float) -> float:
        """One tick without a usable sample: hold the last position, or fault if too many."""
        self.safety.missing_sample()
        return self._control(self.q, t_s)

    def _control(self, q: float, t_s: float) -> float:
        if self._started:
            dt = t_s - self._t_prev
        else:
            self.law.reset(q, t_s)
            self._started = True
            dt = 0.0
        self._t_prev = t_s
        q_ref = self._ref(t_s)
        u = self._update(q, q_ref, t_s, dt)
        if self._own_reference:
            q_ref = self.law.q_ref  # type: ignore[attr-defined]
        lim = self.torque_limit_nm
        u = lim if u > lim else (-lim if u < -lim else u)
        self.q = q
        self.q_ref = q_ref
        s = self.safety
        if s.fault:
            self.u = s.u = 0.0
            return 0.0
        if not _isfinite(u):
            # a NaN passes through the clamp unchanged, so checking u covers the chain
            self.latch(Fault.NON_FINITE, f"non-finite value at t={t_s:.4f} s (u={u!r})")
            return 0.0
        if abs(q) > self.soft_limit_rad:
            self.latch(
                Fault.SOFT_LIMIT,
                f"|q|={abs(q):.4f} rad beyond soft limit {self.soft_limit_rad:g} rad",
            )
            return 0.0
        # the command the drive applies from the next sample on: the intake bounds the
        # arm's travel by it (plausibility) and tells a stuck sensor by it
        self.u = s.u = u
        return u

    # ------------------------------------------------------------------ safety

    @property
    def fault(self) -> Fault:
        return self.safety.fault

    @property
    def fault_reason(self) -> str:
        return self.safety.fault_reason

    @property
    def bad_samples_total(self) -> int:
        return self.safety.bad_samples_total

    @property
    def rejected_samples_total(self) -> int:
        return self.safety.rejected_samples_total

    def latch(self, fault: Fault, reason: str) -> None:
        """Latch a fault: from now on every tick commands 0.0 Nm. The first reason is kept."""
        self.safety.latch(fault, reason)
        self.u = self.safety.u = 0.0

    def link_error(self) -> None:
        """A frame could not be sent: counted like a bad sample (too many in a row latch)."""
        self.safety.link_error()
        if self.safety.fault:
            self.u = 0.0

    def clear_fault(self) -> None:
        """Operator action: unlatch the fault (the cause must be gone).

        The law restarts from the next sample (assumed at rest), since its state may
        hold whatever caused the fault, and that sample is read as absolute.
        """
        self.safety.clear_safety()
        self._started = False


def build_law(cfg: Config, name: str | None = None) -> ControlLaw:
    """Control law ``name`` (default ``controller.law``) for a validated configuration."""
    name = cfg.controller.law if name is None else name
    law_cls: Any = CONTROL_LAWS.get(name)
    return law_cls.build(cfg, cfg.control_law_params(name))


def sensor_name(cfg: Config) -> str:
    """What the position comes from, for fault reasons."""
    d = cfg.driver
    if d.kind == "sim":
        return "encoder of the in-process rig"
    if d.position_source == "encoder":
        return f"serial encoder {d.encoder.port or '(in-process line)'}"
    return f"drive node {d.node_id} position 0x6064"
