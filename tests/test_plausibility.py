"""Plausible samples end to end.

Over the in-process protocol stack (CiA 402 drive on the CAN hub, serial encoder
on an in-memory line) a bit error on the encoder line must never move the arm:
the firmware rejects what the arm cannot do and latches a multi-turn jump as a
sensor fault. And a counter too narrow or an encoder too coarse for the loop is
refused at load, in one line.
"""

from __future__ import annotations

import math
import random

import pytest

from rt_ctrl.app import cia402_driver, stack_encoder_client
from rt_ctrl.cli import main
from rt_ctrl.config import apply_overrides, load_config
from rt_ctrl.config.checks import plausible_step_counts
from rt_ctrl.control.firmware import Firmware
from rt_ctrl.control.safety import Fault
from rt_ctrl.drivers.cia402 import State
from rt_ctrl.drivers.encoder_codec import REQUEST_MULTI_TURN_RESET, REQUEST_POSITION
from rt_ctrl.drivers.inprocess import InProcessDriver
from rt_ctrl.drivers.serial_link import LineFault
from rt_ctrl.errors import ConfigError
from rt_ctrl.runtime.loop import LockstepClock, run
from rt_ctrl.sim_plant.can_stack import build_can_stack
from rt_ctrl.sim_plant.rig import build_rig

BRING_UP_TICKS = 3  # SYNCs before OPERATION ENABLED on the virtual drive
RAD_PER_COUNT = 2 * math.pi / 131072


class HookedClock(LockstepClock):
    """Lockstep time that calls ``hook(k)`` before handing out tick k (fault injection)."""

    def __init__(self, rate_hz, hook):
        super().__init__(rate_hz)
        self.hook = hook

    def wait(self, k):
        self.hook(k)
        return super().wait(k)


def _encoder_stack(*overrides: str):
    cfg = apply_overrides(
        load_config(),
        ["driver.kind=sim_can", "driver.position_source=encoder", *overrides],
    )
    stack = build_can_stack(cfg)
    request_line = LineFault()  # controller -> encoder
    reply_line = LineFault()  # encoder -> controller
    stack.encoder_port._port.tx_fault = request_line  # the in-memory end behind the proxy
    stack.encoder.port.tx_fault = reply_line
    drv = cia402_driver(cfg, stack.controller_bus, stack_encoder_client(cfg, stack))
    return cfg, stack, drv, request_line, reply_line


def _margin_rad(cfg) -> float:
    return plausible_step_counts(cfg) * RAD_PER_COUNT


def test_one_bit_error_that_resets_the_multi_turn_count_faults_and_holds_the_arm():
    # q < 0 throughout: the encoder's turn count is -1, so a multi-turn reset shifts the
    # reading by +1 rev. main: the arm is driven a whole turn down, fault none.
    cfg, stack, drv, request_line, _ = _encoder_stack(
        "plant.q0_rad=-0.5", "reference.offset_rad=-0.3", "loop.duration_s=2"
    )
    k_fault = 700
    armed: dict[str, float] = {}

    def hook(k):
        if k == k_fault:
            assert REQUEST_POSITION ^ 0x60 == REQUEST_MULTI_TURN_RESET  # a 2-bit error
            request_line.corrupt_next(0, 0x60)
            armed["q"] = stack.rig.plant.q

    fw = Firmware.from_config(cfg)
    res = run(drv, fw, HookedClock(1e3, hook), 2.0)
    assert stack.encoder.turn_offset == -1  # the encoder really did reset its count
    # Two layers would catch it: the encoder client sees its reply echo the reset request
    # it never sent (DRIVER, on the tick itself), and behind it the firmware's check of
    # every sample (SENSOR, on the next tick, tests/test_firmware.py). The first wins.
    assert res.fault == Fault.DRIVER and "multi-turn reset" in res.fault_reason
    # the read of tick k_fault raised: that tick sent no command; the last recorded tick
    # is the one before it, and the fault is the run's (and the record's event)
    assert res.ticks == k_fault - BRING_UP_TICKS
    assert res.log.ticks["fault"][-1] == 0
    assert stack.rig.applied_nm == 0.0 and stack.rig.pending_nm == 0.0
    assert stack.drive.state is not State.OPERATION_ENABLED
    q_true = stack.rig.plant.q
    assert abs(q_true - armed["q"]) < _margin_rad(cfg)
    assert abs(q_true - fw.q) < _margin_rad(cfg)  # the arm is where the firmware believes


