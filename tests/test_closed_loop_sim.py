"""The vectorised continuous closed loop: agreement with the scalar plant, sets, bifurcation."""

from __future__ import annotations

import numpy as np
import pytest

from rt_ctrl.analysis.equilibrium import ClosedLoopParams, equilibrium_set
from rt_ctrl.config import Config
from rt_ctrl.friction.law import FrictionSet
from rt_ctrl.friction.stribeck import TABLE_4_1
from rt_ctrl.sim_plant.moreau import velocity_update_array
from rt_ctrl.sim_plant.plant import PlantParams, moreau_step
from rt_ctrl.simulation import continuous as cl
from rt_ctrl.simulation import exact

SEED = ClosedLoopParams.from_config(Config(), L=73.5)


@pytest.mark.parametrize("friction", [TABLE_4_1.select(FrictionSet.MEAN), TABLE_4_1])
@pytest.mark.parametrize("h", [1e-3, 1e-4])
def test_velocity_update_matches_scalar_kernel(friction, h):
    rng = np.random.default_rng(1)
    v = np.concatenate([rng.uniform(-2, 2, 300), np.zeros(100)])
    tau = np.concatenate([rng.uniform(-1.5, 1.5, 300), rng.uniform(-0.6, 0.6, 100)])
    vn, stuck = velocity_update_array(v, tau, h, 0.026, friction)
    p = PlantParams(0.026, friction)
    ref = np.array([moreau_step((0.0, a, 0.0), b, h, p)[1] for a, b in zip(v, tau, strict=True)])
    assert np.array_equal(stuck, ref == 0.0)
    assert stuck.sum() > 50  # the cases include sticking ones
    np.testing.assert_allclose(vn, ref, rtol=0, atol=2e-7)


@pytest.mark.parametrize(
    ("gains", "tol"),
    # r = 1: v and qhat reach 0 together at every turn, first-order steps there
    [(dict(L=80.0, r=1.0), 1e-3), (dict(L=73.5, r=0.8), 5e-4), (dict(L=73.5, r=1.5), 5e-4)],
)
def test_vectorised_simulator_follows_the_event_driven_reference(gains, tol):
    p = SEED.with_gains(**gains)
    h, T = cl.DEFAULT_STEP_S, 6.0
    ref = exact.run(p, 0.5, 0.0, 0.0, T, sample_dt_s=0.05).samples
    traj = cl.trajectory(p, 0.5, 0.0, 0.0, T, h)
    k = np.round(ref[:, 0] / h).astype(int)
    np.testing.assert_allclose(traj[k, 1], ref[:, 1], atol=tol)  # q
    np.testing.assert_allclose(traj[k, 2], ref[:, 2], atol=10 * tol)  # v
    res = cl.simulate(p, q0_rad=np.array([0.5, 0.5]), transient_s=0.0, record_s=T)
    assert res.q_rad[0] == res.q_rad[1] == traj[-1, 1]
    assert res.amplitude_rad[0] == pytest.approx(np.abs(traj[1:, 1]).max(), abs=1e-12)
    assert res.stick_fraction[0] == pytest.approx(np.mean(traj[1:, 6]), abs=1e-12)


def test_rest_points_from_many_starts_lie_in_the_set():
    cases = [(73.5, 0.8, 0.02), (73.5, 0.0, 0.02), (50.0, 0.9, 0.02), (73.5, 0.95, 0.1)]
    q0 = np.linspace(-3.0, 3.0, 13)
    v0 = np.array([0.0, 1.0, -1.0])
    L, r, kd = (np.array(c)[:, None, None] for c in zip(*cases, strict=True))
    res = cl.simulate(
        SEED,
        L=L,
        r=r,
        kd=kd,
        q0_rad=q0[None, :, None],
        v0_rad_s=v0[None, None, :],
        transient_s=10.0,
        record_s=8.0,
    )
    assert res.rest_at_end.all()
    for i, (Li, ri, kdi) in enumerate(cases):
        eq = equilibrium_set(SEED.with_gains(L=Li, r=ri, kd=kdi))
        finals = res.q_rad[i].ravel()
        assert all(eq.contains_x1(float(x), 1e-9) for x in finals)
        # ... and they really spread over the set, not all at the origin
        assert np.abs(finals).max() > 0.2 * eq.max_abs_x1_rad


