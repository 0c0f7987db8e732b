"""Replaying run records through the firmware: bit for bit, lockstep and wall clock."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rt_ctrl.app import make_recorder, run_config
from rt_ctrl.app.replay import replay, replay_against_plant, what_if_config
from rt_ctrl.cli import main
from rt_ctrl.config import load_config
from rt_ctrl.control.firmware import Firmware
from rt_ctrl.control.safety import SAMPLE_MISSING
from rt_ctrl.drivers.inprocess import InProcessDriver
from rt_ctrl.errors import DriverIOError, DriverTimeoutError
from rt_ctrl.record.reader import read_record
from rt_ctrl.record.recorder import FLAG_WRITE_FAILED
from rt_ctrl.runtime.loop import RealtimeClock, run
from rt_ctrl.runtime.summary import summarize
from rt_ctrl.sim_plant.rig import build_rig


@pytest.mark.parametrize("extra", [(), ("controller.L=40", "plant.noise_counts=1.0")])
def test_lockstep_record_replays_bit_for_bit(tmp_path, extra):
    cfg = load_config(None, ["loop.duration_s=3", *extra])
    path = tmp_path / "live.mcap"
    live = run_config(cfg, record=path, keep_ticks=True)
    rec = read_record(path)
    assert rec.complete and len(rec.ticks) == live.ticks == 3000
    assert np.array_equal(rec.ticks["u_nm"], live.log.ticks["u_nm"])  # the file is exact
    res = replay(rec)
    assert res.first_difference is None and res.identical == 3000
    assert rec.resolved_config() == cfg  # the record's own config is the run's


def test_what_if_changes_the_commands_on_the_same_samples(tmp_path):
    path = tmp_path / "live.mcap"
    run_config(load_config(None, ["loop.duration_s=1"]), record=path)
    rec = read_record(path)
    res = replay(rec, what_if_config(rec, ["controller.kp=0.5"]))
    assert res.first_difference == 0
    # at rest on the first tick u_c = -kp q: the what-if command scales with kp
    assert res.replayed_u_nm[0] == pytest.approx(res.recorded_u_nm[0] * 0.5 / 0.4)


class _FakeTime:
    """A monotonic clock for the realtime clock that jumps ahead at given ticks."""

    def __init__(self, period: float, stalls: dict[int, float]) -> None:
        self.now = 100.0
        self.period = period
        self.stalls = stalls
        self.calls = 0

    def monotonic(self) -> float:
        self.now += 2e-6  # reading the clock takes time: the realtime clock's spin ends
        return self.now

    def sleep(self, dt: float) -> None:
        self.now += dt
        self.calls += 1
        self.now += self.stalls.pop(self.calls, 0.0)


class _FlakyDriver(InProcessDriver):
    """The in-process rig with lost samples and a failed command at given reads/writes."""

    def __init__(self, rig, lose_reads: set[int], fail_writes: set[int], fake: _FakeTime):
        super().__init__(rig)
        self.reads = self.writes = 0
        self.lose_reads, self.fail_writes, self.fake = lose_reads, fail_writes, fake

    def _read(self, t_s, timeout_s):
        self.reads += 1
        self.fake.now += 2e-4  # the sample takes a little time to arrive
        if self.reads in self.lose_reads:
            raise DriverTimeoutError("no sample (test)")
        return super()._read(t_s, timeout_s)

    def _write(self, torque_nm):
        self.writes += 1
        if self.writes in self.fail_writes:
            raise DriverIOError("command lost (test)")
        return super()._write(torque_nm)


def test_wall_clock_record_with_skips_and_lost_samples_replays_bit_for_bit(tmp_path):
    cfg = load_config(
        None, ["loop.clock=realtime", "loop.duration_s=2", "controller.max_bad_samples=5"]
    )
    fake = _FakeTime(1e-3, stalls={300: 3.5e-3, 900: 1.2e-3, 1500: 7.3e-3})
    clock = RealtimeClock(1e3, monotonic=fake.monotonic, sleep=fake.sleep)
    drv = _FlakyDriver(build_rig(cfg), {400, 401, 402, 1200}, {700, 1700}, fake)
    path = tmp_path / "wall.mcap"
    recorder, _ = make_recorder(cfg, record=path)
    res = run(drv, Firmware.from_config(cfg), clock, 2.0, recorder=recorder)
    recorder.close(summarize(res, cfg.encoder.counts_per_rev))
    rec = read_record(path)
    t = rec.ticks
    assert res.missed_ticks > 0 and int(t["k"][-1] - t["k"][0] + 1 - len(t)) == res.missed_ticks
    assert np.count_nonzero(t["sample"] == SAMPLE_MISSING) == 4
    assert np.count_nonzero(t["flags"] & FLAG_WRITE_FAILED) == 2
    out = replay(rec)
    assert out.first_difference is None, out.first_difference
    # the bug this catches: a replay that infers a mean period instead of the logged times
    naive = np.arange(len(t)) * 1e-3
    assert not np.array_equal(naive, t["t_s"])


def test_replay_cli_check_what_if_and_plant(tmp_path, capsys):
    path = tmp_path / "r.mcap"
    run_config(load_config(None, ["loop.duration_s=1.5", "plant.noise_counts=0.5"]), record=path)
    assert main(["replay", str(path)]) == 0
    assert "1500 of 1500 commands identical" in capsys.readouterr().out
    csv = tmp_path / "w.csv"
    png = tmp_path / "w.png"
    assert main(["replay", str(path), "--set", "controller.L=60", "--csv", str(csv),
                 "--plot", str(png)]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert "did not react" in out and csv.read_text().count("\n") == 1501
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert main(["replay", str(path), "--plant", "--json"]) == 0
    j = json.loads(capsys.readouterr().out)
    assert j["ticks"] == 1500 and j["q_max_rad"] < 1e-3  # the rig here is the virtual plant


def test_a_record_changed_by_hand_fails_the_check(tmp_path, capsys):
    path = tmp_path / "r.mcap"
    run_config(load_config(None, ["loop.duration_s=0.5"]), record=path)
    rec = read_record(path)
    rec.ticks["u_nm"][123] = np.nextafter(rec.ticks["u_nm"][123], 10.0)  # one bit
    res = replay(rec)
    assert res.first_difference == 123 and res.identical == 499


def test_plant_comparison_of_a_record_against_itself(tmp_path):
    path = tmp_path / "r.mcap"
    run_config(load_config(None, ["loop.duration_s=1"]), record=path)
    cmp = replay_against_plant(read_record(path))
    # a record of the virtual plant: the same plant from its own start, to the bit
    assert cmp.q_max_rad == 0.0 and cmp.u_max_nm == 0.0 and "own plant start" in cmp.start


def test_the_plant_replayed_against_its_own_record_agrees_and_a_rest_that_differs_says_why(
    tmp_path,
):
    """Newcomer 8: `replay --plant` of a record of the virtual plant reported u RMS
    0.876 Nm: it started from the quantised reading, and at r = 1 the holding torque's
    sign follows the start."""
    from rt_ctrl.app import run_config
    from rt_ctrl.app.replay import replay_against_plant, what_if_config
    from rt_ctrl.config import load_config
    from rt_ctrl.record.reader import read_record

    path = tmp_path / "p.mcap"
    run_config(load_config(None, ["loop.duration_s=12"]), record=path)
    rec = read_record(path)
    same = replay_against_plant(rec)
    assert same.q_rms_rad == same.u_rms_nm == 0.0 and same.rest_note is None
    other = replay_against_plant(rec, what_if_config(rec, ["plant.q0_rad=0.50001"]))
    assert other.u_rms_nm > 0.5  # the misleading figure of the finding
    note = other.rest_note or ""
    assert note.startswith("the rest point is not unique") and "r = 1" in note
    assert "+0.5429 Nm" in note and "-0.5429 Nm" in note
