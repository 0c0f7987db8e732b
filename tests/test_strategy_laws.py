"""Each strategy's own mechanism, tick by tick or on a plant where its answer is known."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from rt_ctrl.app import run_config
from rt_ctrl.config import load_config
from rt_ctrl.control.firmware import build_law
from rt_ctrl.control.laws.dob import Filter2
from rt_ctrl.control.motion import Stillness, velocity_filter
from rt_ctrl.errors import ConfigError

RAD = 2.0 * math.pi / 131072
H = 1e-3


def _law(name: str, *sets: str):
    return build_law(load_config(None, [f"controller.law={name}", *sets]))


# --------------------------------------------------------------------------- motion


def test_the_velocity_filter_has_no_bias_at_a_constant_speed_beyond_the_hold():
    f = velocity_filter(80.0, "foh")
    f.reset(0.0)
    v = 0.3
    for k in range(1, 2000):
        f.propagate(v * (k - 1) * H, 0.0, H, v * k * H)
    assert f.estimate(v * 1999 * H) == pytest.approx(v, rel=1e-9)


def test_stillness_is_robust_to_encoder_noise_and_sees_a_slow_creep():
    rng = np.random.default_rng(5)
    st = Stillness(131072, 2.0, 0.02)
    st.reset(7 * RAD, 0.0)
    moved = 0
    for k in range(1, 5000):
        st.update(math.floor(7.3 + rng.normal(0.0, 0.5)) * RAD, k * H)
        moved += st.moved
    assert moved == 0 and st.stuck
    for k in range(5000, 5200):  # 0.1 count a tick: 100 counts/s
        st.update(math.floor(7.3 + 0.1 * (k - 5000)) * RAD, k * H)
        moved += st.moved
    assert moved >= 5


# --------------------------------------------------------------------------- pid, pid_reset


def test_pid_anti_windup_keeps_the_integrator_at_the_clamp():
    law = _law("pid")
    law.reset(0.0, 0.0)
    for k in range(10000):  # 1 rad short for 10 s with the command clamped at 2 Nm
        u = law.update(0.0, 1.0, k * H, H if k else 0.0)
    assert u == pytest.approx(2.0)
    # back-calculation: I settles where ki e + (u - u_unsat) / aw_time = 0, i.e.
    # I = u_clamp - kp e + aw_time ki e, instead of winding up for as long as it is clamped
    c = law.core
    assert law.u_i == pytest.approx(2.0 - c.kp * 1.0 + 0.07 * c.ki * 1.0, rel=1e-6)


def test_pid_reset_resets_where_the_error_changes_sign_beyond_the_band():
    law = _law("pid_reset", "controller.pid_reset.band_counts=2")
    law.reset(0.0, 0.0)
    for k in range(100):
        law.update(-10 * RAD, 0.0, k * H, H if k else 0.0)  # e = +10 counts: winds up
    assert law.u_i > 0.0 and law.resets == 0
    law.update(1 * RAD, 0.0, 0.1, H)  # inside the band: no reset
    assert law.resets == 0
    law.update(-3 * RAD, 0.0, 0.101, H)  # back to the first side: still none
    law.update(5 * RAD, 0.0, 0.102, H)  # out on the other side: reset
    assert law.resets == 1
    assert law.u_i == pytest.approx(law.core.ki * (-5 * RAD) * H, abs=1e-9)


def test_pid_reset_does_not_reset_while_the_set_point_moves():
    law = _law("pid_reset")
    law.reset(0.0, 0.0)
    for k in range(200):
        e = 10 * RAD if (k // 20) % 2 else -10 * RAD
        law.update(0.0, e + 1e-6 * k, k * H, H if k else 0.0)
    assert law.resets == 0


# --------------------------------------------------------------------------- dither


def test_dither_adds_exactly_its_sine_to_the_pd():
    law = _law("dither", "controller.dither.amplitude_nm=0.4", "controller.dither.frequency_hz=50")
    law.reset(0.1, 0.0)
    for k in range(100):
        t = k * H
        u = law.update(0.1, 0.0, t, H if k else 0.0)
        pd = 0.4 * (0.0 - 0.1) - 0.02 * law.qhat
        assert u - pd == pytest.approx(0.4 * math.sin(2 * math.pi * 50 * t), abs=1e-12)


def test_a_dither_beyond_a_quarter_of_the_rate_is_refused():
    with pytest.raises(ConfigError, match="frequency_hz"):
        _law("dither", "controller.dither.frequency_hz=300")


# --------------------------------------------------------------------------- impulsive


def test_one_pulse_moves_a_coulomb_arm_by_its_error():
    """On a Coulomb arm (friction Fc while sliding, no viscous part) the pulse of
    Yang and Tomizuka lands the arm on the target, to the rounding of its width."""
    sets = ["controller.law=impulsive", "plant.friction_law=coulomb", "plant.q0_rad=0.05",
            "loop.duration_s=0.4"]  # fmt: skip
    res = run_config(load_config(None, sets))
    t = res.log.ticks
    mode = t["mode"]
    first_coast = int(np.argmax((mode[1:] == 0) & (mode[:-1] == 1))) + 1
    still = t[first_coast + 200 : first_coast + 210]  # after the coast
    assert res.summary["fault"] is None
    assert abs(still["q_rad"].mean()) < 0.02 * 0.05  # within 2 % of the 0.05 rad it moved


def test_impulsive_rests_at_zero_torque_within_its_band():
    s = run_config(load_config(None, ["controller.law=impulsive", "loop.duration_s=10"])).summary
    assert s["rest_torque_nm"] == 0.0 and abs(s["final_error_counts"]) <= 2
    assert s["hunting"] is False


# --------------------------------------------------------------------------- adaptive


def test_adaptive_learns_the_scale_of_the_arms_friction_while_it_moves():
    sets = ["controller.law=adaptive", "plant.friction_scale=1.2", "plant.q0_rad=0.0",
            "reference.kind=sine", "reference.amplitude_rad=0.3", "reference.frequency_hz=0.2",
            "loop.duration_s=30"]  # fmt: skip
    res = run_config(load_config(None, sets))
    theta = res.log.ticks["theta_hat"]
    assert theta[0] == 1.0
    assert abs(np.median(theta[-5000:]) - 1.2) < abs(1.0 - 1.2) / 2  # most of the way


# --------------------------------------------------------------------------- dob


def test_the_q_filter_is_the_exact_zero_order_hold_discretisation():
    w, h = 40.0, 1e-3
    A = np.array([[0.0, 1.0], [-w * w, -2.0 * w]])
    B = np.array([0.0, w * w])
    M = expm(np.block([[A, B[:, None]], [np.zeros((1, 3))]]) * h)
    f = Filter2(w)
    f.x, f.v = 0.3, -1.2
    f.step(0.7, h)
    want = M[:2, :2] @ np.array([0.3, -1.2]) + M[:2, 2] * 0.7
    assert (f.x, f.v) == pytest.approx(tuple(want), rel=1e-12, abs=1e-15)


def test_dob_on_a_frictionless_arm_estimates_no_disturbance_but_its_quantisation():
    """Without friction the estimate is about zero; what remains is the encoder's count
    seen through Q (J s^2): J w_q^2 times a count or two."""
    sets = ["controller.law=dob", "plant.friction_scale=0", "loop.duration_s=5"]
    res = run_config(load_config(None, sets))
    d = res.log.ticks["d_hat_nm"][-1000:]
    quantum = 0.026 * 200.0**2 * RAD
    assert abs(d.mean()) < quantum and np.abs(d).max() < 2.5 * quantum


# --------------------------------------------------------------------------- learning


def test_learning_is_pd_fc_for_a_reference_that_does_not_repeat():
    law = _law("learning", "reference.kind=ramp", "reference.rate_rad_s=0.01")
    seed = _law("pd_fc", "reference.kind=ramp", "reference.rate_rad_s=0.01")
    assert law.active == 0.0
    law.reset(0.0, 0.0)
    seed.reset(0.0, 0.0)
    for k in range(500):
        q = 1e-5 * k
        args = (q, 0.01 * k * H, k * H, H if k else 0.0)
        assert law.update(*args) == seed.update(*args)
    assert law.u_learned == 0.0


def test_learning_reduces_the_error_from_one_period_to_the_next():
    """On the sine the seed's law leaves 600 counts RMS period after period (its PD is slow
    and its compensation acts on a lagging velocity estimate); the table learns that."""
    sets = ["controller.law=learning", "plant.q0_rad=0.0", "reference.kind=sine",
            "reference.amplitude_rad=0.1", "reference.frequency_hz=0.2",
            "loop.duration_s=40"]  # fmt: skip
    t = run_config(load_config(None, sets)).log.ticks
    e = t["q_ref_rad"] - t["q_rad"]
    second = np.sqrt(np.mean(e[5000:10000] ** 2))
    last = np.sqrt(np.mean(e[-5000:] ** 2))
    assert last < 0.5 * second


# --------------------------------------------------------------------------- robust, fuzzy_pi


def test_robust_switching_torque_is_bounded_by_its_margin_times_fs():
    law = _law("robust", "controller.robust.margin=1.1")
    law.reset(0.0, 0.0)
    for k in range(50):
        law.update(0.0, 0.5, k * H, H if k else 0.0)
        assert abs(law.u_sw) <= 1.1 * 0.5429 + 1e-12
    assert law.u_sw == pytest.approx(1.1 * 0.5429, rel=1e-3)  # saturated far from the target


def test_fuzzy_pi_integrates_only_near_the_target_and_while_slow():
    law = _law("fuzzy_pi", "controller.fuzzy_pi.ki_stuck=0.5")  # a factor that shows rule 1
    p = law.core
    law.reset(0.0, 0.0)
    law.update(0.0, 0.0, 0.0, 0.0)  # e = 0, still: rule 1 alone
    assert law.ki_s == pytest.approx(p.ki * 0.5)
    law.update(0.0, 1.0, H, H)  # far: rules 3-4, still: the base ki
    assert law.ki_s == pytest.approx(p.ki, rel=1e-6)


# --------------------------------------------------------------------------- robust_impulsive


def test_robust_impulsive_hands_over_near_a_fixed_target_and_back_with_hysteresis():
    law = _law("robust_impulsive", "controller.robust_impulsive.enter_counts=20",
               "controller.robust_impulsive.leave_counts=60")  # fmt: skip
    law.reset(0.0, 0.0)
    k = 0

    def tick(q: float, q_ref: float) -> float:
        nonlocal k
        u = law.update(q, q_ref, k * H, H if k else 0.0)
        k += 1
        return u

    tick(0.0, 100 * RAD)  # far: robust's command
    assert law.mode_value == 0.0
    pulses = []
    for _ in range(200):  # still, 10 counts short of a fixed target: hands over
        u = tick(90 * RAD, 100 * RAD)
        if law.mode_value == 1.0:  # the command is impulsive's: a pulse or 0 Nm
            assert u == (law.u_pulse if law.pulse_mode == 1.0 else 0.0)
            pulses.append(u)
    assert law.mode_value == 1.0 and max(pulses) > 0.5429  # it fired, beyond breakaway
    for _ in range(50):  # 50 counts past (a pulse overshooting): within leave, stays
        tick(150 * RAD, 100 * RAD)
    assert law.mode_value == 1.0
    tick(161 * RAD, 100 * RAD)  # beyond leave_counts: robust again
    assert law.mode_value == 0.0
    for _ in range(200):
        tick(100 * RAD, 100 * RAD)
    assert law.mode_value == 1.0
    u = tick(100 * RAD, 100.5 * RAD)  # the reference moves: robust again, its command
    assert law.mode_value == 0.0
    assert u == pytest.approx(law.robust.kp * 0.5 * RAD - law.robust.kd * law.qhat + law.u_sw)


def test_robust_impulsive_refuses_a_leave_band_inside_the_enter_band():
    with pytest.raises(ConfigError, match="leave_counts"):
        _law("robust_impulsive", "controller.robust_impulsive.enter_counts=20",
             "controller.robust_impulsive.leave_counts=20")  # fmt: skip


def _summary(law: str, *sets: str) -> dict:
    return run_config(load_config(None, [f"controller.law={law}", *sets])).summary


def test_robust_impulsive_rests_where_pd_fc_hunts():
    """The model's friction 1.25 times the arm's (plant.friction_scale 0.8): pd_fc
    overcompensates and hunts; the hybrid rests within impulsive's band, at 0 Nm."""
    sets = ("plant.friction_scale=0.8", "loop.duration_s=20")
    seed = _summary("pd_fc", *sets)
    assert seed["hunting"] is True
    s = _summary("robust_impulsive", *sets)
    assert s["fault"] is None and s["hunting"] is False
    assert s["rest_torque_nm"] == 0.0
    assert abs(s["final_error_counts"]) <= 2
    assert s["settling_time_s"] is not None


@pytest.mark.parametrize(
    "sets",
    [
        ("reference.kind=ramp", "reference.rate_rad_s=0.02", "loop.duration_s=10"),
        ("reference.kind=sine", "reference.amplitude_rad=0.1", "reference.frequency_hz=0.2",
         "loop.duration_s=10"),
    ],
)  # fmt: skip
def test_robust_impulsive_tracks_as_robust_does(sets):
    """While the reference moves the command is robust's, so is the tracking error."""
    sets = ("plant.q0_rad=0.0", "plant.friction_scale=1.2", *sets)
    alone = _summary("robust", *sets)
    both = _summary("robust_impulsive", *sets)
    assert both["fault"] is None
    assert both["tracking_rms_rad"] == pytest.approx(alone["tracking_rms_rad"], rel=0.05)
    if alone["reversal_spike_rad"] is not None:  # the sine's
        assert both["reversal_spike_rad"] == pytest.approx(alone["reversal_spike_rad"], rel=0.05)
