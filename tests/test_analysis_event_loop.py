"""The event-driven reference of the closed loop: closed forms, convergence, agreement."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rt_ctrl.analysis.behaviour import classify, window_stats
from rt_ctrl.analysis.equilibrium import ClosedLoopParams, equilibrium_set
from rt_ctrl.config import Config
from rt_ctrl.friction.stribeck import TABLE_4_1, Stribeck, StribeckBranch
from rt_ctrl.simulation import continuous as cl
from rt_ctrl.simulation import exact as el

BASE = ClosedLoopParams.from_config(Config())


def _pd(p: ClosedLoopParams, t: np.ndarray, q0: float) -> np.ndarray:
    """J q'' + (b + kd) q' + kp q = 0 from (q0, 0): the loop with friction cancelled."""
    J, c, k = p.inertia_kgm2, p.observer_b_nms_rad + p.kd, p.kp
    wn = math.sqrt(k / J)
    z = c / (2.0 * math.sqrt(k * J))
    wd = wn * math.sqrt(1.0 - z * z)
    return q0 * np.exp(-z * wn * t) * (np.cos(wd * t) + z * wn / wd * np.sin(wd * t))


def test_exact_compensation_from_rest_is_a_pd_oscillator():
    # From v0 = qhat0 = 0 at r = 1 (same friction in plant and compensator, observer b
    # = plant b) e = v - qhat stays 0: friction cancels and q follows the PD oscillator;
    # at every turning point v and qhat reach 0 together and the arm turns at once.
    p = BASE.with_gains(L=80.0, r=1.0)
    tr = el.run(p, 0.5, 0.0, 0.0, 6.0, sample_dt_s=0.01)
    s = tr.samples
    assert np.abs(s[:, 1] - _pd(p, s[:, 0], 0.5)).max() < 1e-10
    assert np.abs(s[:, 2] - s[:, 3]).max() < 1e-9  # qhat = v
    # turning points at multiples of pi / omega_d
    J, c, k = p.inertia_kgm2, p.observer_b_nms_rad + p.kd, p.kp
    wd = math.sqrt(k / J - (c / (2 * J)) ** 2)
    t_turn = np.array([t for t, _ in tr.turns[:4]])
    np.testing.assert_allclose(t_turn, np.pi / wd * np.arange(1, 5), atol=1e-8)


def _coulomb(fc: float = 0.45, b: float = 0.0809) -> Stribeck:
    br = StribeckBranch(fs_nm=fc, fc_nm=fc, vs_rad_s=0.075, beta=1.0, b_nms_rad=b)
    return Stribeck(br, br)


def test_run_down_against_closed_form():
    # kp = kd = 0, r = 0, Coulomb friction: J v' = -b v - Fc until v = 0, then stuck.
    fm = _coulomb()
    p = BASE.with_gains(kp=0.0, kd=0.0, r=0.0)
    p = ClosedLoopParams(p.inertia_kgm2, 0.0809, fm, fm, 0.0, 0.0, 40.0, 0.0)
    J, b, fc, v0 = p.inertia_kgm2, 0.0809, 0.45, 3.0
    tr = el.run(p, 0.1, v0, 0.0, 2.0)
    t_stop = J / b * math.log(1.0 + b * v0 / fc)
    q_stop = 0.1 + J / b * (v0 + fc / b) * (1.0 - math.exp(-b * t_stop / J)) - fc / b * t_stop
    (turn,) = tr.turns
    assert turn[0] == pytest.approx(t_stop, abs=1e-10)
    assert turn[1] == pytest.approx(q_stop, abs=1e-10)
    assert tr.rests_for_ever and tr.q_rad == turn[1]


