"""The friction laws: golden values, breakaway sets, exact stiction in the plant, slip solves."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rt_ctrl.config import load_config
from rt_ctrl.errors import ConfigError, LawError
from rt_ctrl.friction.law import FrictionLaw, FrictionSet
from rt_ctrl.friction.stribeck import TABLE_4_1
from rt_ctrl.plugins import FRICTION_LAWS
from rt_ctrl.sim_plant.moreau import velocity_update, velocity_update_array
from rt_ctrl.sim_plant.plant import Plant, PlantParams

J = 0.026
STATIC = ["coulomb", "coulomb_viscous", "stribeck", "karnopp"]
#: laws with internal states: tests/test_friction_dynamic.py
DYNAMIC = ["dahl", "lugre", "bliman_sorine"]


def law(name: str, *overrides: str) -> FrictionLaw:
    """The law ``name`` on Table 4.1's per-direction parameters."""
    cfg = load_config(
        None, [f"plant.friction_law={name}", "plant.friction_set=asymmetric", *overrides]
    )
    return cfg.plant_friction()


def test_every_builtin_law_is_registered_and_static_or_dynamic() -> None:
    assert FRICTION_LAWS.builtin_names() == [*STATIC, *DYNAMIC]
    for name in STATIC:
        f = law(name)
        assert isinstance(f, FrictionLaw) and f.name == name and f.n_states == 0
    for name in DYNAMIC:
        f = law(name)
        assert isinstance(f, FrictionLaw) and f.name == name and f.n_states > 0


# ------------------------------------------------------------------ golden values


def test_stribeck_golden_values() -> None:
    # g(v) = Fc + (Fs - Fc) exp(-v/vs) (beta = 1), Table 4.1, written out by hand
    f = law("stribeck")
    assert f.dry(0.01) == pytest.approx(0.5498937436133999, rel=1e-15)
    assert f.dry(0.0688) == pytest.approx(0.4631949624844167, rel=1e-15)
    assert f.slip_force(0.5) == pytest.approx(0.44052178268186615, rel=1e-15)  # + b v
    assert f.slip_force(-0.05) == pytest.approx(-0.45967431345721854, rel=1e-15)
    assert f.dry(0.0) == 0.0  # sgn(0) = 0: the compensator's law
    assert (f.fs_pos_nm, f.fs_neg_nm) == (0.5735, 0.5123)


@pytest.mark.parametrize("beta", [1.0, 0.6, 1.7, 400.0])
def test_stribeck_dry_is_the_branches_g_bit_for_bit(beta: float) -> None:
    # dry() writes g's arithmetic in on flattened constants (the compensators' tick)
    from rt_ctrl.friction.stribeck import Stribeck, StribeckBranch

    pos = StribeckBranch(0.5735, 0.3990, 0.0688, beta, 0.0828)
    neg = StribeckBranch(0.5123, 0.3887, 0.0817, 0.5 * beta + 0.5, 0.0790)
    law = Stribeck(pos, neg)
    rng = np.random.default_rng(7)
    vs = [float(v) for v in (*rng.normal(0.0, 0.1, 3000), *rng.normal(0.0, 30.0, 300))]
    vs += [1e300, -1e300]  # beyond a float's power at beta > 1: g is exactly Fc
    vs += [0.0, -0.0, 5e-324, -5e-324, math.inf, -math.inf, math.nan]
    for v in vs:
        want = pos.g(v) if v > 0.0 else (-neg.g(-v) if v < 0.0 else 0.0)
        assert np.float64(law.dry(v)).tobytes() == np.float64(want).tobytes(), v


def test_coulomb_laws_golden_values() -> None:
    c = law("coulomb")
    assert (c.dry(1e-9), c.dry(-3.0), c.dry(0.0)) == (0.399, -0.3887, 0.0)
    assert (c.fs_pos_nm, c.fs_neg_nm) == (0.399, 0.3887)  # no stiction peak
    cv = law("coulomb_viscous")
    assert cv.slip_force(2.0) == pytest.approx(0.399 + 0.0828 * 2.0, rel=1e-15)
    assert cv.slip_force(-2.0) == pytest.approx(-0.3887 - 0.0790 * 2.0, rel=1e-15)
    assert cv.dry(2.0) == 0.399  # the compensator's dry part has no viscous term


