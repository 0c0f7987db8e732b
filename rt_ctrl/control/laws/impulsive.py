"""``impulsive``: torque pulses sized to move the stuck arm by its error, with adapted width.

After Yang and Tomizuka ("Adaptive pulse width control for precise positioning under
the influence of stiction and Coulomb friction", ASME J. Dyn. Sys. Meas. Control 110,
1988) and Hojjat and Higuchi (1991): instead of continuous feedback, a rectangular
pulse of height h (above the breakaway torque) and width tau, then zero torque while
friction stops the arm. On a Coulomb arm (friction Fc while sliding) the arm moves by

    d = (h - Fc) h tau^2 / (2 J Fc)          (accelerate at (h - Fc)/J, then stop at Fc/J)

so the law fires the tau that moves it by kappa |e| towards the target, in whole
ticks, lowering h (never below the breakaway torque) when one tick would move it
too far. kappa (the signal ``pulse_gain``) is adapted after each pulse from what the
arm did, kappa <- kappa (|e| / moved)^gamma, bounded: friction above Fc at low speed
(Stribeck) makes short pulses fall short, and kappa learns that, as Yang and
Tomizuka's adaptation of the width does.

The modes are data (an Enum and a transition table, one event per tick):

* COAST: zero torque until the arm is still (:class:`~rt_ctrl.control.motion.Stillness`);
* PULSE: the pulse, for its ticks;
* REST: still within ``band_counts`` of q_ref: zero torque, held by stiction.

Trade-offs: no holding torque and no integrator to hunt, but no continuous feedback:
a moving set-point is followed in steps (a pulse each time the error leaves the band),
and the pulse size relies on the model's J, Fc and Fs (the adaptation covers a
constant factor of error, not a wrong shape).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any, ClassVar

from rt_ctrl.config import Config
from rt_ctrl.control.law import Signal
from rt_ctrl.control.motion import Stillness
from rt_ctrl.friction.law import FrictionSet
from rt_ctrl.params import spec


@dataclass(frozen=True)
class ImpulsiveParams:
    """Section ``controller.impulsive``."""

    pulse_ratio: float = spec(
        2.5, "pulse height as a multiple of the model's breakaway torque [-]", gt=1.0, le=10.0
    )
    band_counts: float = spec(1.0, "rest band around q_ref [counts]", ge=0.0)
    detect_counts: float = spec(2.0, "the count moving this far is motion [counts]", ge=0.5)
    still_s: float = spec(0.02, "no motion for this long is still [s]", gt=0.0, le=10.0)
    adapt: float = spec(0.3, "adaptation exponent gamma of the pulse gain [-]", ge=0.0, le=1.0)
    gain_min: float = spec(0.1, "the pulse gain's lower bound [-]", gt=0.0, le=1.0)
    gain_max: float = spec(20.0, "the pulse gain's upper bound [-]", ge=1.0, le=1e3)


class Mode(enum.IntEnum):
    """What the law does now (recorded as the signal ``mode``)."""

    COAST = 0  #: zero torque, waiting for the arm to be still
    PULSE = 1  #: firing the pulse
    REST = 2  #: still within the band


class Ev(enum.IntEnum):
    """Events, one per tick, the first that holds in this order."""

    PULSE_DONE = 0  #: the pulse's last tick has passed
    STILL_IN_BAND = 1  #: still, |e| within the band
    STILL_OUT_OF_BAND = 2  #: still, |e| beyond the band


#: mode -> {event: next mode}; events not listed keep the mode.
TRANSITIONS: dict[Mode, dict[Ev, Mode]] = {
    Mode.COAST: {Ev.STILL_IN_BAND: Mode.REST, Ev.STILL_OUT_OF_BAND: Mode.PULSE},
    Mode.PULSE: {Ev.PULSE_DONE: Mode.COAST},
    Mode.REST: {Ev.STILL_OUT_OF_BAND: Mode.PULSE},
}


class Impulsive:
    """Breakaway pulses sized by the Coulomb model, width adapted; see the module docstring."""

    name: ClassVar[str] = "impulsive"
    summary: ClassVar[str] = (
        "torque pulses sized to move the stuck arm by its error, zero torque between them, "
        "the width adapted (Yang and Tomizuka 1988)"
    )
    Params: ClassVar[type | None] = ImpulsiveParams
    uses: ClassVar[tuple[str, ...]] = (
        "model.inertia_kgm2", "model.*.fs_nm", "model.*.fc_nm", "controller.friction_set",
        "controller.torque_limit_nm", "encoder.counts_per_rev",
    )  # fmt: skip
    signals: ClassVar[tuple[Signal, ...]] = (
        Signal("u_pulse_nm", "pulse torque [Nm]", "u_pulse"),
        Signal("pulse_gain", "adapted gain kappa of the pulse's displacement [-]", "gain"),
        Signal("mode", "0 coast, 1 pulse, 2 rest [-]", "mode_value"),
    )

    def __init__(
        self,
        *,
        inertia_kgm2: float,
        fs_nm: tuple[float, float],
        fc_nm: tuple[float, float],
        torque_limit_nm: float,
        counts_per_rev: int,
        params: ImpulsiveParams,
    ) -> None:
        p = params
        self._J = inertia_kgm2
        self._fs = fs_nm
        self._fc = (max(fc_nm[0], 1e-9), max(fc_nm[1], 1e-9))
        self._limit = torque_limit_nm
        self._ratio = p.pulse_ratio
        self._rad_per_count = 2.0 * math.pi / counts_per_rev
        self._band = p.band_counts * self._rad_per_count
        self._adapt = p.adapt
        self._gmin = p.gain_min
        self._gmax = p.gain_max
        self.still = Stillness(counts_per_rev, p.detect_counts, p.still_s)
        self.mode = Mode.COAST
        self.mode_value = float(Mode.COAST)
        self.gain = 1.0
        self.u_pulse = 0.0
        self._ticks_left = 0
        self._start_count = 0.0
        self._wanted_rad = 0.0
        self._fired = False

    @classmethod
    def build(cls, cfg: Config, params: Any) -> Impulsive:
        p = params if params is not None else ImpulsiveParams()
        pos, neg = cfg.model.branches(FrictionSet(cfg.controller.friction_set))
        return cls(
            inertia_kgm2=cfg.model.inertia_kgm2,
            fs_nm=(pos.fs_nm, neg.fs_nm),
            fc_nm=(pos.fc_nm, neg.fc_nm),
            torque_limit_nm=cfg.controller.torque_limit_nm,
            counts_per_rev=cfg.encoder.counts_per_rev,
            params=p,
        )

    def reset(self, q_rad: float, t_s: float) -> None:
        self.still.reset(q_rad, t_s)
        self.mode = Mode.COAST
        self.mode_value = float(Mode.COAST)
        self.u_pulse = 0.0
        self._ticks_left = 0
        self._fired = False

    def _fire(self, e: float, dt_s: float) -> None:
        """Size the pulse for the error e [rad] (the arm is still)."""
        side = 0 if e > 0.0 else 1
        fs, fc, J = self._fs[side], self._fc[side], self._J
        floor = min(fs * 1.02 + 1e-6, self._limit)
        h = max(floor, min(self._ratio * fs, self._limit))
        d = self.gain * abs(e)
        h_dt = dt_s if dt_s > 0.0 else 1e-3
        # the width for d at height h, in whole ticks (at least one)
        k = (h - fc) * h / (2.0 * J * fc)
        n = max(1, round(math.sqrt(d / k) / h_dt)) if k > 0.0 else 1
        if n == 1:
            # one tick at h would move it too far: the height that moves it by d in one tick
            c = 2.0 * J * fc * d / (h_dt * h_dt)
            h = max(floor, min(h, 0.5 * (fc + math.sqrt(fc * fc + 4.0 * c))))
        self._ticks_left = n
        self.u_pulse = h if e > 0.0 else -h
        self._start_count = self.still.rest_count
        self._wanted_rad = abs(e)
        self._fired = True

    def _learn(self) -> None:
        """After a pulse, once the arm is still: adapt the gain from what it did."""
        moved = abs(self.still.rest_count - self._start_count) * self._rad_per_count
        ratio = self._wanted_rad / moved if moved > 0.0 else 4.0
        g = self.gain * ratio**self._adapt
        self.gain = self._gmin if g < self._gmin else (self._gmax if g > self._gmax else g)
        self._fired = False

    def update(self, q_rad: float, q_ref_rad: float, t_s: float, dt_s: float) -> float:
        st = self.still
        st.update(q_rad, t_s)
        # while still, the error of the mean count (noise averaged; a count is the floor
        # of the position, so the position is half a count above it)
        e = q_ref_rad - (st.rest_count + 0.5) * self._rad_per_count if st.stuck else 0.0
        mode = self.mode
        if mode is Mode.PULSE:
            ev: Ev | None = Ev.PULSE_DONE if self._ticks_left <= 0 else None
        elif st.stuck:
            band = self._band
            ev = Ev.STILL_IN_BAND if -band <= e <= band else Ev.STILL_OUT_OF_BAND
        else:
            ev = None
        nxt = None if ev is None else TRANSITIONS[mode].get(ev)
        if nxt is not None:
            if mode is Mode.COAST and self._fired:
                self._learn()
            if nxt is Mode.PULSE:
                self._fire(e, dt_s)
            elif nxt is Mode.COAST:
                self.u_pulse = 0.0
                st.restart(t_s)
            mode = self.mode = nxt
            self.mode_value = float(nxt)
        if mode is Mode.PULSE:
            self._ticks_left -= 1
            return self.u_pulse
        return 0.0