def test_a_multi_turn_jump_in_the_drives_position_latches_sensor_and_holds_the_arm():
    # The drive's 0x6064 jumps a whole turn (its encoder's turn count was lost): no layer
    # below the firmware can tell this from motion; the plausibility check must.
    cfg = load_config(None, ["driver.kind=sim_can", "plant.q0_rad=-0.5",
                             "reference.offset_rad=-0.3", "loop.duration_s=2"])  # fmt: skip
    stack = build_can_stack(cfg)
    drv = cia402_driver(cfg, stack.controller_bus)
    k_fault = 700
    armed: dict[str, float] = {}
    real_counts, shift = stack.rig.encoder.counts, [0]
    stack.rig.encoder.counts = lambda q: real_counts(q) + shift[0]  # type: ignore[method-assign]

    def hook(k):
        if k == k_fault:
            shift[0] = cfg.encoder.counts_per_rev
            armed["q"] = stack.rig.plant.q

    fw = Firmware.from_config(cfg)
    res = run(drv, fw, HookedClock(1e3, hook), 2.0)
    assert res.fault == Fault.SENSOR, res.fault_reason
    assert "drive node 1 position 0x6064" in res.fault_reason and "+1 rev" in res.fault_reason
    assert stack.rig.applied_nm == 0.0 and stack.rig.pending_nm == 0.0
    assert abs(stack.rig.plant.q - armed["q"]) < _margin_rad(cfg)
    assert abs(stack.rig.plant.q - fw.q) < _margin_rad(cfg)


def test_random_line_noise_on_the_encoder_line_never_moves_the_arm_unseen():
    # 5 % of requests and of replies get a random bit pattern xored in (seeded). On main
    # this seed leaves the arm at -12.7 rad with "fault none" (two multi-turn resets).
    cfg, stack, drv, request_line, reply_line = _encoder_stack(
        "plant.q0_rad=-0.5", "loop.duration_s=3"
    )
    rng = random.Random(8)
    limit = cfg.controller.torque_limit_nm
    seen = {"max_u": 0.0}

    def hook(_k):
        if rng.random() < 0.05:
            request_line.corrupt_next(0, rng.randrange(1, 256))
        if rng.random() < 0.05:
            reply_line.corrupt_next(rng.randrange(0, 9), rng.randrange(1, 256))
        seen["max_u"] = max(seen["max_u"], abs(stack.rig.applied_nm))

    fw = Firmware.from_config(cfg)
    res = run(drv, fw, HookedClock(1e3, hook), 3.0)
    assert request_line.bytes_corrupted > 0 and reply_line.bytes_corrupted > 0
    assert stack.encoder.turn_offset != 0  # the noise did hit a multi-turn reset
    # the client's check of its echo (DRIVER) or the firmware's (SENSOR): either stops it
    assert res.fault in (Fault.SENSOR, Fault.DRIVER), res.fault_reason
    assert seen["max_u"] <= limit
    assert stack.rig.applied_nm == 0.0 and stack.rig.pending_nm == 0.0
    assert abs(stack.rig.plant.q - fw.q) < _margin_rad(cfg)
    assert abs(stack.rig.plant.q) < 0.6  # never left the neighbourhood of its path


# ---------------------------------------------------------------- refused at load


def test_counter_narrower_than_a_turn_is_refused_in_one_line(tmp_path):
    p = tmp_path / "narrow.yaml"
    p.write_text("encoder:\n  counts_per_rev: 131072\n  wrap_bits: 16\n")
    with pytest.raises(ConfigError) as info:
        load_config(p)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"{p}: encoder.wrap_bits: expected ")
    assert "wrap_bits >= 19" in msg and msg.endswith("got 16")
    assert load_config(None, ["encoder.wrap_bits=19"]).encoder.wrap_bits == 19


def test_encoder_too_coarse_for_the_loop_is_refused():
    with pytest.raises(ConfigError) as info:
        load_config(None, ["encoder.counts_per_rev=1"])
    msg = str(info.value)
    assert "encoder.counts_per_rev: expected at least 166 counts per revolution" in msg
    assert msg.endswith("got 1")
    load_config(None, ["encoder.counts_per_rev=4096"])  # 12 bit at 1 kHz is fine


def test_speed_limit_beyond_half_a_turn_per_tick_is_refused():
    with pytest.raises(ConfigError, match=r"controller\.max_speed_rad_s: expected a plausible"):
        load_config(None, ["controller.max_speed_rad_s=4000"])


