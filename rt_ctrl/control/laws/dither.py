"""``dither``: the seed's PD plus a high-frequency torque that keeps friction from sticking.

After the survey of Armstrong-Helouvry, Dupont and Canudas de Wit (Automatica 30(7),
1994, sec. 5.1.2) and Zames and Shneydor ("Dither in nonlinear systems", IEEE TAC
21(5), 1976): a periodic torque well above the loop's bandwidth keeps the contact
breaking away, so that the loop sees friction averaged over the dither period
("smoothed") instead of stiction. Per tick, e = q_ref - q:

    u = kp e - kd qhat + A sin(2 pi f t)        qhat = L s / (s + L) q  (no model)

It needs an amplitude above a threshold: the arm moves only while |kp e + A| exceeds
the breakaway torque Fs, so with A below Fs it still sticks wherever kp |e| < Fs - A
(a rest error up to (Fs - A) / kp), and with A at or above Fs it never rests: it
vibrates about the set-point by about A / (J (2 pi f)^2) and pays for it in torque:
A^2 / 2 of u^2 for every second it runs. The frequency trades that vibration (1.2
counts at A = 0.6 Nm, f = 100 Hz on the thesis arm) against how far the averaging
goes: the arm's own vibration speed A / (J 2 pi f) must exceed the speeds at which it
should move, or the averaged friction acts as a strong damper, 2 F / (pi A / (J 2 pi f))
[Nm s/rad], and the PD drags the arm in over tens of seconds. The search of
docs/strategies.md chose A = 0.8 Nm at f = 10 Hz (vibration 160 counts); f is limited
by the control rate (a sine needs at least four ticks).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

from rt_ctrl.config import Config
from rt_ctrl.control.law import Signal
from rt_ctrl.control.laws.pd_fc import QHAT
from rt_ctrl.control.motion import velocity_filter
from rt_ctrl.errors import ConfigError
from rt_ctrl.params import spec

#: the shared keys of a law on the seed's PD with the model-free velocity
PD_KEYS = ("controller.kp", "controller.kd", "controller.L", "controller.observer_hold")


@dataclass(frozen=True)
class DitherParams:
    """Section ``controller.dither``."""

    amplitude_nm: float = spec(0.8, "dither torque amplitude A [Nm]", ge=0.0, le=1e3)
    frequency_hz: float = spec(10.0, "dither frequency f [Hz]", gt=0.0, le=1e5)


class Dither:
    """PD plus A sin(2 pi f t); see the module docstring."""

    name: ClassVar[str] = "dither"
    summary: ClassVar[str] = (
        "the seed's PD plus a sinusoidal dither torque A sin(2 pi f t): friction smoothed "
        "when A exceeds the breakaway torque"
    )
    Params: ClassVar[type | None] = DitherParams
    uses: ClassVar[tuple[str, ...]] = (*PD_KEYS, "loop.rate_hz")
    signals: ClassVar[tuple[Signal, ...]] = (
        QHAT,
        Signal("u_dither_nm", "dither torque A sin(2 pi f t) [Nm]", "u_dither"),
    )

    def __init__(
        self, *, kp: float, kd: float, L: float, hold: str, amplitude_nm: float, frequency_hz: float
    ) -> None:
        self.kp = kp
        self.kd = kd
        self.amplitude = amplitude_nm
        self._omega = 2.0 * math.pi * frequency_hz
        self.velocity = velocity_filter(L, hold)
        self._q = 0.0
        self.qhat = 0.0
        self.u_dither = 0.0

    @classmethod
    def build(cls, cfg: Config, params: Any) -> Dither:
        p = params if params is not None else DitherParams()
        rate = cfg.loop.rate_hz
        if p.frequency_hz > rate / 4.0:
            raise ConfigError(
                "config",
                "controller.dither.frequency_hz",
                f"at most a quarter of loop.rate_hz = {rate / 4.0:g} Hz, got {p.frequency_hz:g}",
            )
        c = cfg.controller
        return cls(
            kp=c.kp, kd=c.kd, L=c.L, hold=c.observer_hold,
            amplitude_nm=p.amplitude_nm, frequency_hz=p.frequency_hz,
        )  # fmt: skip

    def reset(self, q_rad: float, t_s: float) -> None:
        self.velocity.reset(q_rad)
        self._q = q_rad

    def update(self, q_rad: float, q_ref_rad: float, t_s: float, dt_s: float) -> float:
        vel = self.velocity
        if dt_s > 0.0:
            vel.propagate(self._q, 0.0, dt_s, q_rad)
        self._q = q_rad
        qhat = vel.estimate(q_rad)
        d = self.amplitude * math.sin(self._omega * t_s)
        self.qhat = qhat
        self.u_dither = d
        return self.kp * (q_ref_rad - q_rad) - self.kd * qhat + d
