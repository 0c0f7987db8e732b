"""The dynamic friction laws (dahl, lugre, bliman_sorine) against closed forms and references.

* LuGre's steady state is the Stribeck law, g(v) sgn(v) + sigma2 v, to 1e-9 at 20 speeds:
  the analysis' (its state integrated at constant v) and the plant's (an arm under a
  constant torque reaches the speed where the two balance);
* Dahl with alpha = 1 has the closed-form loop peak Fc tanh k and area 4 Fc^2/sigma0
  (k - tanh k), k = sigma0 A / Fc (derived in docs/friction_models.md), at any rate;
* Bliman-Sorine's levels: the peak of a start from rest is Fs, the sliding level Fc;
* the plant's substep: second order against the Radau reference, stable at sigma0 = 1e5
  with one step per millisecond, at rest it holds sigma0 z = T exactly.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from rt_ctrl.analysis.friction_curves import hysteresis_loop, speeds, steady_state_force
from rt_ctrl.config import load_config
from rt_ctrl.errors import ConfigError
from rt_ctrl.friction.law import DynamicFrictionLaw, FrictionSet
from rt_ctrl.sim_plant import plant_reference
from rt_ctrl.sim_plant.plant import Plant
from rt_ctrl.sim_plant.rig import plant_params

NO_VISCOUS = ["model.positive.b_nms_rad=0", "model.negative.b_nms_rad=0"]
STIFF = ["model.dynamic.sigma0_nm_rad=1e5", "model.dynamic.sigma1_nms_rad=51"]


def law(name: str, *overrides: str, which: FrictionSet = FrictionSet.ASYMMETRIC):
    return load_config(None, list(overrides)).model.friction_law(name, which)


def plant(name: str, *overrides: str, substeps: int = 8) -> Plant:
    cfg = load_config(None, [f"plant.friction_law={name}", "plant.friction_set=asymmetric",
                             *overrides])  # fmt: skip
    return Plant(plant_params(cfg), q0_rad=0.0, substeps=substeps)


def stribeck_force(lg, v: float) -> float:
    """g(|v|) sgn(v) + sigma2 v from the branch of v's direction (Stribeck's own code)."""
    br = lg.steady.branch(v)
    return math.copysign(br.g(abs(v)), v) + br.b_nms_rad * v


def test_every_dynamic_law_is_a_dynamic_friction_law():
    for name in ("dahl", "lugre", "bliman_sorine"):
        lw = law(name)
        assert isinstance(lw, DynamicFrictionLaw) and lw.n_states == len(lw.initial_state())
        assert lw.stribeck_branches() is None  # the seed's static theory refuses them


# --------------------------------------------------------------------------- LuGre


@pytest.mark.parametrize("v", speeds(1e-4, 10.0, 10))
def test_lugre_steady_state_is_the_stribeck_curve(v):
    lg = law("lugre")
    ref = stribeck_force(lg, v)
    assert steady_state_force(lg, v) == pytest.approx(ref, rel=1e-9)
    # the state's fixed point, reached by integration, is where the bristle rate is 0
    z = lg.steady_state(v)
    assert lg.state_rhs(v, z)[0] == pytest.approx(0.0, abs=1e-12 * abs(v))


@pytest.mark.parametrize("torque", [0.7, -0.62, 1.1])
def test_the_plant_slides_at_the_speed_where_lugre_steady_state_balances_the_torque(torque):
    p = plant("lugre", substeps=2)
    for _ in range(12_000):  # 12 s: the viscous transient decays many times over
        p.advance(1e-3, torque)
    assert math.copysign(1.0, p.v) == math.copysign(1.0, torque)
    assert stribeck_force(p.params.friction, p.v) == pytest.approx(torque, rel=1e-9)


def test_lugre_at_rest_holds_a_torque_below_breakaway_by_presliding_alone():
    for overrides, n in (((), 8), (STIFF, 1)):
        p = plant("lugre", *overrides, substeps=n)
        s0 = p.params.friction.sigma0_nm_rad
        torque = 0.5 * p.params.friction.fs_pos_nm
        for _ in range(3000):
            p.advance(1e-3, torque)
        assert abs(p.v) < 1e-12
        assert s0 * p.friction_state[0] == pytest.approx(torque, rel=1e-9)
        assert 0.0 < p.q < 3.0 * torque / s0  # a presliding deflection, not a slide


def _reference_error(name: str, overrides: tuple[str, ...], substeps: int, ref, torques):
    p = plant(name, *overrides, substeps=substeps)
    q = []
    for u in torques:
        p.advance(1e-3, u)
        q.append(p.q)
    return float(np.max(np.abs(np.array(q) - ref)))


@pytest.mark.parametrize("overrides", [(), STIFF], ids=["default", "sigma0=1e5"])
def test_lugre_substep_is_second_order_against_the_radau_reference(overrides):
    """Breakaway, slip and reversals of a 10 Hz torque sine over 0.1 s."""
    torques = [0.7 * math.sin(2.0 * math.pi * k / 100) for k in range(100)]
    p = plant("lugre", *overrides)
    ref = np.array(plant_reference.simulate_states(p.params, torques, 1e-3))[:, 0]
    n = np.array([1, 2, 4, 8, 16])
    err = np.array([_reference_error("lugre", overrides, k, ref, torques) for k in n])
    assert err[0] < 2e-5  # one step per millisecond is already within half a count
    order = -np.polyfit(np.log(n), np.log(err), 1)[0]
    assert order > 1.8  # second order (a first-order scheme gives 1)


def test_lugre_is_stable_at_one_step_per_millisecond_when_stiff():
    p = plant("lugre", *STIFF, substeps=1)
    for u in [1.5, -1.5, 0.0, 0.3] * 3:
        for _ in range(300):
            p.advance(1e-3, u)
            assert math.isfinite(p.q) and abs(p.v) < 40.0
    assert abs(p.v) < 1e-12
    assert p.params.friction.sigma0_nm_rad * p.friction_state[0] == pytest.approx(0.3, rel=1e-9)


# --------------------------------------------------------------------------- Dahl


@pytest.mark.parametrize("k", [10.0, 1.0])
def test_dahl_alpha_1_loop_matches_its_closed_form(k):
    dl = law("dahl", *NO_VISCOUS, which=FrictionSet.MEAN)
    fc, s0 = dl.steady.fc_pos_nm, dl.sigma0_nm_rad
    amplitude = k * fc / s0
    loop = hysteresis_loop(dl, amplitude, 1.0)
    assert loop.peak_nm == pytest.approx(fc * math.tanh(k), rel=1e-6)
    assert loop.area_j == pytest.approx(4.0 * fc**2 / s0 * (k - math.tanh(k)), rel=1e-6)


def test_dahl_is_rate_independent():
    dl = law("dahl", *NO_VISCOUS, "model.dynamic.alpha=1.5", which=FrictionSet.MEAN)
    slow, fast = (hysteresis_loop(dl, 1e-4, f) for f in (0.1, 10.0))
    assert fast.peak_nm == pytest.approx(slow.peak_nm, rel=1e-8)
    assert fast.area_j == pytest.approx(slow.area_j, rel=1e-8)


# alpha < 1 is left out: (1 - F/Fc sgn v)^alpha has an infinite slope as F nears Fc, and
# the Radau reference (a numerical Jacobian, rtol 1e-9) stalls there for minutes (alpha
# 0.5 did not finish in 300 s with scipy 1.17.1); the law's own step does not need it
@pytest.mark.parametrize("alpha", [1.0, 1.5, 2.0])
def test_dahl_substep_follows_the_reference(alpha):
    torques = [0.6 * math.sin(2.0 * math.pi * k / 100) for k in range(100)]
    over = (f"model.dynamic.alpha={alpha}",)
    p = plant("dahl", *over)
    ref = np.array(plant_reference.simulate_states(p.params, torques, 1e-3, rtol=1e-9))[:, 0]
    assert _reference_error("dahl", over, 8, ref, torques) < 2e-6  # 0.04 counts


# --------------------------------------------------------------------------- Bliman-Sorine


def test_bliman_sorine_peaks_at_fs_from_rest_and_slides_at_fc():
    bs = law("bliman_sorine")
    st = bs.steady
    for v, fs, fc, b in ((1.0, bs.fs_pos_nm, st.fc_pos_nm, st.b_pos_nms_rad),
                         (-1.0, bs.fs_neg_nm, st.fc_neg_nm, st.b_neg_nms_rad)):  # fmt: skip
        # the state along the distance from the unloaded contact (scipy, not the law's step)
        sol = solve_ivp(
            lambda _t, x, v=v: bs.state_rhs(v, tuple(x)), (0.0, 2e-2), [0.0, 0.0],
            method="LSODA", rtol=1e-12, atol=1e-15, dense_output=True,
        )  # fmt: skip
        t = np.linspace(0.0, 2e-2, 200_001)
        f = v * sol.sol(t).sum(axis=0)
        assert f.max() == pytest.approx(fs, rel=1e-7)
        assert f[-1] == pytest.approx(fc, rel=1e-9)
        assert v * steady_state_force(bs, v) == pytest.approx(fc + b, rel=1e-9)


def test_bliman_sorine_substep_follows_the_reference():
    torques = [0.45 * math.sin(2.0 * math.pi * k / 100) for k in range(100)]  # below the peak
    p = plant("bliman_sorine")
    ref = np.array(plant_reference.simulate_states(p.params, torques, 1e-3, rtol=1e-9))[:, 0]
    e8 = _reference_error("bliman_sorine", (), 8, ref, torques)
    e16 = _reference_error("bliman_sorine", (), 16, ref, torques)
    assert e8 < 1e-6 and e8 / e16 > 3.0


# --------------------------------------------------------------------------- configuration


def test_dynamic_parameters_are_one_shared_section():
    cfg = load_config(None, ["model.dynamic.sigma0_nm_rad=2e4", "model.dynamic.alpha=2"])
    assert cfg.model.friction_law("lugre", FrictionSet.MEAN).sigma0_nm_rad == 2e4
    assert cfg.model.friction_law("dahl", FrictionSet.MEAN).alpha == 2.0
    with pytest.raises(ConfigError, match=r"model.lugre: the friction law lugre has no "
                       r"parameters of its own \(it reads .*dynamic.sigma0_nm_rad"):  # fmt: skip
        load_config(None, ["model.lugre.sigma0_nm_rad=1"])
    with pytest.raises(ConfigError, match=r"model.dynamic.bs_eta: expected a number > 0 and < 1"):
        load_config(None, ["model.dynamic.bs_eta=1"])


def test_a_dynamic_plant_starting_in_motion_starts_in_its_steady_state():
    cfg = load_config(None, ["plant.friction_law=lugre", "plant.v0_rad_s=0.5"])
    p = Plant(plant_params(cfg), q0_rad=0.0, v0_rad_s=0.5)
    assert p.friction_state == p.params.friction.steady_state(0.5)
