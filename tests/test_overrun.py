"""The overrun policy: skipped periods are counted, and past the limits latch OVERRUN."""

from __future__ import annotations

from rt_ctrl.app import make_recorder
from rt_ctrl.config import load_config
from rt_ctrl.control.firmware import Firmware
from rt_ctrl.control.safety import Fault
from rt_ctrl.drivers.inprocess import InProcessDriver
from rt_ctrl.runtime.loop import OverrunPolicy, RealtimeClock, run
from rt_ctrl.runtime.summary import EXIT_LOST, exit_status, summarize
from rt_ctrl.sim_plant.rig import build_rig


class StallingTime:
    """Monotonic time that moves with sleeps and reads, and stalls at given sleeps."""

    def __init__(self, stalls: dict[int, float]) -> None:
        self.now, self.sleeps, self.stalls = 50.0, 0, stalls

    def monotonic(self) -> float:
        self.now += 2e-6
        return self.now

    def sleep(self, dt: float) -> None:
        self.sleeps += 1
        self.now += dt + self.stalls.pop(self.sleeps, 0.0)


def _run(stalls: dict[int, float], policy: OverrunPolicy, duration_s: float = 2.0):
    cfg = load_config(None, ["loop.clock=realtime", f"loop.duration_s={duration_s}"])
    ft = StallingTime(stalls)
    clock = RealtimeClock(1e3, monotonic=ft.monotonic, sleep=ft.sleep)
    recorder, _ = make_recorder(cfg)
    res = run(InProcessDriver(build_rig(cfg)), Firmware.from_config(cfg), clock, duration_s,
              recorder=recorder, overrun=policy)  # fmt: skip
    return res, summarize(res, cfg.encoder.counts_per_rev)


def _skips(res) -> list[int]:
    return [int(e["text"].split()[0]) for e in res.recorder.sink.events if e["kind"] == "skipped"]


def test_skip_counts_the_periods_and_the_run_says_it_lost_ticks():
    res, s = _run({500: 4.5e-3, 1200: 2.2e-3}, OverrunPolicy("skip"))
    skips = _skips(res)
    assert res.fault == Fault.NONE and len(skips) == 2 and sum(skips) == res.missed_ticks > 0
    assert s["skipped_periods"] == res.missed_ticks and s["lost"]
    assert exit_status(s) == EXIT_LOST
    k = res.log.ticks["k"]
    assert k[-1] - k[0] + 1 - len(k) == res.missed_ticks  # the record's tick indices skip too


def test_fault_policy_latches_overrun_past_the_periods_in_a_row():
    res, s = _run({500: 13.5e-3}, OverrunPolicy("fault", max_in_a_row=10, max_per_s=50))
    assert _skips(res)[0] > 10
    assert res.fault == Fault.OVERRUN and "period(s) skipped at once" in res.fault_reason
    assert res.log.ticks["u_nm"][-1] == 0.0 and exit_status(s) == 1


def test_fault_policy_tolerates_what_the_limits_allow():
    res, _ = _run({500: 9.5e-3, 900: 5.5e-3}, OverrunPolicy("fault", max_in_a_row=10))
    assert res.fault == Fault.NONE and max(_skips(res)) <= 10 and res.missed_ticks > 10


def test_fault_policy_latches_overrun_past_the_periods_per_second():
    stalls = {300 + 40 * i: 4.5e-3 for i in range(12)}  # 12 stalls within one second
    res, _ = _run(stalls, OverrunPolicy("fault", max_in_a_row=10, max_per_s=30))
    assert max(_skips(res)) <= 10  # none of them alone is too long
    assert res.fault == Fault.OVERRUN and "in this second" in res.fault_reason
    assert res.missed_ticks > 30
