"""The Stribeck law's slip speed over one Moreau substep: the Newton solve both plants call.

:meth:`rt_ctrl.friction.stribeck.Stribeck.slip_speed` (what ``moreau.integrate`` calls, the
pure plant) and :class:`rt_ctrl.sim_plant.stribeck_substeps.StribeckSubsteps` (the
compiled tick's plant) both call :func:`slip_speed`: one implementation of the solve. It is
its own module so that the compiled tick (:mod:`rt_ctrl.native`) compiles it with the
plant: there a call of it is a C call, and its arithmetic C doubles calling the C
library's ``exp`` and ``pow`` (``math.pow``, the same C ``pow`` as ``**`` on floats, which
mypyc would leave a generic call). numba's kernel (sim_plant/kernel_numba.py) keeps its
own copy, since numba cannot compile a compiled module; tests/test_kernel.py holds the two
to the same bits.
"""

from __future__ import annotations

from math import exp, pow
from typing import Final

#: Newton stops after a step below this [rad/s]: convergence is quadratic, so the
#: error left is about step**2 / vs, below 1e-14 rad/s.
NEWTON_LAST_STEP_RAD_S: Final = 1e-8
NEWTON_MAX_ITER: Final = 60


def slip_speed(
    pabs: float, j_h: float, fc: float, dfs: float, vs: float, beta: float, b: float
) -> float:
    """w > 0 [rad/s] with (J/h + b) w + Fc + (Fs - Fc) exp(-(w/vs)**beta) = pabs (> Fs).

    ``j_h`` is J/h [Nm s/rad], the branch's constants Fc [Nm], Fs - Fc [Nm], vs [rad/s],
    beta [-] and b [Nm s/rad]. The root ignoring the Stribeck excess is an upper bound
    (g >= Fc) and the residual is convex in w, so Newton from there descends
    monotonically; a bisection bracket guards beta < 1 and a step beyond the uniqueness
    bound (the plant's innermost loop calls this once a slipping substep: no call inside).
    """
    a = j_h + b
    hi = (pabs - fc) / a
    lo = 0.0
    w = hi
    for _ in range(NEWTON_MAX_ITER):
        s = w / vs
        if beta == 1.0:  # the identified case: spare two powers per iteration
            e = dfs * exp(-s)
            df = a - e / vs
        else:
            e = dfs * exp(-pow(s, beta))
            df = a - beta / vs * (pow(s, beta - 1.0) if s > 0.0 else 0.0) * e
        f = a * w + fc + e - pabs
        if f > 0.0:
            hi = w
        else:
            lo = w
        w_new = w - f / df if df > 0.0 else 0.5 * (lo + hi)
        if not lo <= w_new <= hi:
            w_new = 0.5 * (lo + hi)
        dw = w_new - w
        w = w_new
        if -NEWTON_LAST_STEP_RAD_S <= dw <= NEWTON_LAST_STEP_RAD_S:
            break
    return w
