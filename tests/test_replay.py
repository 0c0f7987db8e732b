"""Replaying a logged run through the firmware reproduces its commands bit for bit."""

from __future__ import annotations

import pytest
from rt_ctrl.drivers.replay import ReplayDriver

from rt_ctrl.app import run_config
from rt_ctrl.config import load_config
from rt_ctrl.errors import DriverInitError
from rt_ctrl.firmware import Firmware
from rt_ctrl.loop import LockstepClock, run


@pytest.mark.parametrize("extra", [(), ("controller.L=40", "plant.noise_counts=1.0")])
def test_replay_reproduces_the_logged_commands(tmp_path, extra):
    cfg = load_config(None, ["loop.duration_s=3", *extra])
    live = run_config(cfg)
    path = tmp_path / "live.csv"
    live.log.to_csv(str(path))
    drv = ReplayDriver.from_csv(path)
    assert drv.period_s == pytest.approx(1e-3)
    replay = run(drv, Firmware.from_config(cfg), LockstepClock(cfg.loop.rate_hz), drv.duration_s)
    logged_u = list(live.log.column("u"))
    assert drv.commands[: len(logged_u)] == logged_u  # exactly equal, not approximately
    assert drv.commands[-1] == 0.0  # and the replay ended in a safe stop
    assert replay.ticks == live.ticks


def test_a_different_gain_gives_different_commands_on_the_same_log(tmp_path):
    cfg = load_config(None, ["loop.duration_s=1"])
    live = run_config(cfg)
    path = tmp_path / "live.csv"
    live.log.to_csv(str(path))
    drv = ReplayDriver.from_csv(path)
    fw = Firmware.from_config(load_config(None, ["controller.kp=0.5"]))
    run(drv, fw, LockstepClock(1e3), 1.0)
    u = live.log.column("u")
    assert drv.commands[0] == pytest.approx(u[0] * 0.5 / 0.4)  # u_c = -kp q at rest
    assert drv.commands[:1000] != list(u)


def test_bad_logs_are_init_errors(tmp_path):
    p = tmp_path / "x.csv"
    p.write_text("a,b\n1,2\n")
    with pytest.raises(DriverInitError, match="not a replay log"):
        ReplayDriver.from_csv(p)
    p.write_text("t,counts\n0.0,abc\n")
    with pytest.raises(DriverInitError, match="bad value"):
        ReplayDriver.from_csv(p)
    with pytest.raises(DriverInitError, match="cannot read"):
        ReplayDriver.from_csv(tmp_path / "missing.csv")
