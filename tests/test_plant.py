"""The virtual arm: exact stiction, breakaway, run-down, reversals, convergence order."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from rt_ctrl.friction.law import FrictionSet
from rt_ctrl.friction.stribeck import INERTIA_KGM2, TABLE_4_1, Stribeck, StribeckBranch
from rt_ctrl.sim_plant import plant_reference
from rt_ctrl.sim_plant.encoder import Encoder
from rt_ctrl.sim_plant.plant import Plant, PlantParams, moreau_step

MEAN = TABLE_4_1.select(FrictionSet.MEAN)
DT = 1e-3


def params(friction: Stribeck = MEAN, **kw) -> PlantParams:
    return PlantParams(INERTIA_KGM2, friction, **kw)


@pytest.mark.parametrize("friction", [MEAN, TABLE_4_1], ids=["mean", "asymmetric"])
@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_held_below_breakaway_does_not_move_one_count(friction, direction):
    fs = friction.branch(direction).fs_nm
    plant = Plant(params(friction), q0_rad=0.3, substeps=8)
    enc = Encoder(131072)
    c0 = enc.counts(plant.q)
    for _ in range(10_000):  # 10 s at 1 kHz
        plant.advance(DT, direction * 0.9 * fs)
        assert enc.counts(plant.q) == c0
    assert plant.q == 0.3 and plant.v == 0.0


@pytest.mark.parametrize("friction", [MEAN, TABLE_4_1], ids=["mean", "asymmetric"])
@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_above_breakaway_moves_in_the_pushed_direction(friction, direction):
    fs = friction.branch(direction).fs_nm
    plant = Plant(params(friction), substeps=8)
    for _ in range(100):
        plant.advance(DT, direction * 1.1 * fs)
    assert direction * plant.v > 0.0
    assert direction * plant.q > 0.0


def test_asymmetric_breakaway_levels_differ_by_direction():
    # 0.55 Nm lies between Fs- = 0.5123 and Fs+ = 0.5735: it holds one way, not the other.
    up = Plant(params(TABLE_4_1))
    down = Plant(params(TABLE_4_1))
    for _ in range(200):
        up.advance(DT, 0.55)
        down.advance(DT, -0.55)
    assert up.q == 0.0 and up.v == 0.0
    assert down.q < 0.0


def test_coulomb_viscous_run_down_matches_closed_form():
    fc, b, v0 = 0.39385, 0.0809, 2.0
    coulomb = StribeckBranch(fs_nm=fc, fc_nm=fc, vs_rad_s=0.07525, beta=1.0, b_nms_rad=b)
    p = params(Stribeck(coulomb, coulomb))
    J = INERTIA_KGM2
    tau_s = J / b
    t_stop = tau_s * math.log(1.0 + b * v0 / fc)
    # q(t) = (v0 + Fc/b) tau (1 - exp(-t/tau)) - (Fc/b) t, evaluated at the stop.
    q_stop = (v0 + fc / b) * tau_s * (1.0 - math.exp(-t_stop / tau_s)) - fc / b * t_stop
    plant = Plant(p, v0_rad_s=v0, substeps=50)
    t, stopped_at = 0.0, None
    for _ in range(400):
        plant.advance(DT, 0.0)
        t += DT
        if stopped_at is None and plant.v == 0.0:
            stopped_at = t
        if 0.0 < t < t_stop - 2 * DT:  # still sliding: check the velocity closed form
            v_exact = (v0 + fc / b) * math.exp(-t / tau_s) - fc / b
            assert plant.v == pytest.approx(v_exact, abs=2e-3)
    assert stopped_at == pytest.approx(t_stop, abs=2 * DT)
    assert plant.q == pytest.approx(q_stop, rel=2e-3)
    assert plant.v == 0.0  # and it stays stopped: no creep after the stop


def test_no_chattering_at_velocity_reversals():
    """Under a slow sine torque the velocity changes sign only where the torque reverses it."""
    plant = Plant(params(), substeps=8)
    signs = []
    for k in range(4000):  # 4 s, 1 Hz sine of 1 Nm: 8 reversals
        plant.advance(DT, 1.0 * math.sin(2 * math.pi * k * DT))
        if plant.v != 0.0:
            signs.append(1 if plant.v > 0 else -1)
    flips = sum(1 for a, b in itertools.pairwise(signs) if a != b)
    assert flips == 7  # the first half-period starts from rest: 7 sign changes in 4 s
    # between reversals, runs of one sign are long (hundreds of ms), never a few ticks
    runs, n = [], 1
    for a, b in itertools.pairwise(signs):
        if a == b:
            n += 1
        else:
            runs.append(n)
            n = 1
    assert min(runs) > 200


SINE = [0.8 * math.sin(2 * math.pi * k * DT) for k in range(1000)]  # 1 s, ZOH at 1 kHz


def _open_loop_positions(substeps: int) -> np.ndarray:
    plant = Plant(params(), substeps=substeps)
    out = np.empty(len(SINE))
    for k, u in enumerate(SINE):
        plant.advance(DT, u)
        out[k] = plant.q
    return out


def test_error_against_event_driven_reference_shrinks_first_order():
    # the reference locates every stop and applies the stick test exactly (sim_plant/event_driven)
    ref = np.array([q for q, _ in plant_reference.simulate(params(), SINE, DT)])
    errs = [np.max(np.abs(_open_loop_positions(n) - ref)) for n in (2, 4, 8, 16)]
    ratios = [errs[i] / errs[i + 1] for i in range(3)]
    # Moreau-Jean is first order: halving the substep halves the error (observed 2.0)
    for r in ratios:
        assert 1.8 < r < 2.2, (errs, ratios)
    assert errs[2] < 2.5e-4  # the default 8 substeps: 1.9e-4 rad over this 1 s


def test_event_driven_reference_is_converged_and_matches_the_run_down():
    a = np.array(plant_reference.simulate(params(), SINE, DT))
    b = np.array(plant_reference.simulate(params(), SINE, DT, h_s=1e-5))
    assert np.max(np.abs(a - b)) < 1e-8
    fc, bv, v0 = 0.39385, 0.0809, 2.0
    coulomb = StribeckBranch(fs_nm=fc, fc_nm=fc, vs_rad_s=0.07525, beta=1.0, b_nms_rad=bv)
    tau_s = INERTIA_KGM2 / bv
    t_stop = tau_s * math.log(1.0 + bv * v0 / fc)
    q_stop = (v0 + fc / bv) * tau_s * (1.0 - math.exp(-t_stop / tau_s)) - fc / bv * t_stop
    out = plant_reference.simulate(params(Stribeck(coulomb, coulomb)), [0.0] * 400, DT, v0_rad_s=v0)
    assert out[-1] == (pytest.approx(q_stop, rel=1e-8), 0.0)


def test_moreau_step_sticks_exactly_and_is_pure():
    p = params()
    x = (0.1, 0.0, 0.0)
    assert moreau_step(x, 0.5, 1e-4, p) == (0.1, 0.0, 0.5)
    assert x == (0.1, 0.0, 0.0)


def test_torque_limit_and_lag():
    p = params(torque_limit_nm=1.0, torque_lag_s=0.01)
    plant = Plant(p, substeps=4)
    plant.advance(0.01, 5.0)  # clamped to 1 Nm, reached to 1 - 1/e in one time constant
    assert plant.tau == pytest.approx(1.0 - math.exp(-1.0), rel=1e-9)
    for _ in range(100):
        plant.advance(0.01, 5.0)
    assert plant.tau == pytest.approx(1.0, abs=1e-12)


def test_encoder_quantises_wraps_and_noise_is_seeded():
    enc = Encoder(131072, wrap_bits=16)
    assert enc.counts(2 * math.pi) == 131072
    assert enc.raw(2 * math.pi) == 131072 % 65536
    assert enc.raw(-1e-9) == 65535  # floor(-tiny) = -1, wrapped
    a = Encoder(8000, noise_counts=2.0, seed=7)
    b = Encoder(8000, noise_counts=2.0, seed=7)
    sa = [a.counts(0.1) for _ in range(50)]
    assert sa == [b.counts(0.1) for _ in range(50)]
    assert len(set(sa)) > 1
    # raw (its own arithmetic, the rig's per tick) is counts modulo the register, noise too
    a, b = Encoder(8000, 12, 2.0, seed=3), Encoder(8000, 12, 2.0, seed=3)
    qs = [0.37 * math.sin(i / 9.0) - 0.2 for i in range(400)]
    assert [a.raw(q) for q in qs] == [b.counts(q) & 0xFFF for q in qs]


def test_slip_phase_matches_rk4_of_the_slip_rhs():
    """In a pure slip phase (v > 0 throughout) the kernel converges to the smooth ODE,
    Stribeck term included: an independent check of the implicit slip equation."""
    from rt_ctrl.sim_plant.plant import slip_rhs

    p = params(torque_lag_s=0.005)
    u, t_end = 0.45, 0.2  # between Fc and Fs: the Stribeck dip decides the acceleration

    def rk4(h: float) -> tuple[float, float]:
        x = (0.0, 0.3, 0.0)
        for _ in range(round(t_end / h)):
            k1 = slip_rhs(0.0, x, u, p)
            k2 = slip_rhs(0.0, tuple(a + h / 2 * b for a, b in zip(x, k1, strict=True)), u, p)
            k3 = slip_rhs(0.0, tuple(a + h / 2 * b for a, b in zip(x, k2, strict=True)), u, p)
            k4 = slip_rhs(0.0, tuple(a + h * b for a, b in zip(x, k3, strict=True)), u, p)
            x = tuple(
                a + h / 6 * (b + 2 * c + 2 * d + e)
                for a, b, c, d, e in zip(x, k1, k2, k3, k4, strict=True)
            )
            assert x[1] > 0.0  # still slipping: the comparison stays in the smooth regime
        return x[0], x[1]

    q_ref, v_ref = rk4(1e-4)
    errs = []
    for n in (20, 40, 80):  # substeps of 10, 5, 2.5 ms -> h = 0.5, 0.25, 0.125 ms
        plant = Plant(p, v0_rad_s=0.3, substeps=n)
        for _ in range(20):
            plant.advance(0.01, u)
        errs.append((abs(plant.q - q_ref), abs(plant.v - v_ref)))
    assert errs[-1][0] < 1e-4 and errs[-1][1] < 1e-3
    assert errs[0][0] / errs[1][0] == pytest.approx(2.0, rel=0.15)  # first order
    assert errs[1][0] / errs[2][0] == pytest.approx(2.0, rel=0.15)
