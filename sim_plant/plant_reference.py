"""Event-driven reference integrator for the arm under a piecewise-constant torque.

The accurate reference of docs/model.md: integrate each slip phase as the smooth ODE
(classical RK4 on :func:`sim_plant.plant.slip_rhs`), locate v = 0 to within
``tol_s`` by bisection on the step length, then apply the stick test exactly:
the arm stays stuck while the torque is inside the breakaway band of the
direction it pushes, and starts slipping in the direction of the torque
otherwise. Slow (tens of RK4 steps per millisecond), for tests and benchmarks,
never for the loop.

Limits: no drive lag (``torque_lag_s`` must be 0, so the torque is constant over
each period and a stuck phase lasts to the end of its period); the torque limit
of the params applies.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from rt_ctrl.sim_plant.plant import PlantParams, slip_rhs


def _rk4(q: float, v: float, u: float, h: float, p: PlantParams) -> tuple[float, float]:
    def f(qq: float, vv: float) -> tuple[float, float]:
        # without lag the applied torque (the state's third entry) is the command itself
        dq, dv, _ = slip_rhs(0.0, (qq, vv, u), u, p)
        return dq, dv

    k1q, k1v = f(q, v)
    k2q, k2v = f(q + h / 2 * k1q, v + h / 2 * k1v)
    k3q, k3v = f(q + h / 2 * k2q, v + h / 2 * k2v)
    k4q, k4v = f(q + h * k3q, v + h * k3v)
    return (
        q + h / 6 * (k1q + 2 * k2q + 2 * k3q + k4q),
        v + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v),
    )


def _slip_until(
    q: float, v: float, u: float, span: float, h: float, tol_s: float, p: PlantParams
) -> tuple[float, float, float]:
    """Slip with v != 0 for at most span [s]; returns (q, v, time used). v = 0 on a stop."""
    s = 1.0 if v > 0.0 else -1.0
    used = 0.0
    while used < span:
        dt = min(h, span - used)
        q1, v1 = _rk4(q, v, u, dt, p)
        if s * v1 > 0.0:
            q, v, used = q1, v1, used + dt
            continue
        lo, hi = 0.0, dt  # v crosses zero inside this step: bisect its length
        while hi - lo > tol_s:
            mid = 0.5 * (lo + hi)
            if s * _rk4(q, v, u, mid, p)[1] > 0.0:
                lo = mid
            else:
                hi = mid
        q, _ = _rk4(q, v, u, hi, p)
        return q, 0.0, used + hi
    return q, v, used


def simulate(
    p: PlantParams,
    torques_nm: Sequence[float],
    period_s: float,
    q0_rad: float = 0.0,
    v0_rad_s: float = 0.0,
    h_s: float = 2e-5,
    tol_s: float = 1e-12,
) -> list[tuple[float, float]]:
    """(q, v) at the end of each period, torque ``torques_nm[k]`` held over period k."""
    if p.torque_lag_s != 0.0:
        raise ValueError("the event-driven reference supports torque_lag_s = 0 only")
    lim = p.torque_limit_nm
    q, v = float(q0_rad), float(v0_rad_s)
    out: list[tuple[float, float]] = []
    for u_cmd in torques_nm:
        u = max(-lim, min(lim, u_cmd))
        left = period_s
        while left > tol_s:
            if v == 0.0:
                fs = p.friction.fs_pos_nm if u >= 0.0 else p.friction.fs_neg_nm
                if abs(u) <= fs:
                    break  # stuck for the rest of the period: the torque is constant
                # breakaway: start an infinitesimal slip in the direction of the torque
                v = 1e-300 if u > 0.0 else -1e-300
            q, v, used = _slip_until(q, v, u, left, h_s, tol_s, p)
            left -= used
        out.append((q, v))
    return out


def simulate_states(
    p: PlantParams,
    torques_nm: Sequence[float],
    period_s: float,
    q0_rad: float = 0.0,
    v0_rad_s: float = 0.0,
    rtol: float = 1e-11,
) -> list[tuple[float, float]]:
    """(q, v) at the end of each period for a friction law with internal states.

    The reference of :func:`rt_ctrl.sim_plant.moreau.integrate_states`: the smooth ODE
    q' = v, J v' = tau - F(v, state), state' = law.state_rhs(v, state) (no stiction to
    locate: the dynamic laws are single-valued) by scipy's Radau (implicit, order 5,
    for the stiff state) at tolerance ``rtol``, restarted at each period's torque and
    wherever v changes sign (|v| has a kink there). No drive lag.
    """
    import numpy as np
    from scipy.integrate import solve_ivp

    law: Any = p.friction
    if not law.n_states:
        raise ValueError("simulate_states is the reference of the laws with internal states")
    if p.torque_lag_s != 0.0:
        raise ValueError("the reference supports torque_lag_s = 0 only")
    J, lim = p.inertia_kgm2, p.torque_limit_nm
    y = np.array([q0_rad, v0_rad_s, *(law.steady_state(v0_rad_s) if v0_rad_s else
                                        law.initial_state())], dtype=float)  # fmt: skip
    z_scale = max(p.friction.fs_pos_nm, p.friction.fs_neg_nm) / max(
        getattr(law, "sigma0_nm_rad", 1.0), 1e-300
    )
    atol = np.array([1e-13, 1e-11, *([1e-9 * z_scale] * law.n_states)])
    out: list[tuple[float, float]] = []

    def rhs(_t: float, x: np.ndarray, u: float) -> list[float]:
        st = tuple(x[2:])
        return [x[1], (u - law.state_force(x[1], st)) / J, *law.state_rhs(x[1], st)]

    def reversal(_t: float, x: np.ndarray, u: float) -> float:
        return float(x[1])

    reversal.terminal = True  # type: ignore[attr-defined]
    for u_cmd in torques_nm:
        u = max(-lim, min(lim, float(u_cmd)))
        t0 = 0.0
        while period_s - t0 > 1e-15:
            sol = solve_ivp(
                rhs, (t0, period_s), y, method="Radau", rtol=rtol, atol=atol, args=(u,),
                events=reversal if y[1] != 0.0 else None,
            )  # fmt: skip
            y = sol.y[:, -1].copy()
            if sol.status == 1:  # v reached 0: restart on the other side of the kink
                t0 = float(sol.t_events[0][0])
                y[1] = 0.0
                # leave v = 0 without the event firing again at once
                dv = (u - law.state_force(0.0, tuple(y[2:]))) / J
                if dv == 0.0:
                    t0 = period_s  # at rest in equilibrium for the rest of the period
                    break
                y[1] = math.copysign(1e-300, dv)
            else:
                t0 = period_s
        out.append((float(y[0]), float(y[1])))
    return out
