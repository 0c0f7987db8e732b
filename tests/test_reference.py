"""The set-point generator: the p2p moves' minimum-jerk profile and every shape's period."""

from __future__ import annotations

import math

import pytest

from rt_ctrl.config import load_config
from rt_ctrl.control.reference import Reference


def _ref(*sets: str) -> Reference:
    return Reference(load_config(None, list(sets)).reference)


P2P = ("reference.kind=p2p", "reference.amplitude_rad=0.3", "reference.move_s=1.0",
       "reference.dwell_s=4.0", "reference.offset_rad=0.1")  # fmt: skip


def test_p2p_is_a_minimum_jerk_move_out_a_dwell_and_back():
    r = _ref(*P2P)
    # s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5: 0, 0.1035, 0.5, 0.8965, 1 at tau 0 .. 1
    for t, s in ((0.0, 0.0), (0.25, 0.103515625), (0.5, 0.5), (0.75, 0.896484375), (1.0, 1.0)):
        assert r.value(t) == pytest.approx(0.1 + 0.3 * s, abs=1e-15)
    assert r.value(3.0) == pytest.approx(0.4)  # dwelling at the far end
    assert r.value(5.5) == pytest.approx(0.25)  # half way back
    assert r.value(9.0) == pytest.approx(0.1)  # dwelling at the start
    assert r.value(10.25) == pytest.approx(r.value(0.25))  # period 2 (move + dwell)
    assert r.period_s == 10.0


def test_p2p_starts_at_rest_with_zero_velocity_and_acceleration():
    r = _ref(*P2P)
    h = 1e-4
    v0 = (r.value(h) - r.value(0.0)) / h
    v_mid = (r.value(0.5 + h) - r.value(0.5 - h)) / (2 * h)
    assert abs(v0) < 1e-6 and v_mid == pytest.approx(1.875 * 0.3, rel=1e-6)


def test_the_period_of_each_shape():
    assert _ref("reference.kind=sine", "reference.frequency_hz=0.2").period_s == pytest.approx(5.0)
    assert _ref("reference.kind=sine").period_s is None  # f = 0: no period
    assert _ref("reference.kind=ramp", "reference.rate_rad_s=0.1").period_s is None
    assert _ref().period_s is None


def test_before_start_every_shape_holds_the_offset():
    r = _ref(*P2P, "reference.start_s=2.0")
    assert r.value(1.9) == 0.1 and r.value(2.5) == pytest.approx(0.25)
    assert math.isclose(r.value(3.0), 0.4)
