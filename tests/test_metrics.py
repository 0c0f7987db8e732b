"""The scorecard's metrics (rt_ctrl.analysis.metrics) on ticks whose answer is known."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rt_ctrl.analysis.metrics import MetricsAccumulator, MetricsSpec, run_metrics

CPR = 131072
RAD = 2.0 * math.pi / CPR
H = 1e-3


def _ticks(counts: np.ndarray, q_ref: np.ndarray | float = 0.0, u: np.ndarray | float = 0.0):
    n = len(counts)
    t = np.arange(n) * H
    return {
        "t_s": t,
        "counts": counts.astype(np.int64),
        "q_rad": counts * RAD,
        "q_ref_rad": np.broadcast_to(np.asarray(q_ref, dtype=float), (n,)).copy(),
        "u_nm": np.broadcast_to(np.asarray(u, dtype=float), (n,)).copy(),
    }


def _spec(n: int) -> MetricsSpec:
    return MetricsSpec(CPR, H, n * H)


def _stick_slip(n: int, period_s: float, amp_counts: int, slip_s: float = 0.1) -> np.ndarray:
    """Counts that rest at +-amp and slip between them every half period."""
    t = np.arange(n) * H
    phase = np.mod(t, period_s) / period_s
    out = np.empty(n)
    for i, ph in enumerate(phase):
        half = 0.5
        ramp = slip_s / period_s
        if ph < ramp:
            out[i] = -amp_counts + 2 * amp_counts * ph / ramp
        elif ph < half:
            out[i] = amp_counts
        elif ph < half + ramp:
            out[i] = amp_counts - 2 * amp_counts * (ph - half) / ramp
        else:
            out[i] = -amp_counts
    return np.round(out)


def test_a_stick_slip_cycle_about_a_fixed_set_point_is_hunting_with_its_period_and_ptp():
    n = 20000
    m = run_metrics(_ticks(_stick_slip(n, 2.0, 100)), _spec(n))
    assert m["hunting"] is True
    assert m["hunting_period_s"] == pytest.approx(2.0, abs=0.02)
    assert m["hunting_ptp_rad"] == pytest.approx(200 * RAD, rel=0.02)
    assert m["stick_fraction"] is None  # q_ref never moved
    assert m["reversal_spike_rad"] is None


def test_a_decaying_oscillation_and_a_rest_are_not_hunting():
    n = 20000
    t = np.arange(n) * H
    decaying = np.round(200 * np.exp(-t / 1.5) * np.cos(2 * math.pi * t / 2.0))
    assert run_metrics(_ticks(decaying), _spec(n))["hunting"] is False
    rest = np.full(n, 37)
    m = run_metrics(_ticks(rest), _spec(n))
    assert m["hunting"] is False and m["hunting_ptp_rad"] == pytest.approx(0.0)
    assert m["t_last_motion_s"] is None


def test_encoder_noise_at_rest_is_no_motion():
    n = 20000
    rng = np.random.default_rng(3)
    counts = np.floor(12.3 + rng.normal(0.0, 0.5, n))
    acc = MetricsAccumulator(_spec(n))
    acc.update(_ticks(counts))
    m = acc.result()
    assert m["hunting"] is False and m["t_last_motion_s"] is None
    assert acc.at_rest_since(0.0)
    assert m["hunting_ptp_rad"] < 1.5 * RAD  # the 10 ms means average the noise out


def test_a_stuck_arm_under_a_sine_reference_reversal_spike_and_stick_fraction():
    n = 10000
    t = np.arange(n) * H
    q_ref = 0.01 * np.sin(2 * math.pi * 0.5 * t)  # reversals at 0.5, 1.5, ... s
    m = run_metrics(_ticks(np.zeros(n), q_ref), _spec(n))
    assert m["stick_fraction"] == pytest.approx(1.0)
    assert m["hunting"] is None  # q_ref moves in the last half
    # the largest |e| within 0.25 s after a reversal: |q_ref| at the peak itself
    assert m["reversal_spike_rad"] == pytest.approx(0.01, rel=1e-5)  # sampled at 1 ms
    assert m["tracking_rms_rad"] == pytest.approx(0.01 / math.sqrt(2.0), rel=1e-3)


def test_torque_energy_and_peak():
    n = 10000
    u = np.where(np.arange(n) < 5000, 0.5, -0.2)
    m = run_metrics(_ticks(np.zeros(n), 0.0, u), _spec(n))
    assert m["peak_torque_nm"] == pytest.approx(0.5)
    assert m["energy_nm2s"] == pytest.approx(5.0 * 0.25 + 5.0 * 0.04)


def test_a_moving_arm_that_tracks_is_not_stuck():
    n = 10000
    t = np.arange(n) * H
    q_ref = 0.02 * t
    counts = np.floor(q_ref / RAD)
    m = run_metrics(_ticks(counts, q_ref), _spec(n))
    assert m["stick_fraction"] == pytest.approx(0.0, abs=0.01)
    assert m["ref_last_change_s"] == pytest.approx(t[-1])


@pytest.mark.parametrize("chunk", [1, 7, 100, 1000, 3333])
def test_chunk_by_chunk_is_the_whole_run_at_once(chunk):
    n = 12000
    counts = _stick_slip(n, 1.5, 40)
    t = np.arange(n) * H
    ticks = _ticks(counts, 1e-4 * np.sin(t), 0.3 * np.cos(7 * t))
    whole = run_metrics(ticks, _spec(n))
    acc = MetricsAccumulator(_spec(n))
    for k in range(0, n, chunk):
        acc.update({f: v[k : k + chunk] for f, v in ticks.items()})
    parts = acc.result()
    assert parts.keys() == whole.keys()
    for key, v in whole.items():
        if isinstance(v, float):
            assert parts[key] == pytest.approx(v, rel=1e-12, abs=1e-300), key
        else:
            assert parts[key] == v, key
