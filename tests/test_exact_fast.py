"""The event-driven reference's own DOP853 (rt_ctrl/simulation/dop853.py) against scipy's
solve_ivp: the same method step for step, so the same steps, events and numbers to
rounding; and the reference's results with either solver."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from rt_ctrl.analysis.equilibrium import ClosedLoopParams
from rt_ctrl.config import Config
from rt_ctrl.simulation import dop853
from rt_ctrl.simulation import exact as el


def scipy_solve(f, t0, y0, t_end, *, rtol, atol, max_step=math.inf, events=(), t_eval=None):
    """dop853.solve's interface on solve_ivp (the solver the reference used before)."""

    def fun(t, y):
        return list(f(t, *y))

    def wrap(ev):
        if ev.index is not None:

            def g(t, y):
                return y[ev.index]
        else:

            def g(t, y):
                return ev.fn(t, tuple(y), f(t, *y) if ev.uses_rhs else None)

        g.terminal = ev.terminal
        g.direction = ev.direction
        return g

    sol = solve_ivp(
        fun, (t0, t_end), list(y0), method="DOP853", rtol=rtol, atol=atol,
        max_step=max_step, events=[wrap(e) for e in events] or None, t_eval=t_eval,
    )  # fmt: skip
    out = dop853.Solution(
        t=[float(x) for x in sol.t],
        y=[tuple(float(v) for v in col) for col in np.reshape(sol.y, (len(y0), -1)).T],
        t_events=[[float(x) for x in te] for te in (sol.t_events or [])],
        y_events=[[tuple(float(v) for v in row) for row in ye] for ye in (sol.y_events or [])],
        status=sol.status,
        message=sol.message,
    )
    return out


def _oscillator(t, x, v, w):
    return (v, -x - 0.1 * v, 0.0 * w)