def test_coulomb_oscillator_turning_points_and_rest():
    # r = 0, kd = 0: the observer does not act on the arm; each half swing is a damped
    # oscillation about -s Fc/kp, and the arm rests at the first turn with kp |q| <= Fs.
    fm = _coulomb(fc=0.02, b=0.005)
    p = ClosedLoopParams(0.026, 0.0809, fm, fm, 0.4, 0.0, 40.0, 0.0)
    J, b, k, fc = 0.026, 0.005, 0.4, 0.02
    wd = math.sqrt(k / J - (b / (2 * J)) ** 2)
    damp = math.exp(-b / (2 * J) * math.pi / wd)
    tr = el.run(p, 1.0, 0.0, 0.0, 20.0)
    q, s, expected = 1.0, -1.0, []
    while abs(k * q) > fc:
        c = -s * fc / k
        q = c - (q - c) * damp
        expected.append(q)
        s = -s
    got = [x for _, x in tr.turns]
    np.testing.assert_allclose(got, expected, atol=1e-9)
    assert tr.rests_for_ever and tr.q_rad == pytest.approx(expected[-1], abs=1e-9)
    assert tr.n_reversals == len(expected) - 1 >= 5


@pytest.mark.parametrize(("L", "r", "q0"), [(73.5, 1.1, 0.5), (60.0, 0.99, 0.5), (40.0, 0.9, -0.5)])
def test_reference_converges_under_tolerance_refinement(L, r, q0):
    p = BASE.with_gains(L=L, r=r)
    a = el.run(p, q0, 0.0, 0.0, 20.0, rtol=1e-10, atol=1e-13)
    b = el.run(p, q0, 0.0, 0.0, 20.0, rtol=1e-12, atol=1e-15)
    assert a.q_rad == pytest.approx(b.q_rad, abs=1e-8)
    assert len(a.turns) == len(b.turns)
    np.testing.assert_allclose([x for _, x in a.turns], [x for _, x in b.turns], atol=1e-8)
    np.testing.assert_allclose([t for t, _ in a.turns], [t for t, _ in b.turns], atol=1e-8)


def test_stick_phase_observer_is_closed_form():
    # a stuck arm (r = 0.8 from 0.5 rests in the set): qhat -> -kp q / (b + kd + L J)
    p = BASE.with_gains(L=73.5, r=0.8)
    tr = el.run(p, 0.5, 0.0, 0.0, 30.0)
    assert tr.rests_for_ever
    k = (p.L * p.inertia_kgm2 + p.observer_b_nms_rad + p.kd) / p.kp
    assert tr.qhat_rad_s == pytest.approx(-tr.q_rad / k, rel=1e-9)
    assert equilibrium_set(p).contains_x1(tr.q_rad, 1e-12)


def _table_4_1_with_beta(beta: float, L: float) -> ClosedLoopParams:
    """Table 4.1's asymmetric friction with Stribeck exponent ``beta``, r = 0.9."""

    def br(b: StribeckBranch) -> StribeckBranch:
        return StribeckBranch(b.fs_nm, b.fc_nm, b.vs_rad_s, beta, b.b_nms_rad)

    fm = Stribeck(br(TABLE_4_1.positive), br(TABLE_4_1.negative))
    return ClosedLoopParams(0.026, 0.0809, fm, fm, 0.4, 0.02, L, 0.9)


@pytest.mark.parametrize("beta", [1.0, 2.0])
def test_asymmetric_friction_and_beta_rest_in_the_exact_set(beta):
    p = _table_4_1_with_beta(beta, L=40.0)
    eq = equilibrium_set(p)
    for q0 in (0.8, -0.8, 0.3):
        tr = el.run(p, q0, 0.0, 0.0, 30.0)
        assert tr.rests_for_ever
        assert eq.contains_x1(tr.q_rad, 1e-9)


def test_exact_loop_below_critical_gain_comes_to_rest():
    # at L = 40, r = 1 from 0.5 rad the continuous loop rests;
    # with r slightly below 1 within a few seconds
    res = el.simulate(
        BASE, L=40.0, r=np.array([1.0, 1.0 - 1e-5]), q0_rad=0.5, transient_s=20, record_s=20
    )
    assert res.rest_at_end.all()
    assert (np.abs(res.q_rad) < 0.02).all()


