"""Set-point generator q_ref(t) [rad]: hold, step, ramp, sine, point-to-point moves.

The shape is chosen once at construction (``value`` is the shape's own function,
no string or code compared every tick); ``value(t)`` is plain float arithmetic on the
time given.

``p2p`` moves from ``offset`` to ``offset + amplitude`` and back, again and again:
each move is a minimum-jerk profile of ``move_s`` (Flash and Hogan, J. Neurosci. 5,
1985: s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5, so velocity and acceleration are zero
at both ends; peak speed 1.875 amplitude / move_s), then a dwell of ``dwell_s``.
"""

from __future__ import annotations

import math

from rt_ctrl.config import ReferenceConfig

_HOLD, _STEP, _RAMP, _SINE, _P2P = range(5)
_sin = math.sin
_KINDS = {"hold": _HOLD, "step": _STEP, "ramp": _RAMP, "sine": _SINE, "p2p": _P2P}


class Reference:
    """q_ref(t) for t [s]; before ``start_s`` every shape sits at ``offset_rad``."""

    __slots__ = (
        "_amp", "_dwell", "_kind", "_move", "_offset", "_omega", "_rate", "_start", "value",
    )  # fmt: skip

    def __init__(self, cfg: ReferenceConfig) -> None:
        self._kind = _KINDS[cfg.kind]
        self._offset = cfg.offset_rad
        self._amp = cfg.amplitude_rad
        self._rate = cfg.rate_rad_s
        self._omega = 2.0 * math.pi * cfg.frequency_hz
        self._start = cfg.start_s
        self._move = cfg.move_s
        self._dwell = cfg.dwell_s
        #: ``value(t_s)``: q_ref [rad] at time t_s [s], the shape's own function (chosen
        #: here, once: the tick calls it without a dispatch on the kind)
        self.value = (self._hold, self._step, self._ramp, self._sine, self._p2p)[self._kind]

    @property
    def period_s(self) -> float | None:
        """The period of a repeating shape [s] (sine, p2p), None for the others."""
        if self._kind == _SINE and self._omega > 0.0:
            return 2.0 * math.pi / self._omega
        if self._kind == _P2P:
            return 2.0 * (self._move + self._dwell)
        return None

    def _hold(self, t_s: float) -> float:
        return self._offset

    def _step(self, t_s: float) -> float:
        return self._offset if t_s < self._start else self._offset + self._amp

    def _ramp(self, t_s: float) -> float:
        if t_s < self._start:
            return self._offset
        return self._offset + self._rate * (t_s - self._start)

    def _sine(self, t_s: float) -> float:
        if t_s < self._start:
            return self._offset
        return self._offset + self._amp * _sin(self._omega * (t_s - self._start))

    def _p2p(self, t_s: float) -> float:
        # out, dwell, back, dwell
        if t_s < self._start:
            return self._offset
        half = self._move + self._dwell
        phase = math.fmod(t_s - self._start, 2.0 * half)
        back = phase >= half
        if back:
            phase -= half
        if phase >= self._move:
            s = 1.0
        else:
            x = phase / self._move
            s = x * x * x * (10.0 + x * (-15.0 + 6.0 * x))
        return self._offset + self._amp * (1.0 - s if back else s)
