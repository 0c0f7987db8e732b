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

from collections.abc import Sequence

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
