"""Closed-loop behaviour of the firmware against the virtual rig, in simulated time.

These are the seed's cases: exact compensation above L_c settles; below L_c an
equilibrium set leaves an error; over-compensation cycles; no compensation
leaves a much larger error; and a coarse encoder makes the loop hunt.
"""

from __future__ import annotations

import math

import numpy as np
from conftest import closed_loop

from rt_ctrl.config import load_config
from rt_ctrl.control.safety import Fault
from rt_ctrl.friction.law import FrictionSet
from rt_ctrl.friction.stribeck import TABLE_4_1
from rt_ctrl.record.recorder import SEED_LAYOUT

LAYOUT = SEED_LAYOUT  # the seed's law's rows (pd_fc)

MEAN = TABLE_4_1.select(FrictionSet.MEAN).positive
J = 0.026


def equilibrium_bound_rad(L: float, kp: float = 0.4, kd: float = 0.02, r: float = 1.0) -> float:
    """max |x1| of the equilibrium set (docs/model.md), by bisection on G(x) = Fs for x > 0.

    Independent of rt_ctrl.analysis on purpose: G(x) = (b + L J) x + r g(x), mean set.
    """
    b = MEAN.b_nms_rad

    def G(x: float) -> float:
        return (b + L * J) * x + r * (
            MEAN.fc_nm + (MEAN.fs_nm - MEAN.fc_nm) * math.exp(-x / MEAN.vs_rad_s)
        )

    lo, hi = 1e-12, 10.0  # G(lo) < Fs inside the set when it exists, G(hi) > Fs
    if G(lo) >= MEAN.fs_nm:
        return 0.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if G(mid) < MEAN.fs_nm else (lo, mid)
    return (L * J + b + kd) / kp * lo


def tail_ptp_counts(res, seconds: float) -> int:
    c = res.log.column("counts")
    return int(np.ptp(c[-int(seconds * 1000) :]))


def test_default_settles_within_3_counts():
    cfg, res, s = closed_loop("loop.duration_s=40")
    assert cfg.controller.L == 80.0 and cfg.controller.r == 1.0 and cfg.plant.q0_rad == 0.5
    assert s["fault"] is None
    assert abs(s["final_error_counts"]) <= 3
    # and at rest, not passing through. Near the origin the loop first hunts: the
    # compensator pushes at +-Fs on the sign of a tiny qhat, and just above L_c the
    # net push beyond stiction is small. Over q0 in [0.40, 0.60] rad every run came
    # to rest at 0 counts, after 2.5 to 21.5 s (9.2 s from 0.5 rad), hence 40 s here.
    assert tail_ptp_counts(res, 10.0) == 0


def test_coarse_encoder_hunts_around_zero():
    """At 8000 counts/rev the quantised velocity estimate keeps the arm hunting.

    One count is 0.785 mrad: the observer sees a staircase whose steps kick qhat
    (and with it sgn(qhat) and the full stiction compensation) back and forth.
    """
    _, res, s = closed_loop("encoder.counts_per_rev=8000")
    assert s["fault"] is None
    ptp = tail_ptp_counts(res, 5.0)
    assert 2 <= ptp <= 60  # a small cycle of a few to tens of counts, never settling
    assert tail_ptp_counts(res, 0.5) > 0
    # the same run at 17 bit rests at zero: the hunting is the encoder's doing
    _, fine, _ = closed_loop()
    assert tail_ptp_counts(fine, 5.0) == 0


def test_below_critical_gain_sticks_inside_the_equilibrium_set():
    cfg, res, s = closed_loop("controller.L=40", "loop.duration_s=20")
    bound = equilibrium_bound_rad(40.0)
    assert bound > 0.0
    err = abs(s["final_error_rad"])
    one_count = 2 * math.pi / cfg.encoder.counts_per_rev
    assert err > 10 * one_count  # a real steady-state error, not quantisation
    assert err <= bound + one_count
    assert tail_ptp_counts(res, 5.0) == 0  # stuck


def test_bound_vanishes_above_critical_gain():
    assert equilibrium_bound_rad(73.0) > 0.0
    assert equilibrium_bound_rad(73.2) == 0.0


def test_over_compensation_keeps_oscillating():
    _, res, s = closed_loop("controller.r=1.2", "controller.L=73.5", "loop.duration_s=20")
    assert s["fault"] is None
    assert s["settling_time_s"] is None
    # still swinging by hundreds of counts in every one of the last five seconds
    c = res.log.column("counts")
    for k in range(5):
        window = c[len(c) - (k + 1) * 1000 : len(c) - k * 1000]
        assert np.ptp(window) > 500


def test_without_compensation_error_is_many_times_larger():
    # q0 = 2 rad: kp q0 = 0.8 Nm exceeds stiction, so both runs move before they stick
    _, _, off = closed_loop("controller.r=0", "plant.q0_rad=2.0", "loop.duration_s=20")
    _, _, on = closed_loop("controller.r=1", "plant.q0_rad=2.0", "loop.duration_s=20")
    assert abs(off["final_error_counts"]) > 1000
    assert abs(off["final_error_counts"]) > 20 * max(abs(on["final_error_counts"]), 1.0)
    # without compensation the arm stops where kp |e| no longer beats stiction
    assert abs(off["final_error_rad"]) <= MEAN.fs_nm / 0.4 + 1e-3


