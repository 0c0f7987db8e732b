"""What the dynamic friction laws share: the ``model.dynamic`` section and the substep solve.

The dynamic laws (``dahl``, ``lugre``, ``bliman_sorine``; docs/friction_models.md) read
the ``model`` section's per-direction Stribeck parameters like the static laws and
their dynamic parameters from one shared section, ``model.dynamic`` (:class:`DynamicParams`).

**The substep** (:meth:`~rt_ctrl.friction.law.DynamicFrictionLaw.state_step`). Over a
substep h the torque T is held; the unknown is the velocity w at its end, the velocity
is linear over the step (midpoint m = (v + w)/2). Each law writes its state at the end
of the step in closed form as a function of w: the exact solution of its state
equation over h with the velocity held at m (an exponential update; LuGre's bristle
equation z' = m - lambda(m) z is linear in z for a held m, Dahl's and Bliman-Sorine's
are exact along the distance h |m| for any m), and the friction's mean over the step.
Then the momentum balance, implicit in w,

    R(w) = (J/h) (w - v) + F(w) - T = 0,     F = the friction over the step at the new state,

is one scalar equation, solved by :func:`solve_substep`: Newton from w = v inside a
bracket that is known in advance (the friction is bounded, see :func:`bracket`), with
bisection where Newton would leave it. R is continuous (the states' updates are
continuous in w, including m = 0 where |m| has a kink), so a root always exists. The
step is exact in the stiff state: stable at any h (the state's time constant of
microseconds at sigma0 = 1e5 never limits it) and second order for Dahl and LuGre
(measured against the Radau reference: docs/friction_models.md,
benchmarks/bench_friction_laws.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from rt_ctrl.params import spec

if TYPE_CHECKING:
    import numpy as np

#: Newton stops after a step below this [rad/s]; its convergence is quadratic near the
#: root, so the error left is of the order of this squared times R''/R'.
STEP_TOL_RAD_S = 1e-8
MAX_ITER = 60

_STIFF = "a stiffer presliding than 1e9 Nm/rad is no longer resolved in double precision"


class SlidesAsSteady:
    """What a dynamic law's sliding is: its steady-state static law's (``steady``). The
    kernel solves a slip with these; the state's own dynamics are the law's."""

    steady: Any  #: the steady-state static law (Coulomb-viscous or Stribeck)

    def dry(self, v: float) -> float:
        return self.steady.dry(v)

    def dry_array(self, v: np.ndarray) -> np.ndarray:
        return self.steady.dry_array(v)

    def slip_force(self, v: float) -> float:
        return self.steady.slip_force(v)

    def slip_force_array(self, v: np.ndarray) -> np.ndarray:
        return self.steady.slip_force_array(v)

    def slip_speed(self, pabs: float, j_h: float, positive: bool) -> float:
        return self.steady.slip_speed(pabs, j_h, positive)

    def slip_speed_array(self, pabs: np.ndarray, j_h: float, positive: np.ndarray) -> np.ndarray:
        return self.steady.slip_speed_array(pabs, j_h, positive)


@dataclass(frozen=True)
class DynamicParams:
    """Section ``model.dynamic``: the dynamic friction laws' own parameters.

    sigma0 is the presliding (bristle) stiffness: an arm at rest under a torque T below
    breakaway deflects by about T / sigma0. The defaults put that at about one count
    of the 17-bit encoder at the breakaway torque (0.54 Nm / 1e4 Nm/rad = 5.4e-5 rad,
    1.1 counts) and damp the bristles' presliding oscillation (sqrt(sigma0 / J) = 620
    rad/s with J = 0.026) at a damping ratio of 0.5, as Canudas de Wit et al. 1995 do.
    """

    sigma0_nm_rad: float = spec(
        1e4, "presliding stiffness sigma0 [Nm/rad] (dahl's sigma, lugre's sigma0)",
        gt=0.0, le=1e9, why=_STIFF,
    )  # fmt: skip
    sigma1_nms_rad: float = spec(
        16.0, "bristle damping sigma1 [Nm s/rad] (lugre)", ge=0.0, le=1e6,
        why="damping beyond 1e6 Nm s/rad is no bristle of an arm",
    )  # fmt: skip
    alpha: float = spec(
        1.0, "Dahl's shape exponent alpha [-] (dahl: 1 = the classical model)",
        gt=0.0, le=10.0, why="Dahl's stress-strain shapes lie in 0.5..2",
    )  # fmt: skip
    bs_eps_rad: float = spec(
        2e-4, "Bliman-Sorine: presliding distance eps_f of the slow model [rad]",
        gt=0.0, le=1.0, why="a presliding distance beyond 1 rad is sliding",
    )  # fmt: skip
    bs_eta: float = spec(
        0.1, "Bliman-Sorine: the fast model's distance as a share eta of eps_f [-]",
        gt=0.0, lt=1.0, why="the fast model must be faster than the slow one",
    )  # fmt: skip


def bracket(v: float, torque_nm: float, j_h: float, f_max: float) -> tuple[float, float]:
    """(lo, hi) with R(lo) <= 0 <= R(hi) when |F| <= f_max and F's viscous part has the
    sign of w: ``j_h (w - v) - T`` alone must then reach -f_max and +f_max."""
    lo = v + (torque_nm - f_max) / j_h
    hi = v + (torque_nm + f_max) / j_h
    return (lo if lo < 0.0 else 0.0), (hi if hi > 0.0 else 0.0)


def solve_substep(
    residual: Callable[..., tuple[float, float]],
    args: tuple[Any, ...],
    v: float,
    lo: float,
    hi: float,
) -> float:
    """The root w of ``residual(w, *args) -> (R, dR/dw)`` in [lo, hi], from w = v.

    Safeguarded Newton: each residual narrows the bracket; a Newton step that leaves it
    (or a non-positive slope, where R is not monotone) is replaced by bisection.
    """
    w = v if lo <= v <= hi else 0.5 * (lo + hi)
    for _ in range(MAX_ITER):
        r, dr = residual(w, *args)
        if r > 0.0:
            hi = w
        elif r < 0.0:
            lo = w
        else:
            return w
        w_new = w - r / dr if dr > 0.0 else 0.5 * (lo + hi)
        if not lo <= w_new <= hi:
            w_new = 0.5 * (lo + hi)
        dw = w_new - w
        w = w_new
        if -STEP_TOL_RAD_S <= dw <= STEP_TOL_RAD_S:
            break
    return w


#: below this x, (1 - e^-x)/x and the rest by their series: the truncation (x^5/720) is
#: below 1e-18 there, where the closed forms lose 1e-16/x
SERIES_BELOW = 1e-3


def relax(x: float) -> tuple[float, float, float, float]:
    """(f, f2, f', f2') for x >= 0: f = (1 - e^-x)/x, f2 = (1 - f)/x and their slopes.

    A state relaxing at rate lambda towards a held target over h (x = lambda h) ends at
    ``e z0 + (1 - e) target`` (e = 1 - x f) and its mean over the step is
    ``f z0 + (1 - f) target``: the exact update and the exact impulse of its force.
    """
    if x < SERIES_BELOW:  # their series: the closed forms lose digits near 0
        f = 1.0 - x * (0.5 - x * ((1.0 / 6.0) - x * ((1.0 / 24.0) - x * (1.0 / 120.0))))
        f2 = 0.5 - x * ((1.0 / 6.0) - x * ((1.0 / 24.0) - x * ((1.0 / 120.0) - x * (1.0 / 720.0))))
        return (
            f,
            f2,
            -0.5 + x * ((1.0 / 3.0) - x * (0.125 - x * (1.0 / 30.0))),
            -(1.0 / 6.0) + x * ((1.0 / 12.0) - x * (1.0 / 40.0)),
        )
    f = -math.expm1(-x) / x
    f2 = (1.0 - f) / x
    df = (1.0 - x * f - f) / x
    return f, f2, df, (-df - f2) / x