def test_narrow_counter_from_2_rad_is_refused_by_the_cli_and_a_wide_one_is_right(capsys):
    # main: exit 0, "final error 0, settled", while the arm rests at pi (3.142 rad)
    args = ["run", "--duration", "1", "--set", "encoder.wrap_bits=16", "--set", "plant.q0_rad=2"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "encoder.wrap_bits: expected" in err and err.endswith("got 16")
    # 19 bits, the narrowest accepted: the firmware reads 2 rad as 2 rad and brings it home
    cfg = load_config(None, ["encoder.wrap_bits=19", "plant.q0_rad=2", "loop.duration_s=6"])
    rig = build_rig(cfg)
    fw = Firmware.from_config(cfg)
    res = run(InProcessDriver(rig), fw, LockstepClock(1e3), 6.0)
    assert res.fault == Fault.NONE
    assert res.log.column("q_rad")[0] == pytest.approx(2.0, abs=1e-4)
    assert abs(rig.plant.q) < 0.01 and abs(rig.plant.q - fw.q) < 1e-4


# --------------------------------------------------------------------------- a persistent step


def _safety(max_bad: int, jitter_s: float):
    from rt_ctrl.control.safety import TickSafety

    cfg = load_config()
    return TickSafety(
        counts_per_rev=131072, wrap_bits=32, max_bad_samples=max_bad,
        max_speed_rad_s=38.05, jump_margin_counts=16.0, sensor="test encoder",
        inertia_kgm2=cfg.model.inertia_kgm2, torque_limit_nm=2.0, jitter_s=jitter_s,
    )  # fmt: skip


@pytest.mark.parametrize("max_bad,jitter_s", [(3, 0.0), (10, 1e-3)])  # default, hil.yaml
@pytest.mark.parametrize("step", [300, 810, 2000, 5000, 7964, -5000])
def test_a_persistent_step_is_a_fault_never_motion(max_bad, jitter_s, step):
    """Before: each rejected sample widened the next window by max_speed * dt (810
    counts a tick), so a step of up to max_bad_samples x 810 counts was taken as motion
    once it fitted. Now the window is what the arm can travel from the last trusted
    sample under the torque applied: the step is rejected until BAD_SAMPLES."""
    s = _safety(max_bad, jitter_s)
    dt = 1e-3
    k = 0
    for k in range(50):  # at rest, holding torque on (the shell keeps the command there)
        s.u = 0.5429
        assert s.take_sample(1000, k * dt)
    trusted = s.counts
    for i in range(1, max_bad + 5):
        s.u = 0.5429
        assert not s.take_sample(1000 + step, (k + i) * dt)
        assert s.counts == trusted  # never moved
        if s.fault:
            break
    assert s.fault == Fault.BAD_SAMPLES, (step, s.fault, s.fault_reason)
    assert s.rejected_samples_total == max_bad + 1 and "implausible jump" in s.fault_reason


def test_the_window_after_rejections_is_the_travel_from_the_trusted_state():
    """At speed v the window of the n-th tick after the last trusted sample is the travel
    at most v plus what the applied torque can add, never max_speed * n ticks."""
    s = _safety(20, 0.0)
    dt, v = 1e-3, 10.0 / RAD_PER_COUNT  # 10 rad/s in counts/s
    c = 0
    for k in range(20):
        s.u = 0.3
        c = round(v * k * dt)
        assert s.take_sample(c, k * dt)
    windows = []
    t0 = 19 * dt
    for n in range(1, 8):
        s.u = 0.3
        s.take_sample(c + 10**6, t0 + n * dt)  # far away: rejected, its window recorded
        windows.append(s.unwrapper.rejected)  # (the difference; the window is below)
    # the arm at 10 rad/s travels 208 counts a tick; the old window grew 810 a tick
    s2 = _safety(20, 0.0)
    for k in range(20):
        s2.u = 0.3
        assert s2.take_sample(round(v * k * dt), k * dt)
    for n in (1, 3, 6):
        pos = c + round(v * n * dt)  # where the arm really is: inside
        s3 = _safety(20, 0.0)
        for k in range(20):
            s3.u = 0.3
            assert s3.take_sample(round(v * k * dt), k * dt)
        assert s3.take_sample(pos, t0 + n * dt)
        # 1.6 times the true travel plus a few hundred counts is already out
        far = c + round(1.6 * v * n * dt) + 400
        assert not s2.take_sample(far, t0 + n * dt)
    assert s2.counts == c and not s2.fault


def test_noise_motion_and_the_wall_clock_jitter_are_never_rejected():
    """The tighter window rejects nothing real: encoder noise, a sine and a step of the
    set-point in closed loop, with the jitter allowance of a wall-clock run as well."""
    from rt_ctrl.app import run_config

    for over in (
        ["plant.noise_counts=2", "reference.kind=sine", "reference.amplitude_rad=1",
         "reference.frequency_hz=2"],
        ["reference.kind=step", "reference.amplitude_rad=3", "reference.start_s=1",
         "controller.kp=2"],
        ["plant.noise_counts=0.5", "reference.kind=ramp", "reference.rate_rad_s=2"],
    ):  # fmt: skip
        cfg = load_config(None, ["loop.duration_s=4", "controller.soft_limit_rad=20", *over])
        res = run_config(cfg)
        assert res.rejected_samples == 0 and res.fault == Fault.NONE, (over, res.fault_reason)
        assert abs(res.log.column("qhat_rad_s")).max() > 0.5  # the arm did move