def test_moreau_under_compensation_rests_as_the_exact_loop():
    # the step that held the compensator's old sign kept the arm
    # cycling at r = 1 - 1e-5 (limit_cycle at 1.25 ms on the scheme before the fix)
    kw = dict(L=np.array([40.0, 60.0, 70.0])[:, None], r=1.0 - 1e-5, transient_s=20, record_s=20)
    kw["q0_rad"] = np.array([0.5, -0.5])[None, :]
    mo = cl.simulate(BASE, **kw)
    ex = el.simulate(BASE, **kw)
    assert (classify(ex) == cl.EQUILIBRIUM_SET).all()
    assert (classify(mo) == cl.EQUILIBRIUM_SET).all()


def test_agreement_on_a_small_ensemble():
    L = np.array([40.0, 73.5])[:, None, None]
    r = np.array([0.9, 0.99, 1.01, 1.1])[None, :, None]
    q0 = np.array([0.5, -0.45])[None, None, :]
    kw = dict(L=L, r=r, q0_rad=q0, transient_s=20, record_s=30)
    mo = cl.simulate(BASE, **kw)
    ex = el.simulate(BASE, workers=2, **kw)
    lm, le = classify(mo), classify(ex)
    assert (lm == le).all()
    rest = le == cl.EQUILIBRIUM_SET
    np.testing.assert_allclose(mo.q_rad[rest], ex.q_rad[rest], rtol=5e-3)
    cyc = le == cl.LIMIT_CYCLE
    np.testing.assert_allclose(mo.amplitude_rad[cyc], ex.amplitude_rad[cyc], rtol=1e-3)
    np.testing.assert_allclose(mo.period_s[cyc], ex.period_s[cyc], rtol=5e-3)


def test_one_classifier_for_sampled_records():
    # window_stats on a sampled run (as the firmware check uses it) gives the
    # statistics the vectorised simulator computes on the fly
    h = 1e-3
    for r in (0.8, 1.5):
        p = BASE.with_gains(L=73.5, r=r)
        traj = cl.trajectory(p, 0.5, 0.0, 0.0, 16.0, h)
        st = window_stats(traj[:, 0], traj[:, 1], traj[:, 6] > 0.0, 6.0 + h / 2)
        res = cl.simulate(p, q0_rad=0.5, step_s=h, transient_s=6.0, record_s=10.0)
        assert st.amp_first_half_rad[()] == pytest.approx(res.amp_first_half_rad[()], rel=1e-12)
        assert st.amp_second_half_rad[()] == pytest.approx(res.amp_second_half_rad[()], rel=1e-12)
        assert st.crossings[()] == res.crossings[()]
        assert st.rest_at_end[()] == res.rest_at_end[()]
        assert classify(st)[()] == classify(res)[()]
        if res.crossings[()] >= 2:
            assert st.period_s[()] == pytest.approx(res.period_s[()], rel=1e-12)


@pytest.mark.parametrize("beta", [1.0, 2.0])
def test_agreement_with_asymmetric_friction_and_beta(beta):
    p = _table_4_1_with_beta(beta, L=60.0)
    kw = dict(r=np.array([0.9, 1.1])[:, None], q0_rad=np.array([0.5, -0.5])[None, :])
    kw.update(transient_s=15.0, record_s=25.0)
    mo, ex = cl.simulate(p, **kw), el.simulate(p, **kw)
    assert (classify(mo) == classify(ex)).all()
    assert (classify(ex)[0] == cl.EQUILIBRIUM_SET).all()
    assert (classify(ex)[1] == cl.LIMIT_CYCLE).all()
    np.testing.assert_allclose(mo.q_rad[0], ex.q_rad[0], rtol=5e-3)
    np.testing.assert_allclose(mo.amplitude_rad[1], ex.amplitude_rad[1], rtol=1e-3)
    np.testing.assert_allclose(mo.period_s[1], ex.period_s[1], rtol=5e-3)
