"""rt_ctrl.friction.libm: exp and pow over arrays with the C library's bits (math's), on any
CPU. On one with AVX-512 NumPy's own SIMD exp and pow differ by an ulp in a few per cent
of the elements, and the batched simulator then parts from the scalar loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rt_ctrl.friction import libm


def _args(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.uniform(-30.0, 4.0, 20_000)  # exp(-(|v|/vs)**beta) and beyond
    base = rng.uniform(0.0, 12.0, 20_000)
    expo = rng.uniform(0.3, 2.5, 20_000)
    return x, base, expo


@pytest.fixture(params=["as probed", "fallback"])
def which(request, monkeypatch):
    if request.param == "fallback":  # the path an AVX-512 CPU takes, on every CPU
        monkeypatch.setattr(libm, "_numpy_is_libm", False)
    return request.param


def test_every_element_is_maths_bits(which):
    x, base, expo = _args(7)
    e = libm.exp(x)
    assert e.tolist() == [math.exp(v) for v in x.tolist()]
    p = libm.power(base, expo)
    assert p.tolist() == [a**b for a, b in zip(base.tolist(), expo.tolist(), strict=True)]
    p1 = libm.power(base, 1.3)  # a scalar exponent, as the friction curves have it
    assert p1.tolist() == [a**1.3 for a in base.tolist()]


def test_the_probe_says_no_where_numpy_differs_from_the_c_library():
    x, base, expo = _args(11)
    differs = np.exp(x).tolist() != [math.exp(v) for v in x.tolist()] or np.power(
        base, expo
    ).tolist() != [a**b for a, b in zip(base.tolist(), expo.tolist(), strict=True)]
    if differs:
        assert libm.numpy_is_libm() is False
    else:  # no difference found here: NumPy's own, at its speed
        assert libm.numpy_is_libm() is True


def test_shapes_broadcasting_and_special_values_as_numpy(which):
    grid = np.linspace(-3.0, 0.0, 12).reshape(3, 4)
    assert libm.exp(grid).shape == (3, 4)
    assert libm.power(np.abs(grid), np.array([0.5, 1.0, 1.5, 2.0])).shape == (3, 4)
    with np.errstate(all="ignore"):
        special = libm.power(np.array([0.0, -1.0, 1e300, 0.0]), np.array([-0.5, 0.5, 2.0, 0.0]))
        want = np.power(np.array([0.0, -1.0, 1e300, 0.0]), np.array([-0.5, 0.5, 2.0, 0.0]))
    np.testing.assert_array_equal(special, want)  # inf, nan, inf, 1
    np.testing.assert_array_equal(libm.exp(np.array([1000.0, -1000.0, 0.0])), [math.inf, 0.0, 1.0])


def test_the_stribeck_curve_over_arrays_is_the_scalar_curve_bit_for_bit(which):
    from rt_ctrl.friction.stribeck import StribeckBranch

    v = np.random.default_rng(3).uniform(0.0, 0.5, 5000)
    for beta in (1.0, 0.7, 1.8):
        br = StribeckBranch(fs_nm=0.2, fc_nm=0.13, vs_rad_s=0.03, beta=beta, b_nms_rad=0.02)
        assert br.g_array(v).tolist() == [br.g(s) for s in v.tolist()]
