"""Reduced-order velocity observer, discretised exactly under a zero-order hold.

Continuous form (docs/model.md; the thesis' eq. 7 is garbled), on the compensated
model J q'' + b q' = u_c:

    qhat = z + L q
    z'   = -a qhat + u_c / J,      a = b/J + L

so that the error e = q' - qhat obeys e' = -a e when the model is exact: L sets
the decay rate a = b/J + L [1/s].

Discretisation: the feedback torque u_c really is held over a period, so it
enters by zero-order hold. For the measured position two holds are offered:

* ``zoh`` (default): q_k held over [t_k, t_k + h] too; the linear ODE in z is
  then solved exactly:

      z_{k+1} = Phi z_k + (1 - Phi) (-L q_k + u_c,k / (a J)),   Phi = exp(-a h)

  Because q is not constant but moves, this over-estimates a steady velocity by
  the factor 1 + L h / 2 (4 % at L = 80 /s and 1 kHz; tests/test_observer.py).

* ``foh``: q interpolated linearly between q_k and q_{k+1} (first-order hold),
  still solved exactly. The update of z_{k+1} then needs q_{k+1}, which is
  known when the tick at t_{k+1} runs: the firmware advances z at the start of
  each tick, so this stays causal. It removes the L h / 2 bias.

The step takes h as an argument; it never reads a clock.
"""

from __future__ import annotations

import math
from typing import Final

#: Step lengths whose coefficients an observer keeps (the lockstep loop's few float values).
COEF_CACHE: Final = 16


class ReducedOrderObserver:
    """State z of the observer; ``estimate(q)`` is qhat [rad/s], ``propagate`` advances z."""

    __slots__ = ("L", "_J", "_a", "_c", "_coef", "_h", "foh", "z")

    def __init__(self, inertia_kgm2: float, b_nms_rad: float, L: float, hold: str = "zoh") -> None:
        if inertia_kgm2 <= 0.0 or L <= 0.0:
            raise ValueError("observer needs J > 0 and L > 0")
        if hold not in ("zoh", "foh"):
            raise ValueError("hold must be 'zoh' or 'foh'")
        self.L = L
        self.foh = hold == "foh"
        self._J = inertia_kgm2
        self._a = b_nms_rad / inertia_kgm2 + L
        self._h = -1.0
        self._c = (0.0, 0.0, 0.0, 0.0)  # (Phi, c_q, c_q1, c_u) of the step length _h
        self._coef: dict[float, tuple[float, float, float, float]] = {}
        self.z = 0.0

    @property
    def decay_rate_per_s(self) -> float:
        """Rate a = b/J + L [1/s] at which the estimation error decays."""
        return self._a

    def reset(self, q_rad: float, qhat_rad_s: float = 0.0) -> None:
        """Start so that the estimate at q_rad is qhat_rad_s (0: assumed at rest)."""
        self.z = qhat_rad_s - self.L * q_rad

    def estimate(self, q_rad: float) -> float:
        """Velocity estimate qhat [rad/s] for the measured position q_rad."""
        return self.z + self.L * q_rad

    def propagate(self, q_rad: float, uc_nm: float, h_s: float, q_next_rad: float = 0.0) -> float:
        """Advance z over h_s [s]: uc_nm held; q_rad held (zoh) or ramping to q_next_rad (foh).

        Returns the new estimate at q_next_rad (:meth:`estimate`, the same arithmetic), so
        that a law's tick needs one call (meaningless where q_next_rad is not given)."""
        if h_s != self._h:
            # Only when the step changes: k h - (k - 1) h takes a few values in floats,
            # which alternate (kept; a wall-clock loop's jittery steps are not: bounded);
            # at 1 kHz in lockstep 17 values, a change on about half of the ticks.
            self._h = h_s
            coef = self._coef.get(h_s)
            if coef is None:
                if len(self._coef) >= COEF_CACHE:
                    self._coef.clear()
                coef = self._coef[h_s] = self.coefficients(h_s)
            self._c = coef
        phi, cq, cq1, cu = self._c
        z = phi * self.z + cq * q_rad + cq1 * q_next_rad + cu * uc_nm
        self.z = z
        return z + self.L * q_next_rad

    def coefficients(self, h_s: float) -> tuple[float, float, float, float]:
        """(Phi, c_q, c_q1, c_u) of a step of h_s [s]: z' = Phi z + c_q q + c_q1 q_next + c_u u_c
        (the batched firmware of :mod:`rt_ctrl.simulation.batched` uses the same numbers)."""
        a = self._a
        L = self.L
        phi = math.exp(-a * h_s)
        cu = (1.0 - phi) / (a * self._J)
        if self.foh:
            # integral of exp(-a (h - s)) * s / h over the step, times -a L
            ramp = L * (1.0 - (1.0 - phi) / (a * h_s))
            return phi, -L * (1.0 - phi) + ramp, -ramp, cu
        return phi, -(1.0 - phi) * L, 0.0, cu
