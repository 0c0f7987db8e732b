"""``robust_impulsive``: ``robust`` while the arm is to be moved, ``impulsive`` at a fixed target.

The scorecard's recommendation (docs/strategies.md) made one law: the sliding-mode
compensation of :mod:`~rt_ctrl.control.laws.robust` tracks best under every model
error but chatters inside its boundary layer at rest and holds the arm with torque;
the pulses of :mod:`~rt_ctrl.control.laws.impulsive` position to the count with no
holding torque but follow a moving reference only in steps. This law holds one of
each (composition: each is built from its own section, ``controller.robust`` and
``controller.impulsive``, and does exactly what it does alone) and hands over
between them, as a supervisor of two controllers (hybrid control with hysteresis,
Liberzon, Switching in Systems and Control, 2003, ch. 1.2; the handover to a
precision law near the target is that of Southward et al. 1991 and of ``pd_fc_rest``):

* **TRACK** (robust's command): the reference moves, or the arm is far from it, or
  fast. It is the start mode.
* **POSITION** (impulsive's command: pulses while stuck out of its band, 0 Nm
  otherwise), entered when the reference is fixed, |e| <= ``enter_counts`` and the
  velocity estimate |qhat| <= ``enter_speed_rad_s``: robust has brought the arm to
  the target and slowed it, and the pulses take over from rest (impulsive is reset
  there, so it first waits until the arm is still; its adapted pulse gain is kept
  from one handover to the next).
* back to **TRACK** when the reference moves again or |e| > ``leave_counts``.

The hysteresis is in the error, ``leave_counts`` > ``enter_counts``: a pulse that
overshoots by less than the gap does not hand back, so the modes do not chatter.
Leaving does not look at the velocity (the pulses themselves move the arm fast).
The velocity is robust's model-free estimate L s / (s + L) q from the counts
(:func:`~rt_ctrl.control.motion.velocity_filter`), updated every tick in either
mode, so that it is current at a handover; robust has no integrator, so running it
while its command is unused winds nothing up.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any, ClassVar

from rt_ctrl.config import Config
from rt_ctrl.control.law import Signal
from rt_ctrl.control.laws.impulsive import Impulsive
from rt_ctrl.control.laws.robust import Robust
from rt_ctrl.errors import ConfigError
from rt_ctrl.params import spec


@dataclass(frozen=True)
class RobustImpulsiveParams:
    """Section ``controller.robust_impulsive`` (the components read their own sections)."""

    enter_counts: float = spec(
        20.0, "with a fixed reference, robust hands over within this error [counts]", ge=0.0
    )
    leave_counts: float = spec(
        60.0, "impulsive hands back beyond this error; above enter_counts [counts]", gt=0.0
    )
    enter_speed_rad_s: float = spec(
        0.005, "robust hands over below this velocity estimate [rad/s]", gt=0.0, le=10.0
    )


class Mode(enum.IntEnum):
    """Which law commands (recorded as the signal ``mode``)."""

    TRACK = 0  #: robust
    POSITION = 1  #: impulsive


class Ev(enum.IntEnum):
    """Events, one per tick, the first that holds in this order."""

    REF_MOVING = 0  #: the reference changed since the last tick
    FAR = 1  #: |e| beyond leave_counts
    SETTLED = 2  #: |e| within enter_counts and |qhat| within enter_speed_rad_s


#: mode -> {event: next mode}; events not listed keep the mode.
TRANSITIONS: dict[Mode, dict[Ev, Mode]] = {
    Mode.TRACK: {Ev.SETTLED: Mode.POSITION},
    Mode.POSITION: {Ev.REF_MOVING: Mode.TRACK, Ev.FAR: Mode.TRACK},
}


def _part(component: str, attr: str) -> property:
    """A read-only attribute that is ``attr`` of the component ``component``."""
    return property(lambda self: getattr(getattr(self, component), attr))


def _dedup(*keys: tuple[str, ...]) -> tuple[str, ...]:
    return tuple(dict.fromkeys(k for ks in keys for k in ks))


class RobustImpulsive:
    """robust while moving or far, impulsive at rest near a fixed target."""

    name: ClassVar[str] = "robust_impulsive"
    summary: ClassVar[str] = (
        "robust (sliding mode) while the reference moves or the arm is far; impulsive "
        "(breakaway pulses, 0 Nm at rest) near a fixed target, handed over with hysteresis"
    )
    Params: ClassVar[type | None] = RobustImpulsiveParams
    uses: ClassVar[tuple[str, ...]] = _dedup(
        Robust.uses, Impulsive.uses, ("controller.robust.*", "controller.impulsive.*")
    )
    signals: ClassVar[tuple[Signal, ...]] = (
        *Robust.signals,
        *(s for s in Impulsive.signals if s.attr != "mode_value"),
        Signal("mode", "0 track (robust), 1 position (impulsive) [-]", "mode_value"),
        Signal("impulsive_mode", "impulsive's own: 0 coast, 1 pulse, 2 rest [-]", "pulse_mode"),
    )

    def __init__(
        self,
        robust: Robust,
        impulsive: Impulsive,
        *,
        counts_per_rev: int,
        params: RobustImpulsiveParams,
    ) -> None:
        self.robust = robust
        self.impulsive = impulsive
        rad = 2.0 * math.pi / counts_per_rev
        self._enter = params.enter_counts * rad
        self._leave = params.leave_counts * rad
        self._speed = params.enter_speed_rad_s
        self._q_ref = 0.0
        self.mode = Mode.TRACK
        self.mode_value = float(Mode.TRACK)

    @classmethod
    def build(cls, cfg: Config, params: Any) -> RobustImpulsive:
        p = params if params is not None else RobustImpulsiveParams()
        if p.leave_counts <= p.enter_counts:
            raise ConfigError(
                "config",
                "controller.robust_impulsive.leave_counts",
                f"above enter_counts = {p.enter_counts:g} (the hysteresis), got {p.leave_counts:g}",
            )
        robust = Robust.build(cfg, cfg.control_law_params("robust"))
        impulsive = Impulsive.build(cfg, cfg.control_law_params("impulsive"))
        return cls(robust, impulsive, counts_per_rev=cfg.encoder.counts_per_rev, params=p)

    # the components' signals, read where they live
    qhat = _part("robust", "qhat")
    s = _part("robust", "s")
    u_sw = _part("robust", "u_sw")
    u_pulse = _part("impulsive", "u_pulse")
    gain = _part("impulsive", "gain")
    pulse_mode = _part("impulsive", "mode_value")

    def reset(self, q_rad: float, t_s: float) -> None:
        self.robust.reset(q_rad, t_s)
        self.impulsive.reset(q_rad, t_s)
        self._q_ref = float("nan")  # the first tick's reference is a change: track
        self.mode = Mode.TRACK
        self.mode_value = float(Mode.TRACK)

    def update(self, q_rad: float, q_ref_rad: float, t_s: float, dt_s: float) -> float:
        u_track = self.robust.update(q_rad, q_ref_rad, t_s, dt_s)
        e = q_ref_rad - q_rad
        if q_ref_rad != self._q_ref:
            ev: Ev | None = Ev.REF_MOVING
        elif e > self._leave or e < -self._leave:
            ev = Ev.FAR
        elif -self._enter <= e <= self._enter and -self._speed <= self.robust.qhat <= self._speed:
            ev = Ev.SETTLED
        else:
            ev = None
        self._q_ref = q_ref_rad
        mode = self.mode
        nxt = None if ev is None else TRANSITIONS[mode].get(ev)
        if nxt is not None:
            if nxt is Mode.POSITION:
                self.impulsive.reset(q_rad, t_s)
            mode = self.mode = nxt
            self.mode_value = float(nxt)
        if mode is Mode.POSITION:
            return self.impulsive.update(q_rad, q_ref_rad, t_s, dt_s)
        return u_track
