"""Critical observer gain L_c: Table 4.1 values, closed forms, brute-force minimum slope."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rt_ctrl.analysis.critical_gain import (
    critical_gain,
    critical_gains,
    min_slope,
    min_slope_closed_form,
    observer_decay_rate,
)
from rt_ctrl.friction.stribeck import INERTIA_KGM2, TABLE_4_1, StribeckBranch


def _brute_min_slope(br: StribeckBranch) -> float:
    """Minimum of the finite-difference slope of g on a dense grid (independent of dg)."""
    v = np.linspace(0.0, 6.0 * br.vs_rad_s, 600_001)
    g = np.array([br.g(float(x)) for x in v[::1000]])  # spot check the scalar path too
    assert np.allclose(g, br.g_array(v[::1000]))
    slope = np.diff(br.g_array(v)) / np.diff(v)
    return float(slope.min())


def test_table_4_1_mean_and_directions():
    rows = {r.name: r for r in critical_gains(TABLE_4_1, INERTIA_KGM2)}
    assert f"{rows['mean'].critical_gain_per_s:.2f}" == "73.07"
    assert rows["mean"].critical_gain_per_s == pytest.approx(73.0704, abs=1e-4)
    # each column of Table 4.1 with its own b: ((Fs - Fc)/vs - b)/J
    assert rows["positive"].critical_gain_per_s == pytest.approx(
        ((0.5735 - 0.3990) / 0.0688 - 0.0828) / 0.026, rel=1e-12
    )
    assert rows["negative"].critical_gain_per_s == pytest.approx(
        ((0.5123 - 0.3887) / 0.0817 - 0.0790) / 0.026, rel=1e-12
    )
    assert f"{rows['positive'].critical_gain_per_s:.2f}" == "94.37"
    assert f"{rows['negative'].critical_gain_per_s:.2f}" == "55.15"
    for r in rows.values():
        assert r.critical_gain_per_s == pytest.approx(r.critical_gain_closed_form_per_s, rel=1e-12)
        assert r.speed_at_min_rad_s == 0.0  # beta = 1: the steepest slope is at v -> 0+


@pytest.mark.parametrize("beta", [1.0, 1.2, 1.5, 2.0, 3.0, 5.0])
def test_min_slope_against_brute_force(beta):
    br = StribeckBranch(0.5429, 0.39385, 0.07525, beta, 0.0809)
    ms = min_slope(br)
    brute = _brute_min_slope(br)
    # the grid's secant slopes miss the infimum by about dv/(2 vs) = 5e-6 relative
    assert ms.slope_nms_rad == pytest.approx(brute, rel=1e-5)
    assert ms.slope_nms_rad == pytest.approx(min_slope_closed_form(br), rel=1e-10)
    if beta > 1.0:
        # eq. (16): the minimum sits where s**beta = (beta - 1)/beta
        s_star = ((beta - 1.0) / beta) ** (1.0 / beta)
        assert ms.speed_rad_s == pytest.approx(s_star * br.vs_rad_s, rel=1e-5)
    lc = critical_gain(br, INERTIA_KGM2)
    assert lc == pytest.approx((-brute - br.b_nms_rad) / INERTIA_KGM2, rel=1e-5)


def test_beta_below_one_has_no_finite_critical_gain():
    br = StribeckBranch(0.5, 0.4, 0.07, 0.7, 0.08)
    assert min_slope(br).slope_nms_rad == -math.inf
    assert critical_gain(br, INERTIA_KGM2) == math.inf


def test_no_stribeck_dip_gives_no_positive_critical_gain():
    br = StribeckBranch(0.4, 0.4, 0.07, 1.0, 0.08)
    assert min_slope(br).slope_nms_rad == 0.0
    assert critical_gain(br, INERTIA_KGM2) < 0.0


def test_observer_decay_rate():
    assert observer_decay_rate(0.0809, 0.026, 80.0) == pytest.approx(0.0809 / 0.026 + 80.0)
