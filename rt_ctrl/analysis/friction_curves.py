"""A friction law on its own: its steady-state curve and its hysteresis loop under imposed motion.

What the seed's Figs. 2.4 and 2.5 show, for any law of the registry
(``rt-ctrl analyze friction``, docs/friction_models.md):

* :func:`steady_state_curve`: F at constant velocities v. For a law with internal
  states it is what the friction settles at after a long slide at v: the state
  integrated at constant v (scipy's Radau: the bristle equations are stiff) until its
  force no longer changes; a static law's is its slip friction.
* :func:`hysteresis_loop`: the friction under the imposed motion q = A sin(2 pi f t)
  (the arm's inertia plays no part: q is given). The state is integrated from the
  unloaded contact at q = 0 period after period, each period in three pieces on
  which the direction of motion does not change (|v| has a kink at the reversals),
  until the state at a period's end repeats; the last period is the loop. Its
  closed integral of F dq [J] is integrated with the state (E' = F v), its peak is
  the largest F of the period.

Sign convention: F opposes motion (F > 0 while v > 0), in Nm; q in rad, v in rad/s.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rt_ctrl.errors import LawError
from rt_ctrl.friction.law import FrictionLaw

#: tolerance of the state's integration (relative; absolute scaled by the state's size)
RTOL = 1e-11
#: a loop has converged when its state at the period's end changes by less than this
#: share of its scale from one period to the next
LOOP_TOL = 1e-12
MAX_PERIODS = 400
#: samples of the last period kept (the plot, the JSON's ``loop``)
LOOP_SAMPLES = 400


def _state_scale(law: FrictionLaw) -> float:
    """A size of the law's states for absolute tolerances: the state at steady sliding."""
    dyn: Any = law
    sizes = [abs(x) for v in (1.0, -1.0) for x in dyn.steady_state(v)]
    return max(max(sizes, default=0.0), 1e-300)


def steady_state_force(law: FrictionLaw, v: float) -> float:
    """The friction [Nm] after a long slide at constant v != 0 (module doc)."""
    if v == 0.0:
        raise ValueError("the steady state is taken at v != 0")
    if not law.n_states:
        return law.slip_force(v)
    dyn: Any = law
    y = np.array(dyn.initial_state(), dtype=float)
    atol = LOOP_TOL * _state_scale(law)

    def rhs(_t: float, x: np.ndarray) -> tuple[float, ...]:
        return dyn.state_rhs(v, tuple(x))

    force = dyn.state_force(v, tuple(y))
    # a presliding distance at most once the contact slides is ~ the state's scale over
    # its stiffness; integrate in chunks of travelled distance until F stops changing
    span = 1e-3 / abs(v)
    from scipy.integrate import solve_ivp  # 0.4 s of import: not on every command's start

    for _ in range(200):
        sol = solve_ivp(rhs, (0.0, span), y, method="LSODA", rtol=RTOL, atol=atol)
        if not sol.success:  # pragma: no cover - a law whose state equation blows up
            raise LawError(f"friction law {law.name}: steady state at v = {v:g}: {sol.message}")
        y = sol.y[:, -1]
        new = dyn.state_force(v, tuple(y))
        if abs(new - force) <= 1e-14 * max(abs(new), 1e-300):
            return float(new)
        force = new
        span *= 2.0
    return float(force)


def steady_state_curve(law: FrictionLaw, speeds: Sequence[float]) -> list[tuple[float, float]]:
    """(v, F) pairs at the given speeds (each != 0)."""
    return [(float(v), steady_state_force(law, float(v))) for v in speeds]


def speeds(v_min: float, v_max: float, n: int) -> list[float]:
    """n log-spaced speeds from v_min to v_max and their negatives, ascending."""
    pos = np.geomspace(v_min, v_max, n)
    return [*(-pos[::-1]).tolist(), *pos.tolist()]


@dataclass(frozen=True)
class Loop:
    """The converged hysteresis loop of one period of q = A sin(2 pi f t)."""

    amplitude_rad: float
    frequency_hz: float
    periods: int  #: periods integrated until the state repeated (the last is the loop)
    peak_nm: float  #: max F over the last period
    area_j: float  #: the closed integral of F dq over the last period [J]
    t_s: np.ndarray  #: sample times within the last period [s] (from its start)
    q_rad: np.ndarray
    v_rad_s: np.ndarray
    force_nm: np.ndarray


def hysteresis_loop(
    law: FrictionLaw, amplitude_rad: float, frequency_hz: float, samples: int = LOOP_SAMPLES
) -> Loop:
    """The converged loop of ``law`` under q = A sin(2 pi f t) (module doc)."""
    if not (amplitude_rad > 0.0 and frequency_hz > 0.0):
        raise ValueError("the loop needs an amplitude > 0 and a frequency > 0")
    A, w = amplitude_rad, 2.0 * math.pi * frequency_hz
    period = 1.0 / frequency_hz
    dyn: Any = law
    n = law.n_states

    def vel(t: float) -> float:
        return A * w * math.cos(w * t)

    def force(t: float, x: Any) -> float:
        v = vel(t)
        return dyn.state_force(v, tuple(x[:n])) if n else law.slip_force(v) if v else 0.0

    def rhs(t: float, x: np.ndarray) -> list[float]:
        v = vel(t)
        st = tuple(x[:n])
        f = dyn.state_force(v, st) if n else (law.slip_force(v) if v else 0.0)
        return [*(dyn.state_rhs(v, st) if n else ()), f * v]

    scale = _state_scale(law) if n else 1.0
    atol = np.array([*([LOOP_TOL * scale] * n), 1e-16])
    # the direction of motion changes at T/4 and 3T/4: integrate between them
    cuts = (0.0, 0.25 * period, 0.75 * period, period)
    y = np.array([*(dyn.initial_state() if n else ()), 0.0], dtype=float)
    t_fine = np.linspace(0.0, period, samples + 1)
    last: list[Any] = []
    periods = 0
    from scipy.integrate import solve_ivp  # 0.4 s of import: not on every command's start

    for periods in range(1, MAX_PERIODS + 1):
        start = y.copy()
        y[-1] = 0.0
        pieces = []
        for a, b in itertools.pairwise(cuts):
            sol = solve_ivp(rhs, (a, b), y, method="LSODA", rtol=RTOL, atol=atol, dense_output=True)
            if not sol.success:  # pragma: no cover
                raise LawError(f"friction law {law.name}: the loop's integration: {sol.message}")
            pieces.append(sol)
            y = sol.y[:, -1].copy()
        last = pieces
        if n == 0 or (periods > 1 and float(np.max(np.abs(y[:n] - start[:n]))) <= LOOP_TOL * scale):
            break
    # samples of the last period, and the ends of its pieces (where a Dahl loop peaks)
    xs = np.empty((len(t_fine), n))
    for i, t in enumerate(t_fine):
        k = 0 if t <= cuts[1] else (1 if t <= cuts[2] else 2)
        xs[i] = last[k].sol(t)[:n]
    f = np.array([force(t, x) for t, x in zip(t_fine, xs, strict=True)])
    ends = [force(p.t[-1], p.y[:n, -1]) for p in last] + [force(0.0, last[0].y[:n, 0])]
    return Loop(
        amplitude_rad=A,
        frequency_hz=frequency_hz,
        periods=periods,
        peak_nm=float(max(float(f.max()), *ends)),
        area_j=float(y[-1]),
        t_s=t_fine,
        q_rad=A * np.sin(w * t_fine),
        v_rad_s=A * w * np.cos(w * t_fine),
        force_nm=f,
    )
