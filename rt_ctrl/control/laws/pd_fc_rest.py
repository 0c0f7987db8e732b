"""``pd_fc_rest``: the seed's law made to rest without holding torque, on any arm near the model.

``pd_fc`` has three flaws where a lab uses it (README): at r = 1 it holds the full
breakaway torque for as long as the arm rests (qhat decays towards 0 without
changing sign, so r Ff(qhat) tends to r Fs); if the model's dry friction is a little
high, compensation exceeds friction and the arm hunts; against an arm whose
friction differs per direction it never rests. This law keeps the thesis' observer,
PD and model-based compensation while the set-point moves or the arm is far from it,
and near a fixed set-point it follows the stick-slip compensation of Southward,
Radcliffe and MacCluer (ASME J. Dyn. Sys. Meas. Control 113, 1991), whose
compensation has the sign of the *position error*, with a deadband at the target:

* **MOVING** (pd_fc): u = kp e - kd qhat + r Ff(qhat), e = q_ref - q;
* **PUSH** (a fixed set-point, the arm near it or stuck): u = kp e - kd qhat + sgn(e) P.
  While the arm is stuck, P rises from ``push_start`` x Fs of the model at
  ``push_rate_nm_s`` until it breaks away, so an arm whose breakaway is above the
  model's is still moved (no integrator); while it slides P is held, and where e
  changes sign (the arm passed the set-point) P falls back to its start, so the arm
  stops past the target by a fraction of the way it came: each crossing shrinks
  the error, whatever the model error;
* **REST** (stuck inside ``band_counts``): the compensation is released; what holds
  the arm is stiction, and the command is the PD's kp e - kd qhat, a few 1e-5 Nm at
  17 bits.

Motion and rest are told from the counts, not from qhat (whose observer assumes a
compensated arm): "moved" is the count leaving +-``detect_counts`` of where it
stopped (robust to encoder noise of a count or so), "stuck" no such move for
``stuck_s``, and the band is judged at that rest count. The state machine is data:
modes as an Enum, the transitions as a table, one event per tick. Trade-offs against
``pd_fc`` (docs/extending.md): it needs stiction to hold the arm at rest (an arm
loaded beyond its breakaway would be pushed again and again), its rest error is up
to the band, and reaching the band takes a few cycles of stop, rise and break-away.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any, ClassVar

from rt_ctrl.config import Config
from rt_ctrl.control.law import Signal
from rt_ctrl.control.laws.pd_fc import (
    COMPENSATION_KEYS,
    OBSERVER_PD_KEYS,
    QHAT,
    U_C,
    observer_pd_arguments,
)
from rt_ctrl.control.observer import ReducedOrderObserver
from rt_ctrl.friction.law import FrictionLaw
from rt_ctrl.params import spec


@dataclass(frozen=True)
class PdFcRestParams:
    """Section ``controller.pd_fc_rest``."""

    band_counts: int = spec(
        2, "target band: at rest within it the compensation is released [counts]", ge=0
    )
    detect_counts: int = spec(
        3, "the count moving this far from where it stopped is motion [counts]", ge=1
    )
    stuck_s: float = spec(0.02, "no motion for this long is rest [s]", gt=0.0, le=10.0)
    near_rad: float = spec(
        0.02, "with a fixed set-point closer than this the error-signed push takes over [rad]",
        ge=0.0,
    )  # fmt: skip
    push_start: float = spec(
        0.7, "a push starts at this fraction of the model's Fs in the error's direction [-]",
        ge=0.0, le=2.0,
    )  # fmt: skip
    push_rate_nm_s: float = spec(
        3.0, "the push's rise while the arm is stuck [Nm/s]", gt=0.0, le=1e3
    )


class Mode(enum.IntEnum):
    """What the law does now (recorded as the signal ``mode``)."""

    MOVING = 0  #: pd_fc
    PUSH = 1  #: near a fixed set-point or stuck: the error-signed push
    REST = 2  #: stuck inside the band: compensation released


class Ev(enum.IntEnum):
    """Events of the mode machine, one per tick, the first that holds in this order."""

    REF_MOVING = 0  #: the set-point changed since the last tick
    STUCK_IN_BAND = 1  #: no motion for stuck_s, the rest position within the band
    STUCK_OUT_OF_BAND = 2  #: no motion for stuck_s, the rest position outside it
    NEAR = 3  #: moving within near_rad of the set-point
    MOVED = 4  #: the count left +-detect_counts of where it stopped


#: mode -> {event: next mode}; events not listed keep the mode.
TRANSITIONS: dict[Mode, dict[Ev, Mode]] = {
    Mode.MOVING: {Ev.STUCK_IN_BAND: Mode.REST, Ev.STUCK_OUT_OF_BAND: Mode.PUSH, Ev.NEAR: Mode.PUSH},
    Mode.PUSH: {Ev.REF_MOVING: Mode.MOVING, Ev.STUCK_IN_BAND: Mode.REST},
    Mode.REST: {
        Ev.REF_MOVING: Mode.MOVING,
        Ev.STUCK_OUT_OF_BAND: Mode.PUSH,
        Ev.NEAR: Mode.PUSH,
        Ev.MOVED: Mode.PUSH,
    },
}


class PdFcRest:
    """pd_fc while the set-point moves; near it an error-signed push; released in the band."""

    name: ClassVar[str] = "pd_fc_rest"
    summary: ClassVar[str] = (
        "pd_fc while the set-point moves; near a fixed one an error-signed push rising to "
        "breakaway (Southward et al. 1991), released in a band: no holding torque, no hunting"
    )
    Params: ClassVar[type | None] = PdFcRestParams
    uses: ClassVar[tuple[str, ...]] = (
        *OBSERVER_PD_KEYS,
        *COMPENSATION_KEYS,
        "encoder.counts_per_rev",
    )
    signals: ClassVar[tuple[Signal, ...]] = (
        QHAT,
        U_C,
        Signal("u_fc_nm", "compensation: r Ff(qhat), the push, or 0 at rest [Nm]", "u_fc"),
        Signal("mode", "0 moving, 1 push, 2 rest [-]", "mode_value"),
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
        r: float,
        counts_per_rev: int,
        params: PdFcRestParams,
        observer_hold: str = "zoh",
    ) -> None:
        self.kp = kp
        self.kd = kd
        self.r = r
        self.friction = friction
        self._ff = friction.dry
        self.observer = ReducedOrderObserver(inertia_kgm2, observer_b_nms_rad, L, observer_hold)
        p = params
        self.params = p
        self._counts_per_rad = counts_per_rev / (2.0 * math.pi)
        self._band = p.band_counts
        self._detect = p.detect_counts
        self._stuck_s = p.stuck_s
        self._near = p.near_rad
        self._rate = p.push_rate_nm_s
        self._floor_pos = p.push_start * friction.fs_pos_nm
        self._floor_neg = p.push_start * friction.fs_neg_nm
        self.mode = Mode.MOVING
        self.mode_value = float(Mode.MOVING)
        self._rest_count = 0
        self._t_still = 0.0  #: since when the count has stayed near _rest_count [s]
        self._still_sum = 0  #: the counts since then, summed, and how many
        self._still_n = 0
        self._push = 0.0  #: P, the push's magnitude [Nm]
        self._side = 0.0  #: the sign of e the push acts for
        self._q_ref = 0.0
        self._q = 0.0
        self.qhat = 0.0
        self.u_c = 0.0
        self.u_fc = 0.0

    @classmethod
    def build(cls, cfg: Config, params: Any) -> PdFcRest:
        c = cfg.controller
        return cls(
            **observer_pd_arguments(cfg),
            r=c.r,
            counts_per_rev=cfg.encoder.counts_per_rev,
            params=params if params is not None else PdFcRestParams(),
            observer_hold=c.observer_hold,
        )

    def reset(self, q_rad: float, t_s: float) -> None:
        self.observer.reset(q_rad)
        self._q = q_rad
        self.u_c = 0.0
        self._rest_count = round(q_rad * self._counts_per_rad)
        self._t_still = t_s
        self._still_sum = 0
        self._still_n = 0
        self._q_ref = math.nan  # the first tick's set-point is a change: start moving
        self.mode = Mode.MOVING
        self.mode_value = float(Mode.MOVING)
        self._side = 0.0

    def update(self, q_rad: float, q_ref_rad: float, t_s: float, dt_s: float) -> float:
        obs = self.observer
        if dt_s > 0.0:
            obs.propagate(self._q, self.u_c, dt_s, q_rad)
        qhat = obs.estimate(q_rad)
        e = q_ref_rad - q_rad
        u_c = self.kp * e - self.kd * qhat
        # motion and rest from the counts: robust to a count or two of encoder noise
        count = round(q_rad * self._counts_per_rad)
        # from the mean count since the arm stopped: one noisy sample is no reference
        n = self._still_n
        d = count - (self._still_sum / n if n else self._rest_count)
        moved = d > self._detect or -d > self._detect
        if moved:
            self._rest_count = count
            self._t_still = t_s
            self._still_sum = 0
            self._still_n = 0
        self._still_sum += count
        self._still_n += 1
        stuck = t_s - self._t_still >= self._stuck_s
        if q_ref_rad != self._q_ref:
            ev = Ev.REF_MOVING
        elif stuck:
            # the band at the mean count while still (noise averages out); a count is
            # the floor of the position, so the position is half a count above it
            off = q_ref_rad * self._counts_per_rad - (self._still_sum / self._still_n + 0.5)
            ev = Ev.STUCK_IN_BAND if -self._band <= off <= self._band else Ev.STUCK_OUT_OF_BAND
        elif -self._near <= e <= self._near:
            ev = Ev.NEAR
        elif moved:
            ev = Ev.MOVED
        else:
            ev = None
        self._q_ref = q_ref_rad
        mode = self.mode
        nxt = None if ev is None else TRANSITIONS[mode].get(ev)
        if nxt is not None:
            mode = self.mode = nxt
            self.mode_value = float(nxt)
            self._side = 0.0  # a push starts from its floor
        if mode is Mode.MOVING:
            u_fc = self.r * self._ff(qhat)
        elif mode is Mode.PUSH:
            side = 1.0 if e > 0.0 else -1.0
            if side != self._side:  # a new push, or the arm passed the set-point
                self._side = side
                self._push = self._floor_pos if side > 0.0 else self._floor_neg
            elif stuck:
                self._push += self._rate * dt_s
            u_fc = side * self._push
        else:
            u_fc = 0.0
        self._q = q_rad
        self.qhat = qhat
        self.u_c = u_c
        self.u_fc = u_fc
        return u_c + u_fc
