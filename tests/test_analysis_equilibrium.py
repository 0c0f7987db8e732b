"""Equilibrium sets from G(x): against a dense brute-force scan, L_c, signs, r = 0."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from rt_ctrl.analysis.critical_gain import critical_gains
from rt_ctrl.analysis.equilibrium import ClosedLoopParams, equilibrium_set, side_set
from rt_ctrl.config import Config, load_config
from rt_ctrl.friction.law import FrictionSet
from rt_ctrl.friction.stribeck import TABLE_4_1, Stribeck, StribeckBranch

MEAN = TABLE_4_1.select(FrictionSet.MEAN)
LC = critical_gains(TABLE_4_1, 0.026)[0].critical_gain_per_s


def _params(friction: Stribeck = MEAN, **gains) -> ClosedLoopParams:
    base = dict(kp=0.4, kd=0.02, L=73.5, r=1.0)
    base.update(gains)
    return ClosedLoopParams(0.026, 0.0809, friction, friction, **base)


def _brute(p: ClosedLoopParams, sign: int, n: int = 400_001) -> np.ndarray:
    """|x2| grid points (x > 0) where the stuck torque G fits the band: a dense scan."""
    br = p.compensator.branch(float(sign))
    fs = p.plant.branch(float(sign)).fs_nm
    c = p.observer_b_nms_rad + p.L * p.inertia_kgm2
    x = np.linspace(0.0, fs / c * 1.01, n)[1:]
    G = c * x + p.r * br.g_array(x)
    return x[fs >= G], x[1] - x[0]


CASES = [
    dict(kp=0.4, kd=0.02, L=20.0, r=1.0),
    dict(kp=0.4, kd=0.02, L=60.0, r=0.5),
    dict(kp=1.0, kd=0.05, L=40.0, r=0.0),
    dict(kp=0.2, kd=0.0, L=100.0, r=0.9),
    dict(kp=0.4, kd=0.02, L=20.0, r=1.05),  # over-compensated: a set detached from 0
    dict(kp=0.4, kd=0.02, L=50.0, r=1.01),
]


@pytest.mark.parametrize("gains", CASES)
@pytest.mark.parametrize("friction", [MEAN, TABLE_4_1], ids=["mean", "asymmetric"])
def test_bound_against_dense_brute_force(gains, friction):
    p = _params(friction, **gains)
    eq = equilibrium_set(p)
    k = p.position_per_estimate_s
    for side in (eq.positive, eq.negative):
        pts, dx = _brute(p, side.sign)
        if pts.size == 0:
            assert side.intervals == ()
            continue
        assert side.max_abs_x2 == pytest.approx(pts.max(), abs=dx)
        assert side.min_abs_x2 == pytest.approx(0.0 if pts.min() <= dx else pts.min(), abs=dx)
        # every grid point of the scan lies in one of the computed intervals
        inside = np.zeros(pts.shape, bool)
        for lo, hi in side.intervals:
            inside |= (pts >= lo - 1e-12) & (pts <= hi + 1e-12)
        assert inside.all()
    worst = max(eq.positive.max_abs_x2, eq.negative.max_abs_x2)
    assert eq.max_abs_x1_rad == pytest.approx(k * worst)


def test_detached_set_for_over_compensation():
    eq = equilibrium_set(_params(L=20.0, r=1.05))
    ((lo, hi),) = eq.positive.intervals
    assert 0.0 < lo < hi  # r Fs > Fs near x = 0: no rest points right next to the origin


def test_exact_compensation_set_vanishes_above_critical_gain_only():
    for L in (LC + 0.01, LC + 1.0, 80.0, 200.0):
        assert equilibrium_set(_params(L=L, r=1.0)).is_origin_only
    for L in (LC - 0.01, LC - 1.0, 40.0, 5.0):
        eq = equilibrium_set(_params(L=L, r=1.0))
        assert not eq.is_origin_only
        assert eq.positive.min_abs_x2 == 0.0  # attached to the origin
    # and it shrinks continuously to nothing at L_c
    sizes = [equilibrium_set(_params(L=L, r=1.0)).max_abs_x1_rad for L in (60, 70, 73, LC - 1e-3)]
    assert all(a > b for a, b in itertools.pairwise(sizes))
    assert sizes[-1] < 1e-4


def test_no_compensation_closed_form():
    p = _params(L=50.0, r=0.0)
    c = 0.0809 + 50.0 * 0.026
    x = MEAN.positive.fs_nm / c
    k = (50 * 0.026 + 0.0809 + 0.02) / 0.4
    assert equilibrium_set(p).max_abs_x1_rad == pytest.approx(k * x)


def test_under_compensation_leaves_a_set_for_every_L():
    for L in (20.0, 73.5, 150.0, 1000.0):
        assert not equilibrium_set(_params(L=L, r=0.9)).is_origin_only


def test_gain_trends_of_the_thesis():
    base = equilibrium_set(_params(L=50.0)).max_abs_x1_rad
    assert equilibrium_set(_params(L=50.0, kp=0.8)).max_abs_x1_rad < base
    assert equilibrium_set(_params(L=50.0, kd=0.05)).max_abs_x1_rad > base


def test_signs_with_asymmetric_friction():
    p = _params(TABLE_4_1, L=50.0, r=0.8)
    eq = equilibrium_set(p)
    # x2 > 0 uses the positive branch and stops the arm below the set-point
    lo, hi = eq.x1_interval_rad(eq.positive)
    assert lo < 0.0 and hi <= 0.0
    lo, hi = eq.x1_interval_rad(eq.negative)
    assert lo >= 0.0 and hi > 0.0
    assert eq.positive.stiction_nm == TABLE_4_1.positive.fs_nm
    assert eq.negative.stiction_nm == TABLE_4_1.negative.fs_nm
    assert eq.positive.max_abs_x2 != eq.negative.max_abs_x2
    assert eq.contains_x1(-0.5 * p.position_per_estimate_s * eq.positive.max_abs_x2)
    assert not eq.contains_x1(1.01 * p.position_per_estimate_s * eq.negative.max_abs_x2)


def test_beta_two_matches_brute_force():
    br = StribeckBranch(0.5429, 0.39385, 0.07525, 2.0, 0.0809)
    fm = Stribeck(br, br)
    for L, r in ((30.0, 1.0), (10.0, 1.1), (40.0, 0.7)):
        p = _params(fm, L=L, r=r)
        s = side_set(p, +1)
        pts, dx = _brute(p, +1)
        assert s.max_abs_x2 == pytest.approx(pts.max() if pts.size else 0.0, abs=dx)


def test_from_config_uses_plant_and_compensator_sets():
    p = ClosedLoopParams.from_config(Config())
    assert p.compensator == MEAN and p.plant == MEAN
    assert p.observer_b_nms_rad == pytest.approx(0.0809)
    cfg = load_config(None, ["plant.friction_set=asymmetric", "plant.friction_scale=1.1"])
    p = ClosedLoopParams.from_config(cfg, L=40.0)
    assert p.L == 40.0
    assert p.plant.positive.fs_nm == pytest.approx(1.1 * 0.5735)
    assert p.compensator == MEAN


def test_asymmetric_sets_vanish_at_each_sides_critical_gain():
    from rt_ctrl.analysis.critical_gain import critical_gain

    cfg = load_config(None, ["controller.friction_set=asymmetric", "plant.friction_set=asymmetric"])
    b_obs = 0.5 * (0.0828 + 0.0790)  # the observer's b, as the firmware's
    for side, br in (("positive", TABLE_4_1.positive), ("negative", TABLE_4_1.negative)):
        lc = critical_gain(br, 0.026, b_obs)
        below = equilibrium_set(ClosedLoopParams.from_config(cfg, L=lc - 0.05))
        above = equilibrium_set(ClosedLoopParams.from_config(cfg, L=lc + 0.05))
        assert getattr(below, side).intervals and not getattr(above, side).intervals
