"""The compiled kernels of :mod:`rt_ctrl.sim_plant.kernel` (imports numba: the extra ``fast``).

Imported only by :func:`rt_ctrl.sim_plant.kernel.compiled`, never where numba is absent.
Each function is the pure path's arithmetic operation for operation (the comparison is
in each docstring); ``py_func`` of each is the same code uncompiled. No ``fastmath``.
Cached with ``cache=True`` (see :mod:`rt_ctrl.sim_plant.kernel` for where).
"""

from __future__ import annotations

import math
from typing import Any

import numba

from rt_ctrl.friction.stribeck import NEWTON_LAST_STEP_RAD_S, NEWTON_MAX_ITER

_LAST = NEWTON_LAST_STEP_RAD_S
_MAX_ITER = NEWTON_MAX_ITER


def _jit(fn: Any) -> Any:
    try:
        return numba.njit(cache=True, fastmath=False)(fn)
    except RuntimeError:  # no cache locator (nothing writable): compile in each process
        return numba.njit(cache=False, fastmath=False)(fn)


@_jit
def slip_speed(pabs: float, j_h: float, k: Any, o: int) -> float:
    """:meth:`Stribeck.slip_speed` for the branch at offset ``o`` (0: positive, 6: negative)
    of the parameter row ``k``; the same operations in the same order."""
    fc = k[o + 1]
    dfs = k[o + 2]
    vs = k[o + 3]
    beta = k[o + 4]
    b = k[o + 5]
    a = j_h + b
    hi = (pabs - fc) / a
    lo = 0.0
    w = hi
    for _ in range(_MAX_ITER):
        s = w / vs
        if beta == 1.0:
            e = dfs * math.exp(-s)
            df = a - e / vs
        else:
            e = dfs * math.exp(-(s**beta))
            df = a - beta / vs * (s ** (beta - 1.0) if s > 0.0 else 0.0) * e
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
        if -_LAST <= dw <= _LAST:
            break
    return w


@_jit
def integrate_stribeck(
    q: float, v: float, tau: float, c: float, h: float, n: int, inertia: float, lag: float, k: Any
) -> tuple[float, float, float]:
    """:func:`rt_ctrl.sim_plant.moreau.integrate` for the Stribeck law of row ``k``."""
    j_h = inertia / h
    fs_p = k[0]
    fs_n = k[6]
    t_mean = c
    decay = 0.0
    if lag != 0.0:
        decay = math.exp(-h / lag)
    for _ in range(n):
        if lag != 0.0:
            t_mean = c + (tau - c) * lag / h * (1.0 - decay)
            tau = c + (tau - c) * decay
        else:
            tau = c
        p = j_h * v + t_mean
        if p >= 0.0:
            if p <= fs_p:
                v = 0.0
                continue
            v = slip_speed(p, j_h, k, 0)
        else:
            if -p <= fs_n:
                v = 0.0
                continue
            v = -slip_speed(-p, j_h, k, 6)
        q += h * v
    return q, v, tau


@_jit
def advance_rows(
    q: Any,
    v: Any,
    tau: Any,
    cmd: Any,
    live: Any,
    h: float,
    n: int,
    inertia: Any,
    lag: Any,
    k: Any,
) -> None:
    """Every live run of a batch through n substeps of h [s] with its (clamped) command held,
    in place; a run at rest with its torque settled inside its stiction band skips, exactly
    as :meth:`rt_ctrl.sim_plant.plant.Plant.advance` does. ``k``: one parameter row a run."""
    for i in range(q.shape[0]):
        if not live[i]:
            continue
        c = cmd[i]
        if v[i] == 0.0 and tau[i] == c and c <= k[i, 0] and c >= -k[i, 6]:
            continue
        q[i], v[i], tau[i] = integrate_stribeck(
            q[i], v[i], tau[i], c, h, n, inertia[i], lag[i], k[i]
        )
