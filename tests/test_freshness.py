"""Freshness a replay cannot fool (in process: the CiA 402 driver and the virtual drive on
the CAN hub, lockstep).

Before: a TPDO1 replayed right after the fresh one replaced it ("the newer is used",
20-50 ms stale, exit 0), and a TPDO1 one period late on every tick was taken as fresh.
Now only the first TPDO1 after each SYNC is ever used and a second one is a fault; with
the drive's cycle counter mapped (the default, safety.cycle_counter_object) every TPDO
carries the counter of the SYNC it answers, so data of another SYNC is never a sample.
"""

from __future__ import annotations

import math

import pytest

from rt_ctrl.app import run_config
from rt_ctrl.config import load_config
from rt_ctrl.control.firmware import Fault
from rt_ctrl.sim_plant.can_stack import build_can_stack

CPR = 131072


def _run(faults: str, *over: str, duration: float = 1.0):
    from rt_ctrl.app import cia402_driver

    cfg = load_config(
        None,
        ["driver.kind=sim_can", f"loop.duration_s={duration}", f"inject.faults={faults}", *over],
    )
    stack = build_can_stack(cfg)
    res = run_config(cfg, cia402_driver(cfg, stack.controller_bus))
    dq = (stack.rig.plant.q - res.log.column("q_rad")[-1]) / (2 * math.pi) * CPR
    return res, stack, dq


@pytest.mark.parametrize("counter", ["0x2010", "0"])
@pytest.mark.parametrize("age", [20, 35, 50])
def test_a_replayed_tpdo1_right_after_the_fresh_one_is_a_fault(counter, age):
    res, stack, dq = _run(
        f"can_replay:cob=0x181,start=300,age={age}", f"safety.cycle_counter_object={counter}"
    )
    assert res.fault == Fault.DRIVER and "TPDO1" in res.fault_reason, res.fault_reason
    assert "replayed" in res.fault_reason
    assert res.ticks == 300  # caught at the tick of the replay: its read raised
    assert stack.rig.applied_nm == 0.0 and abs(dq) <= 16 + 810  # one tick's travel at most
    assert all(res.log.ticks["sample"] == 0)  # every sample its own SYNC's, none replayed


def test_a_tpdo1_one_period_late_on_every_tick_is_never_a_sample():
    res, stack, _ = _run("can_delay:cob=0x181,start=300,periods=1,duration=0")
    assert res.fault == Fault.BAD_SAMPLES, res.fault_reason
    cfg_bad = load_config().controller.max_bad_samples
    assert res.ticks <= 300 + cfg_bad + 1
    # every sample the firmware used came from its own SYNC: the late ones were missing
    samples = res.log.ticks["sample"].tolist()
    assert samples[:300] == [0] * 300 and samples[300:] == [1] * (len(samples) - 300)
    assert stack.rig.applied_nm == 0.0


def test_without_a_cycle_counter_one_period_late_data_goes_unseen_and_the_summary_says_so():
    """What a drive without a mappable counter cannot give: said, never pretended."""
    res, _, _ = _run(
        "can_delay:cob=0x181,start=300,periods=1,duration=0", "safety.cycle_counter_object=0"
    )
    assert res.fault == Fault.NONE  # the late data is taken: the limit of such a drive
    prot = res.summary["protections"]
    assert "absent" in prot["cycle_counter"]


def test_the_sync_and_both_tpdos_carry_the_counter():
    from rt_ctrl.app import cia402_driver
    from rt_ctrl.drivers import canopen_codec as co

    cfg = load_config(None, ["driver.kind=sim_can"])
    stack = build_can_stack(cfg)
    sniff = stack.hub.bus("sniff")
    drv = cia402_driver(cfg, stack.controller_bus)
    drv.open()
    k = 0
    while not (drv.read(k * 1e-3, 5e-4) and drv.enable_step(k * 1e-3)):
        k += 1
    while sniff.recv(0.0) is not None:  # the bring-up's frames
        pass
    seen = []
    for i in range(1, 250):  # past the counter's wrap at 240
        drv.read((k + i) * 1e-3, 5e-4)
        drv.write(0.0)
        frames = [(m.arbitration_id, bytes(m.data)) for m in iter(lambda: sniff.recv(0.0), None)]
        sync = [d for a, d in frames if a == 0x080]
        t1 = [co.decode_tpdo_tagged(d) for a, d in frames if a == 0x181]
        t2 = [co.decode_tpdo2_tagged(d) for a, d in frames if a == 0x281]
        assert len(sync) == len(t1) == len(t2) == 1, frames
        assert sync[0][0] == t1[0][2] == t2[0][3]
        seen.append(sync[0][0])
    assert seen == [(seen[0] + i - 1) % 240 + 1 for i in range(len(seen))]  # 1..240, 1, ...
    assert 240 in seen and seen[seen.index(240) + 1] == 1
    drv.close()
