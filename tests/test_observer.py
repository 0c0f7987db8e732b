"""The reduced-order observer: convergence to the true velocity at the rate set by L."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rt_ctrl.control.observer import ReducedOrderObserver
from rt_ctrl.friction.stribeck import INERTIA_KGM2, Stribeck, StribeckBranch
from rt_ctrl.sim_plant.plant import Plant, PlantParams

B = 0.0809
DT = 1e-3


def frictionless() -> PlantParams:
    none = StribeckBranch(fs_nm=0.0, fc_nm=0.0, vs_rad_s=1.0, beta=1.0, b_nms_rad=B)
    return PlantParams(INERTIA_KGM2, Stribeck(none, none))


def estimation_error(L: float, seconds: float = 0.2, hold: str = "foh"):
    """(e, v): e = v - qhat for a plant started at 1 rad/s, the observer at 0, open-loop torque."""
    plant = Plant(frictionless(), v0_rad_s=1.0, substeps=64)
    obs = ReducedOrderObserver(INERTIA_KGM2, B, L, hold)
    obs.reset(plant.q, 0.0)
    e, v = [], []
    q_prev = u_prev = 0.0
    for k in range(int(seconds / DT)):
        u = 0.3 * math.sin(2 * math.pi * 2.0 * k * DT)
        if k:
            obs.propagate(q_prev, u_prev, DT, plant.q)
        e.append(plant.v - obs.estimate(plant.q))
        v.append(plant.v)
        q_prev, u_prev = plant.q, u
        plant.advance(DT, u)
    return np.array(e), np.array(v)


@pytest.mark.parametrize("L", [40.0, 80.0, 150.0])
def test_error_decays_at_rate_b_over_J_plus_L(L):
    a = B / INERTIA_KGM2 + L
    e, _ = estimation_error(L)
    t = np.arange(len(e)) * DT
    sel = (t > 0.2 / a) & (t < 4.0 / a)
    rate = -np.polyfit(t[sel], np.log(np.abs(e[sel])), 1)[0]
    assert rate == pytest.approx(a, rel=0.05)


def test_estimate_converges_to_true_velocity():
    e, v = estimation_error(80.0, seconds=0.3)
    assert abs(e[0]) == pytest.approx(1.0)
    assert np.max(np.abs(e[-100:])) < 1e-3 * np.max(np.abs(v))


@pytest.mark.parametrize("L", [40.0, 80.0, 150.0])
def test_zoh_of_q_overestimates_velocity_by_L_h_over_2(L):
    """The documented cost of holding the measured q: qhat ~ (1 + L h / 2) v once converged."""
    e, v = estimation_error(L, seconds=0.3, hold="zoh")
    rel = -e[-100:] / v[-100:]
    assert np.median(rel) == pytest.approx(L * DT / 2, rel=0.1)


def test_higher_gain_converges_faster():
    (slow, _), (fast, _) = estimation_error(40.0), estimation_error(150.0)
    assert abs(fast[20]) < 0.2 * abs(slow[20])


def test_propagate_is_exact_zoh_of_the_continuous_observer():
    # with q and u held, z' = -a (z + L q) + u/J has the closed form used by propagate
    L, q, u, h = 80.0, 0.2, 0.05, 1e-3
    obs = ReducedOrderObserver(INERTIA_KGM2, B, L)
    obs.z = 0.7
    a = B / INERTIA_KGM2 + L
    z_inf = -L * q + u / (a * INERTIA_KGM2)
    expected = z_inf + (0.7 - z_inf) * math.exp(-a * h)
    obs.propagate(q, u, h)
    assert obs.z == pytest.approx(expected, rel=1e-12)


def test_foh_propagation_is_exact_for_a_ramp():
    # q(t) = v t exactly ramps: the FOH update reproduces the continuous observer, so
    # a frictionless coasting estimate stays at v (tiny drift only from b/J decay of u = b v)
    L, v = 80.0, 0.5
    obs = ReducedOrderObserver(INERTIA_KGM2, B, L, "foh")
    obs.reset(0.0, v)
    for k in range(200):
        obs.propagate(v * k * DT, B * v, DT, v * (k + 1) * DT)
    assert obs.estimate(v * 200 * DT) == pytest.approx(v, rel=1e-9)
