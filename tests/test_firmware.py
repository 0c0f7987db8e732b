"""The firmware tick: unwrapping, control law, fault latch, tolerance of bad samples."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rt_ctrl.config import load_config
from rt_ctrl.control.firmware import Firmware
from rt_ctrl.control.safety import CountUnwrapper, Fault

RAD_PER_COUNT = 2 * math.pi / 131072


def firmware(*overrides: str) -> Firmware:
    return Firmware.from_config(load_config(None, overrides))


@given(
    bits=st.integers(min_value=4, max_value=40),
    start=st.integers(min_value=-(2**60), max_value=2**60),
    steps=st.lists(st.integers(min_value=-7, max_value=7), max_size=200),
)
def test_unwrapper_tracks_any_path_of_small_steps(bits, start, steps):
    half = 1 << (bits - 1)
    start = (start % (1 << bits)) - half  # a representable absolute start
    u = CountUnwrapper(bits)
    true = start
    assert u.update(true & ((1 << bits) - 1)) == start
    for d in steps:
        true += d
        assert u.update(true & ((1 << bits) - 1)) == true


@given(
    bits=st.integers(min_value=8, max_value=40),  # half range above every step
    steps=st.lists(st.integers(min_value=-50, max_value=50), max_size=100),
    limit=st.integers(min_value=0, max_value=30),
)
def test_update_within_moves_only_on_steps_inside_the_limit(bits, steps, limit):
    u, ref = CountUnwrapper(bits), CountUnwrapper(bits)
    mask = (1 << bits) - 1
    u.update(0)
    ref.update(0)
    true = 0
    for d in steps:
        raw = (true + d) & mask
        if u.update_within(raw, limit):
            assert abs(d) <= limit
            true += d
            assert u.count == ref.update(raw) == true
        else:
            assert abs(d) > limit and u.rejected == d and u.count == true


def test_first_reading_is_signed():
    u = CountUnwrapper(16)
    assert u.update(0xFFFF) == -1


def test_control_law_on_the_first_tick():
    fw = firmware("plant.q0_rad=0.0")
    counts = 10430  # 0.5 rad
    u = fw.step(counts, 0.0)
    q = counts * RAD_PER_COUNT
    assert fw.q == pytest.approx(q)
    assert fw.law.qhat == 0.0  # started at rest
    assert fw.law.u_c == pytest.approx(-0.4 * q)
    assert fw.law.u_fc == 0.0  # sgn(0) = 0
    assert u == pytest.approx(-0.4 * q)


def test_compensation_follows_the_sign_of_the_estimate():
    fw = firmware()
    fw.step(0, 0.0)
    fw.step(50, 0.001)  # moving positively: qhat > 0
    assert fw.law.qhat > 0
    assert fw.law.u_fc == pytest.approx(fw.law.friction.positive.g(fw.law.qhat))
    fw2 = firmware("controller.r=0.5")
    fw2.step(0, 0.0)
    fw2.step(-50, 0.001)
    assert fw2.law.u_fc == pytest.approx(-0.5 * fw2.law.friction.negative.g(-fw2.law.qhat))


def test_torque_limit_clamps_the_command():
    fw = firmware("controller.torque_limit_nm=0.1")
    assert fw.step(100000, 0.0) == -0.1


def test_non_finite_latches_and_commands_zero_from_then_on():
    fw = firmware()
    fw.law.kp = math.nan  # a corrupted gain: NaN reaches u
    assert fw.step(100, 0.0) == 0.0
    assert fw.fault == Fault.NON_FINITE
    fw.law.kp = 0.4
    for k in range(1, 5):
        assert fw.step(100, k * 1e-3) == 0.0  # latched: stays at zero
    assert "non-finite" in fw.fault_reason
    fw.clear_fault()
    assert fw.step(100, 0.005) != 0.0


def test_soft_limit_latches():
    fw = firmware("controller.soft_limit_rad=1.0")
    assert fw.step(int(1.2 / RAD_PER_COUNT), 0.0) == 0.0
    assert fw.fault == Fault.SOFT_LIMIT


def test_bad_samples_are_tolerated_up_to_the_limit():
    fw = firmware("controller.max_bad_samples=2")
    fw.step(1000, 0.0)
    for k in (1, 2):
        fw.step_missing(k * 1e-3)
        assert fw.fault == Fault.NONE
    fw.step(1000, 0.003)  # a good sample resets the run
    for k in (4, 5):
        fw.step_missing(k * 1e-3)
    assert fw.fault == Fault.NONE
    assert fw.step_missing(0.006) == 0.0
    assert fw.fault == Fault.BAD_SAMPLES
    assert fw.bad_samples_total == 5


def test_tick_does_not_allocate_new_objects_per_tick():
    import tracemalloc

    fw = firmware()
    for k in range(100):
        fw.step(10430 - k, k * 1e-3)
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for k in range(100, 2100):
        fw.step(10430 - k, k * 1e-3)
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(s.size_diff for s in after.compare_to(before, "filename") if s.size_diff > 0)
    assert grown < 4096  # 2000 ticks: nothing retained per tick


# ---------------------------------------------------------------- plausibility

CPR = 131072


def test_default_speed_limit_is_derived_and_finite_without_viscous_friction():
    from rt_ctrl.config.checks import derived_max_speed_rad_s, plausible_step_counts

    cfg = load_config(None)
    v = derived_max_speed_rad_s(cfg)
    # 1.5 * tau / b_min + (tau / J) * T with tau = 2 Nm, b_min = 0.0790, J = 0.026
    assert v == pytest.approx(1.5 * 2.0 / 0.0790 + 2.0 / 0.026 / 1000.0)
    assert plausible_step_counts(cfg) == pytest.approx(v / 1000.0 / RAD_PER_COUNT + 16)
    no_b = load_config(None, ["model.positive.b_nms_rad=0", "model.negative.b_nms_rad=0"])
    v0 = derived_max_speed_rad_s(no_b)
    # b = 0: bounded by full acceleration from rest across the soft-limit range
    assert math.isfinite(v0)
    assert v0 == pytest.approx(1.5 * math.sqrt(4 * 2.0 / 0.026 * 6.2832) + 2.0 / 0.026 / 1000)
    assert firmware("controller.max_speed_rad_s=5").safety.max_speed_rad_s == 5.0


def _window(fw: Firmware, ticks: int = 1) -> float:
    return fw.safety.max_speed_rad_s * ticks * 1e-3 / RAD_PER_COUNT + fw.safety.jump_margin_counts


def test_implausible_jump_is_a_rejected_sample_and_the_position_is_held():
    fw = firmware()
    fw.step(1000, 0.0)
    jump = int(_window(fw)) + 50  # beyond what the arm can move in one period
    fw.step(1000 + jump, 1e-3)
    # main: taken as motion (q jumped by 0.04 rad and the PD answered it)
    assert fw.fault == Fault.NONE
    assert fw.safety.counts == 1000 and fw.q == pytest.approx(1000 * RAD_PER_COUNT)
    assert fw.safety.unwrapper.count == 1000  # the check ran before the unwrapper moved
    assert fw.safety.bad_samples == 1 and fw.bad_samples_total == 1
    assert fw.rejected_samples_total == 1
    fw.step(1000 + 20, 2e-3)  # plausible again: accepted, relative to the last accepted one
    assert fw.safety.counts == 1020 and fw.safety.bad_samples == 0


def test_window_grows_with_the_ticks_since_the_last_accepted_sample():
    fw = firmware("controller.max_bad_samples=5")
    fw.step(0, 0.0)
    jump = int(1.5 * _window(fw))
    fw.step_missing(1e-3)
    fw.step(jump, 2e-3)  # two periods since the last accepted sample: plausible
    assert fw.safety.counts == jump and fw.bad_samples_total == 1
    fw.step(2 * jump, 3e-3)  # one period: 1.5 windows is not
    assert fw.safety.counts == jump and fw.rejected_samples_total == 1
    fw.step(2 * jump, 4e-3)  # ... and the window keeps growing while samples are rejected
    assert fw.safety.counts == 2 * jump and fw.safety.bad_samples == 0


def test_repeated_implausible_samples_latch_bad_samples_naming_the_jump():
    fw = firmware("controller.max_bad_samples=2")
    fw.step(0, 0.0)
    for k in range(1, 4):
        fw.step(30000, k * 1e-3)
    assert fw.fault == Fault.BAD_SAMPLES and fw.u == 0.0
    assert "implausible jump of +30000 counts" in fw.fault_reason


@pytest.mark.parametrize("turns", [1, -1, 2, -3])
def test_whole_revolution_jump_latches_a_sensor_fault(turns):
    fw = firmware()
    fw.step(5000, 0.0)
    fw.step(5003, 1e-3)
    d = turns * CPR + 7  # a multi-turn reset: a whole turn, plus a little motion
    assert fw.step(5003 + d, 2e-3) == 0.0  # main: the arm was driven a whole turn
    assert fw.fault == Fault.SENSOR and fw.u == 0.0
    assert f"{turns:+d} rev ({d:+d} counts)" in fw.fault_reason
    assert "encoder of the in-process rig" in fw.fault_reason
    assert fw.safety.counts == 5003  # the jump never reached the unwrapper
    assert fw.step(5003 + d, 3e-3) == 0.0  # latched


def test_clear_fault_after_a_sensor_fault_rereads_the_absolute_position():
    fw = firmware()
    fw.step(-5000, 0.0)
    fw.step(-5000 + CPR, 1e-3)  # the multi-turn count went from -1 to 0
    assert fw.fault == Fault.SENSOR
    fw.clear_fault()  # the operator has re-homed the arm
    fw.step(-5000 + CPR, 2e-3)
    assert fw.fault == Fault.NONE and fw.safety.counts == -5000 + CPR