def test_same_seed_twice_gives_bit_identical_logs():
    args = ("plant.noise_counts=0.7", "plant.seed=11", "loop.duration_s=2")
    # everything but the wall-clock columns (when the tick woke, how long it took)
    cols = [n for n in LAYOUT.names if n not in ("wall_s", "late_s", "run_s")]

    def raw(ticks) -> bytes:
        return b"".join(ticks[c].tobytes() for c in cols)

    runs = [raw(closed_loop(*args)[1].log.ticks) for _ in range(2)]
    assert runs[0] == runs[1]
    other = closed_loop("plant.noise_counts=0.7", "plant.seed=12", "loop.duration_s=2")[1]
    assert raw(other.log.ticks) != runs[0]  # the seed matters


def test_asymmetric_plant_and_compensator_run():
    _, _, s = closed_loop("plant.friction_set=asymmetric", "controller.friction_set=asymmetric")
    assert s["fault"] is None
    assert abs(s["final_error_counts"]) < 100


def test_step_reference_is_reached():
    _, res, s = closed_loop(
        "reference.kind=step",
        "reference.amplitude_rad=0.3",
        "reference.start_s=1.0",
        "plant.q0_rad=0.0",
    )
    assert s["fault"] is None
    q_ref = res.log.column("q_ref_rad")
    assert q_ref[0] == 0.0 and q_ref[-1] == 0.3
    assert abs(s["final_error_counts"]) <= 3


def test_slow_ramp_is_smooth_with_compensation_and_stick_slips_without():
    """0.05 rad/s is below the Stribeck velocity: the regime where friction bites."""
    ramp = ("reference.kind=ramp", "reference.rate_rad_s=0.05", "plant.q0_rad=0.0")
    _, on, s_on = closed_loop(*ramp)
    _, off, s_off = closed_loop(*ramp, "controller.r=0")
    assert s_on["fault"] is None and s_off["fault"] is None

    def tail_error_ptp(res):
        e = res.log.column("q_ref_rad") - res.log.column("q_rad")
        return np.ptp(e[-3000:])

    def stuck_fraction(res):
        dq = np.diff(res.log.column("counts")[-3000:])
        return np.mean(dq == 0)

    # compensated: a constant lag (type-1 ramp error), the arm never stops
    assert tail_error_ptp(on) < 1e-3
    assert stuck_fraction(on) < 0.01
    # uncompensated: the error saws up and down, the arm spends most ticks stuck
    assert tail_error_ptp(off) > 20 * tail_error_ptp(on)
    assert stuck_fraction(off) > 0.5


def test_sine_reference_is_followed():
    # 0.2 Hz is below the PD loop's ~0.6 Hz natural frequency (sqrt(kp/J)/2pi): q follows
    _, res, s = closed_loop(
        "reference.kind=sine",
        "reference.amplitude_rad=0.2",
        "reference.frequency_hz=0.2",
        "plant.q0_rad=0.0",
    )
    assert s["fault"] is None
    q, q_ref = res.log.column("q_rad")[-5000:], res.log.column("q_ref_rad")[-5000:]
    assert np.corrcoef(q, q_ref)[0, 1] > 0.9
    assert 0.5 < np.ptp(q) / np.ptp(q_ref) < 1.5


def test_counter_wrap_is_unwrapped_in_closed_loop():
    # the narrowest counter accepted at 17 bit/rev (19 bits: half range above one turn
    # plus a tick's plausible step) wraps from 0 to 2**19 - 1 below zero;
    # a -0.5 rad/s ramp from +0.2 rad crosses it
    _cfg, res, s = closed_loop(
        "encoder.wrap_bits=19",
        "plant.q0_rad=0.2",
        "reference.kind=ramp",
        "reference.offset_rad=0.2",
        "reference.rate_rad_s=-0.5",
        "loop.duration_s=8",
    )
    assert s["fault"] is None
    q, counts = res.log.column("q_rad"), res.log.column("counts")
    assert q[-1] < -3.3  # below -pi: the raw counter wrapped on the way
    assert counts[0] > 0 and counts[-1] < 0  # through zero: raw 0 -> 2**19 - 1
    assert np.all(np.diff(q) < 0.01)  # no jump of a turn anywhere


def test_soft_limit_latches_a_fault_and_zero_torque():
    _cfg, res, s = closed_loop(
        "controller.soft_limit_rad=0.8",
        "reference.kind=step",
        "reference.amplitude_rad=1.5",
        "plant.q0_rad=0.0",
    )
    assert s["fault"] == Fault.SOFT_LIMIT.name
    assert "soft limit" in s["fault_reason"]
    last = res.log.ticks[-1]
    assert last["fault"] == Fault.SOFT_LIMIT and last["u_nm"] == 0.0
    assert abs(last["q_rad"]) > 0.8


def test_config_default_file_is_the_defaults():
    assert load_config("configs/default.yaml") == load_config(None)