def test_karnopp_band_is_a_dead_zone_of_the_compensation() -> None:
    k = law("karnopp", "model.karnopp.dv_rad_s=0.01")
    s = law("stribeck")
    assert k.dry(0.009) == 0.0 and k.dry(-0.009) == 0.0
    assert k.dry(0.02) == s.dry(0.02) and k.dry(-0.5) == s.dry(-0.5)
    assert (k.fs_pos_nm, k.fs_neg_nm) == (s.fs_pos_nm, s.fs_neg_nm)
    assert k.stribeck_branches() is None  # the theory does not cover it


@pytest.mark.parametrize("name", STATIC)
def test_the_breakaway_set_at_rest(name: str) -> None:
    f = law(name)
    fp, fn = f.fs_pos_nm, f.fs_neg_nm
    for u, sticks in [(fp, True), (-fn, True), (0.0, True), (math.nextafter(fp, 9), False),
                      (math.nextafter(-fn, -9), False), (0.99 * fp, True)]:  # fmt: skip
        assert bool(f.sticks(u)) is sticks, u
    arr = np.array([fp, -fn, 1.01 * fp, -1.01 * fn])
    np.testing.assert_array_equal(f.sticks(arr), [True, True, False, False])


# ------------------------------------------------------------------ the plant


@pytest.mark.parametrize("name", STATIC)
@pytest.mark.parametrize("side", [1.0, -1.0])
def test_no_creep_at_099_fs_for_ten_seconds(name: str, side: float) -> None:
    f = law(name)
    u = side * 0.99 * (f.fs_pos_nm if side > 0 else f.fs_neg_nm)
    plant = Plant(PlantParams(J, f, torque_limit_nm=2.0), q0_rad=0.3, substeps=8)
    for _ in range(10_000):  # 10 s at 1 kHz, the command applied at once
        plant.advance(1e-3, u)
    assert plant.q == 0.3 and plant.v == 0.0  # exactly: friction takes the whole torque


@pytest.mark.parametrize("name", STATIC)
def test_breakaway_just_above_fs_moves_the_arm(name: str) -> None:
    f = law(name)
    plant = Plant(PlantParams(J, f, torque_limit_nm=2.0), q0_rad=0.0, substeps=8)
    for _ in range(100):
        plant.advance(1e-3, 1.01 * f.fs_pos_nm)
    assert plant.q > 0.0 and plant.v > 0.0