def test_far_starts_end_near_the_edge_when_the_approach_is_slow():
    # With an overdamped PD the arm creeps into the set and sticks soon after
    # entering it, from whatever far start; the seed's kd = 0.02 overshoots instead.
    kd = 1.0
    for r in (0.0, 0.8):
        p = SEED.with_gains(kd=kd, r=r)
        m = equilibrium_set(p).max_abs_x1_rad
        q0 = np.array([1.5, 2.0, 3.0, 5.0, -1.5, -2.0, -3.0, -5.0]) * m
        res = cl.simulate(p, q0_rad=q0, transient_s=15.0, record_s=5.0)
        assert res.rest_at_end.all()
        ratio = np.abs(res.q_rad) / m
        assert (ratio <= 1.0 + 1e-9).all() and (ratio >= 0.8).all()
        assert np.ptp(ratio) < 1e-3  # the approach forgets the start


def test_bifurcation_at_seed_gain():
    r = np.array([0.8, 0.9, 0.95, 1.05, 1.1, 1.25, 1.5, 1.75, 2.0])
    q0 = np.array([0.5, -0.5, 0.05])
    kw = dict(r=r[:, None], q0_rad=q0[None, :], transient_s=15.0, record_s=15.0)
    res = cl.simulate(SEED, **kw)
    s = cl.summarize_cases(res)
    under = r < 1.0
    assert set(s.label[under]) <= {cl.EQUILIBRIUM_SET, cl.ORIGIN}
    assert (s.label[~under] == cl.LIMIT_CYCLE).all()
    amp = s.amplitude_rad[~under]
    assert (np.diff(amp) > 0.0).all()  # grows monotonically with r over 1 < r <= 2
    assert np.isfinite(s.period_s[~under]).all()
    assert (np.diff(s.period_s[~under]) < 0.0).all()  # and turns faster
    # reproducible: the same sweep gives the same numbers, bit for bit
    again = cl.summarize_cases(cl.simulate(SEED, **kw))
    assert np.array_equal(again.amplitude_rad, s.amplitude_rad)
    assert np.array_equal(again.period_s, s.period_s, equal_nan=True)


def test_exact_compensation_above_critical_gain_goes_to_the_origin():
    L = np.array([73.5, 80.0, 100.0])
    res = cl.simulate(SEED, L=L, r=1.0, q0_rad=0.5, transient_s=20, record_s=20)
    assert (cl.classify(res) == cl.ORIGIN).all()
    assert (np.abs(res.q_rad) < 1e-8).all()


def test_classify_labels():
    res = cl.simulate(SEED, r=np.array([0.8, 1.5]), q0_rad=0.5, transient_s=10.0, record_s=10.0)
    assert list(cl.classify(res)) == [cl.EQUILIBRIUM_SET, cl.LIMIT_CYCLE]
    assert res.stick_fraction[0] == 1.0
    assert res.stick_fraction[1] < 0.05


def test_step_must_keep_the_slip_speed_unique():
    h_max = TABLE_4_1.select(FrictionSet.MEAN).max_unique_step_s(0.026)
    assert h_max == pytest.approx(0.026 / ((0.5429 - 0.39385) / 0.07525 - 0.0809))


def test_parallel_split_gives_the_same_numbers():
    kw = dict(
        r=np.linspace(0.8, 2.0, 24)[:, None],
        q0_rad=np.array([0.5, -0.5])[None, :],
        transient_s=1.0,
        record_s=2.0,
    )
    a = cl.simulate(SEED, **kw)
    b = cl.simulate(SEED, workers=2, **kw)
    for name in ("q_rad", "v_rad_s", "qhat_rad_s", "amp_second_half_rad", "period_s"):
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True)


def test_period_and_amplitude_against_the_trajectory():
    p = SEED.with_gains(r=1.5)
    h, t_tr, t_rec = 1e-3, 4.0, 12.0
    traj = cl.trajectory(p, 0.5, 0.0, 0.0, t_tr + t_rec, h)
    q = traj[round(t_tr / h) :, 1]  # from the last transient step on
    t = (np.arange(q.size) + round(t_tr / h)) * h
    up = np.nonzero((q[:-1] < 0.0) & (q[1:] >= 0.0))[0]
    t_up = t[up + 1] - h * q[up + 1] / (q[up + 1] - q[up])
    res = cl.simulate(p, q0_rad=0.5, step_s=h, transient_s=t_tr, record_s=t_rec)
    assert res.crossings[()] == len(up) >= 2
    assert res.period_s[()] == pytest.approx((t_up[-1] - t_up[0]) / (len(up) - 1), abs=1e-9)
    assert res.amplitude_rad[()] == pytest.approx(np.abs(q[1:]).max(), abs=1e-12)