def test_the_same_steps_and_values_as_solve_ivp_on_a_damped_oscillator() -> None:
    kw = {"rtol": 1e-10, "atol": 1e-13, "max_step": 0.5}
    ours = dop853.solve(_oscillator, 0.0, (1.0, 0.0, 0.0), 30.0, **kw)
    ref = solve_ivp(
        lambda t, y: list(_oscillator(t, *y)), (0.0, 30.0), [1.0, 0.0, 0.0], method="DOP853",
        **kw,
    )  # fmt: skip
    assert len(ours.t) == len(ref.t)  # the same accepted steps
    # the step sizes agree to the rounding of the error estimate, a sum that cancels to
    # 1e-10 of its terms (so its last bits weigh 1e-6 of it, and h ~ err^(-1/8))
    np.testing.assert_allclose(ours.t, ref.t, rtol=1e-6, atol=0.0)
    wd = math.sqrt(1.0 - 0.05**2)
    x_exact = [math.exp(-0.05 * t) * (math.cos(wd * t) + 0.05 / wd * math.sin(wd * t))
               for t in (10.0, 20.0, 30.0)]  # fmt: skip
    t_eval = [10.0, 20.0, 30.0]
    a = dop853.solve(_oscillator, 0.0, (1.0, 0.0, 0.0), 30.0, t_eval=t_eval, **kw)
    b = solve_ivp(
        lambda t, y: list(_oscillator(t, *y)), (0.0, 30.0), [1.0, 0.0, 0.0], method="DOP853",
        t_eval=t_eval, **kw,
    )  # fmt: skip
    np.testing.assert_allclose(np.array(a.y).T, b.y, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose([y[0] for y in a.y], x_exact, rtol=0.0, atol=1e-9)


def test_events_and_dense_output_match_solve_ivp() -> None:
    events = (
        dop853.Event(index=1, terminal=True, direction=1.0),  # v rising through 0: a minimum
        dop853.Event(index=0, direction=-1.0),  # x falling through 0
        dop853.Event(fn=lambda t, y, dy: dy[1], direction=1.0, uses_rhs=True),
    )
    t_eval = [0.5, 1.0, 2.0, 2.5]
    kw = {"rtol": 1e-10, "atol": 1e-13, "max_step": 0.02, "events": events, "t_eval": t_eval}
    ours = dop853.solve(_oscillator, 0.0, (1.0, 0.0, 0.0), 10.0, **kw)
    ref = scipy_solve(_oscillator, 0.0, (1.0, 0.0, 0.0), 10.0, **kw)
    assert ours.status == ref.status == 1  # stopped at the first minimum of x, v = 0 rising
    # the one terminal stop at pi / sqrt(1 - 0.05^2): half a damped period
    assert ours.t_events[0][0] == pytest.approx(math.pi / math.sqrt(1 - 0.05**2), rel=1e-10)
    for a, b in zip(ours.t_events, ref.t_events, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-13)
    np.testing.assert_allclose(ours.t, ref.t, rtol=0.0)
    np.testing.assert_allclose(ours.y, ref.y, rtol=0.0, atol=1e-12)


CASES = {
    "rest in the set (L 40, r 0.9)": {"L": 40.0, "r": 0.9, "q0": 0.5},
    # creeps into the origin by ever smaller slips, down to 1e-15 rad: round-off decides
    # the last of them, so only the outcome is compared
    "origin (L 80)": {"L": 80.0, "r": 1.0, "q0": 0.05, "creeps": True},
    "limit cycle (r 1.2)": {"L": 73.5, "r": 1.2, "q0": 0.5},
    "limit cycle (r 1.8)": {"L": 73.5, "r": 1.8, "q0": -0.5},
    "under-compensated (r 0.9)": {"L": 73.5, "r": 0.9, "q0": 0.5},
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_reference_gives_the_same_numbers_with_either_solver(case, monkeypatch) -> None:
    c = CASES[case]
    p = ClosedLoopParams.from_config(Config(), L=c["L"]).with_gains(r=c["r"])
    bounds = (10.0, 15.0, 20.0)
    ours = el.run(p, c["q0"], t_end_s=20.0, boundaries_s=bounds)
    monkeypatch.setattr(el, "solve", scipy_solve)
    ref = el.run(p, c["q0"], t_end_s=20.0, boundaries_s=bounds)
    if c.get("creeps"):
        assert abs(ours.q_rad) < 1e-12 and abs(ref.q_rad) < 1e-12
        np.testing.assert_allclose(ours.turns[:5], ref.turns[:5], rtol=1e-9)
        return
    for name in ("n_stops", "n_breakaways", "n_reversals", "n_comp_switches", "n_grazes"):
        assert getattr(ours, name) == getattr(ref, name), name
    assert len(ours.turns) == len(ref.turns)
    np.testing.assert_allclose(ours.turns, ref.turns, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ours.up_crossings, ref.up_crossings, rtol=1e-9)
    for k in bounds:
        assert ours.boundary_q[k] == pytest.approx(ref.boundary_q[k], rel=1e-9, abs=1e-12)
    a = el.window_result(ours, 10.0, 10.0)
    b = el.window_result(ref, 10.0, 10.0)
    for key, value in a.items():
        if isinstance(value, float) and math.isnan(value):
            assert math.isnan(b[key])
        else:
            assert value == pytest.approx(b[key], rel=1e-9, abs=1e-12), key


def test_below_the_critical_gain_at_r_1_both_solvers_rest_in_the_set(monkeypatch) -> None:
    """r = 1 below L_c: round-off decides where the arm stops (docs/analysis.md), so
    the two solvers' rest points differ; both lie in the equilibrium set."""
    from rt_ctrl.analysis.equilibrium import equilibrium_set

    p = ClosedLoopParams.from_config(Config(), L=40.0)
    eq = equilibrium_set(p)
    ours = el.run(p, 0.5, t_end_s=20.0)
    monkeypatch.setattr(el, "solve", scipy_solve)
    ref = el.run(p, 0.5, t_end_s=20.0)
    for tr in (ours, ref):
        assert tr.rests_for_ever and eq.contains_x1(tr.q_rad, 1e-9)