@settings(max_examples=200, deadline=None)
@given(
    name=st.sampled_from(STATIC),
    pabs=st.floats(0.0, 5.0, allow_nan=False),
    positive=st.booleans(),
    h=st.sampled_from([1e-4, 1.25e-4, 1e-3]),
)
def test_the_slip_solve_solves_the_implicit_step(
    name: str, pabs: float, positive: bool, h: float
) -> None:
    f = law(name, "model.karnopp.dv_rad_s=0.005")
    fs = f.fs_pos_nm if positive else f.fs_neg_nm
    pabs = fs + pabs  # only beyond the breakaway torque is there a slip
    if pabs == fs:
        return
    w = f.slip_speed(pabs, J / h, positive)
    assert w > 0.0
    if name == "karnopp" and w <= 0.005:  # inside the band friction is saturated at Fs
        assert J / h * w + fs == pytest.approx(pabs, rel=1e-12, abs=1e-12)
        return
    v = w if positive else -w
    assert J / h * w + abs(f.slip_force(v)) == pytest.approx(pabs, rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("name", STATIC)
def test_the_vectorised_update_is_the_scalar_one(name: str) -> None:
    f = law(name)
    rng = np.random.default_rng(3)
    v = np.concatenate([rng.uniform(-2, 2, 200), np.zeros(60)])
    tau = np.concatenate([rng.uniform(-1.5, 1.5, 200), rng.uniform(-0.6, 0.6, 60)])
    vn, stuck = velocity_update_array(v, tau, 1e-3, J, f)
    ref = np.array([velocity_update(a, b, 1e-3, J, f) for a, b in zip(v, tau, strict=True)])
    assert np.array_equal(stuck, ref == 0.0) and stuck.sum() > 20
    np.testing.assert_allclose(vn, ref, rtol=0, atol=2e-7)


def test_the_mean_set_and_the_scale_apply_to_every_law() -> None:
    for name in [*STATIC, *DYNAMIC]:
        mean = load_config(None, [f"plant.friction_law={name}"]).plant_friction()
        assert mean.fs_pos_nm == mean.fs_neg_nm  # the mean set is symmetric
        scaled = load_config(None, [f"plant.friction_law={name}", "plant.friction_scale=1.1"])
        assert scaled.plant_friction().fs_pos_nm == pytest.approx(1.1 * mean.fs_pos_nm)
    assert TABLE_4_1.select(FrictionSet.MEAN).fs_pos_nm == pytest.approx(0.5429)


# ------------------------------------------------------------------ config and the theory


def test_an_unknown_law_is_refused_with_the_names_there_are() -> None:
    with pytest.raises(ConfigError, match=r"plant\.friction_law: expected one of coulomb, "):
        load_config(None, ["plant.friction_law=lugreish"])
    with pytest.raises(ConfigError, match=r"model\.stribeck: the friction law stribeck has no"):
        load_config(None, ["model.stribeck.x=1"])
    with pytest.raises(ConfigError, match=r"model\.karnopp\.dv_rad_s: expected a number > 0"):
        load_config(None, ["model.karnopp.dv_rad_s=0"])


def test_the_theory_refuses_a_law_it_does_not_cover() -> None:
    from rt_ctrl.analysis.equilibrium import ClosedLoopParams

    cfg = load_config(None, ["plant.friction_law=karnopp"])
    with pytest.raises(LawError, match=r"plant\.friction_law: the seed's theory .* not karnopp"):
        ClosedLoopParams.from_config(cfg)
    # a Coulomb law is Stribeck's with Fs = Fc: covered
    p = ClosedLoopParams.from_config(load_config(None, ["controller.friction_law=coulomb"]))
    assert p.compensator.positive.fs_nm == p.compensator.positive.fc_nm


def test_a_stribeck_law_pickles_and_copies_with_its_dry_callable() -> None:
    # dry is a callable built from the branches (rt_ctrl.friction.stribeck_dry): a law
    # sent to a worker process or deep-copied must come back whole, equal and callable
    import copy
    import pickle

    from rt_ctrl.friction.stribeck import TABLE_4_1

    for other in (pickle.loads(pickle.dumps(TABLE_4_1)), copy.deepcopy(TABLE_4_1)):
        assert other == TABLE_4_1 and hash(other) == hash(TABLE_4_1)
        assert [other.dry(v) for v in (0.03, -0.2, 0.0)] == [
            TABLE_4_1.dry(v) for v in (0.03, -0.2, 0.0)
        ]
    dry = pickle.loads(pickle.dumps(TABLE_4_1.dry))
    assert dry(0.03) == TABLE_4_1.dry(0.03)


def test_the_seed_law_calls_the_stribeck_dry_directly_and_other_laws_through_dry() -> None:
    from rt_ctrl.control.laws.pd_fc import PdFc
    from rt_ctrl.friction.stribeck import TABLE_4_1

    args = dict(inertia_kgm2=0.026, observer_b_nms_rad=0.08, kp=10.0, kd=1.0, L=80.0, r=1.0)
    seed = PdFc(friction=TABLE_4_1, **args)
    assert seed._stribeck_dry is TABLE_4_1.dry
    coulomb = law("coulomb")
    other = PdFc(friction=coulomb, **args)
    assert other._stribeck_dry is None
    for pd, f in ((seed, TABLE_4_1), (other, coulomb)):
        pd.reset(0.0, 0.0)
        pd.update(0.001, 0.1, 0.001, 0.001)  # the arm moved: qhat != 0
        assert pd.qhat != 0.0 and pd.u_fc != 0.0
        assert pd.u_fc == pd.r * f.dry(pd.qhat)
