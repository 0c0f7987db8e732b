"""A second opinion on the position, and a stuck sensor (in process, lockstep).

Before: a wrong but CRC-valid encoder reading was never compared with the drive's own
position (0x6064): a stuck encoder let the arm run to -12.3 rad with the firmware at
0.45 rad, a multi-turn reset before the run left the arm a turn away, a drift of 100
counts a tick ended at -8.8 rad against 0.8 rad, all without a fault.
"""

from __future__ import annotations

import math

import pytest

from rt_ctrl.app import cia402_driver, run_config, stack_encoder_client
from rt_ctrl.config import load_config
from rt_ctrl.config.fault_plan import parse_fault
from rt_ctrl.control.firmware import Fault
from rt_ctrl.drivers.cia402 import State
from rt_ctrl.drivers.inprocess import InProcessDriver
from rt_ctrl.sim_plant.can_stack import build_can_stack
from rt_ctrl.sim_plant.rig import build_rig

CPR = 131072
MARGIN = 256  # safety.position_margin_counts, the default


def _encoder_run(faults: str, *over: str, prepare=None):
    cfg = load_config(
        None,
        ["driver.kind=sim_can", "driver.position_source=encoder", "loop.duration_s=3",
         "plant.q0_rad=0.5", f"inject.faults={faults}", *over],
    )  # fmt: skip
    stack = build_can_stack(cfg)
    if prepare is not None:
        prepare(stack)
    res = run_config(
        cfg, cia402_driver(cfg, stack.controller_bus, stack_encoder_client(cfg, stack))
    )
    q_fw = res.log.column("q_rad")[-1] if res.log.n else math.nan
    dq = (stack.rig.plant.q - q_fw) / (2 * math.pi) * CPR
    return res, stack, dq


@pytest.mark.parametrize(
    "fault",
    ["enc_stuck:start=300", "enc_drift:start=300,counts_per_tick=100",
     "enc_drift:start=300,counts_per_tick=-7", "enc_offset:start=300,counts=5000",
     "enc_offset:start=300,counts=-300"],
)  # fmt: skip
def test_a_wrong_encoder_reading_is_caught_by_the_drives_position(fault):
    res, stack, dq = _encoder_run(fault)
    assert res.fault == Fault.DRIVER and "position sensors disagree" in res.fault_reason, (
        res.fault, res.fault_reason,
    )  # fmt: skip
    assert stack.rig.applied_nm == 0.0 and stack.drive.state is not State.OPERATION_ENABLED
    # caught before the belief is further off than the margin and a tick's travel
    assert abs(dq) <= MARGIN + 810, dq


def test_a_multi_turn_reset_before_the_run_refuses_to_start():
    def reset(stack):
        stack.encoder.turn_offset = -1  # the encoder's turn count reset before the run

    res, stack, _ = _encoder_run("can_lose:start=1000000", "plant.q0_rad=-0.5", prepare=reset)
    assert not res.enabled and res.fault == Fault.DRIVER
    assert "disagree at bring-up" in res.fault_reason and "+131072" in res.fault_reason
    assert stack.rig.applied_nm == 0.0 and stack.drive.state is not State.OPERATION_ENABLED


def test_a_calibrated_offset_is_accepted_and_then_held(capsys):
    def shift(stack):
        stack.encoder.turn_offset = -1

    res, _, _ = _encoder_run(
        "can_lose:start=1000000", "plant.q0_rad=-0.5", "safety.position_offset_counts=131072",
        prepare=shift,
    )  # fmt: skip
    assert res.fault == Fault.NONE and res.enabled


def test_two_sources_agree_in_a_clean_run_and_one_source_says_it_is_alone():
    res, _, dq = _encoder_run("can_lose:start=1000000", "plant.noise_counts=0.5")
    assert res.fault == Fault.NONE and abs(dq) < 5
    assert res.summary["protections"]["position_check"].startswith("the serial encoder")
    alone = run_config(load_config(None, ["driver.kind=sim_can", "loop.duration_s=0.2"]))
    assert alone.summary["protections"]["position_check"].startswith("absent: one position")


def _frozen_rig_run(at: int, *over: str):
    cfg = load_config(None, ["loop.duration_s=6", "plant.q0_rad=0.45", *over])
    rig = build_rig(cfg)
    real, n, held = rig.encoder.raw, [0], [None]

    def raw(q):
        n[0] += 1
        if n[0] > at:
            held[0] = real(q) if held[0] is None else held[0]
            return held[0]
        return real(q)

    rig.encoder.raw = raw  # type: ignore[method-assign]
    res = run_config(cfg, InProcessDriver(rig))
    dq = (rig.plant.q - res.log.column("q_rad")[-1]) / (2 * math.pi) * CPR
    return res, rig, dq


def test_one_source_stuck_in_a_motion_is_a_sensor_fault():
    """The finding's case with one source: the reading freezes while the arm moves and the
    torque keeps pushing it on (the arm ran on to -12 rad, the firmware at 0.45 rad)."""
    res, rig, dq = _frozen_rig_run(300)
    assert res.fault == Fault.SENSOR and "stuck at" in res.fault_reason, res.fault_reason
    assert res.ticks <= 300 + 60 and rig.pending_nm == 0.0  # zero from the next instant
    assert abs(dq) < 2000  # 0.1 rad: caught within stuck_s (20 ms) of the push
    before = run_config(load_config(None, ["loop.duration_s=6", "plant.q0_rad=0.45",
                                           "safety.stuck_s=0"]))  # fmt: skip
    assert before.fault == Fault.NONE  # (the same run without a stuck sensor: nothing)


def test_a_reading_that_never_changes_where_noise_is_expected():
    res, _, _ = _frozen_rig_run(
        5000, "plant.noise_counts=0.5", "safety.still_max_s=0.05", "safety.stuck_s=0"
    )
    assert res.fault == Fault.SENSOR and "no change at all" in res.fault_reason
    clean = run_config(load_config(None, ["loop.duration_s=6", "plant.noise_counts=0.5",
                                          "safety.still_max_s=0.05"]))  # fmt: skip
    assert clean.fault == Fault.NONE  # noise moves the reading: never still for 50 ms


@pytest.mark.parametrize(
    "text",
    ["enc_stuck:start=300", "enc_offset:counts=5000,start=300", "enc_drift:counts_per_tick=100",
     "can_replay:age=20,cob=0x181,start=300", "obj_change:index=0x6007,value=0,start=5",
     "ctrl_dies:start=9"],
)  # fmt: skip
def test_the_new_fault_kinds_are_planned_like_the_others(text):
    spec = parse_fault(text)
    assert parse_fault(spec.text()) == spec
    persistent = spec.kind.value in ("enc_stuck", "enc_offset", "enc_drift", "ctrl_dies")
    assert (spec.duration == 0) == persistent  # a state from start on, to the end
