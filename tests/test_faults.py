"""The fault-injection layer of the virtual rig (rt_ctrl.config.fault_plan, sim_plant.faults).

Each fault kind is checked for doing what it says on the in-process stack (a
sniffer endpoint on the hub sees what the bus carries), then the plan's
determinism: the same seed gives the same frames bit for bit, another seed
does not. Whether the controller *detects* a fault is not asserted here (that
is the firmware's and the driver's business; benchmarks/fault_campaign.py
reports it); these tests only fail if the injector does not inject.
"""

from __future__ import annotations

import json
import os
import re

import pytest

from rt_ctrl.app import cia402_driver, make_driver, run_config, stack_encoder_client
from rt_ctrl.config import load_config
from rt_ctrl.config.fault_plan import FaultKind, FaultPlanError, parse_fault, parse_plan
from rt_ctrl.drivers import canopen_codec as co
from rt_ctrl.drivers import sdo_codec
from rt_ctrl.drivers.base import DriverState
from rt_ctrl.drivers.canopen_codec import NmtState
from rt_ctrl.drivers.cia402 import State
from rt_ctrl.errors import (
    ConfigError,
    DriverError,
    DriverFaultError,
    DriverIOError,
    DriverTimeoutError,
)
from rt_ctrl.sim_plant.can_stack import build_can_stack
from rt_ctrl.sim_plant.faults import FaultyPort

TPDO, RPDO = 0x181, 0x201
PERIOD = 1e-3

# ---------------------------------------------------------------------- the plan


def test_spec_text_round_trips_and_names_defaults() -> None:
    s = parse_fault("enc_bit:dir=request,mask=0x60,start=300")
    assert s.kind is FaultKind.ENC_BIT and s.start == 300 and s.duration == 1
    assert s.param("mask") == 0x60 and s.param("bits") == 1
    assert parse_fault(s.text()) == s
    t = parse_fault("can_lose:cob=0x181,rate=0.25,duration=0,count=3,start_s=0.5")
    assert parse_fault(t.text()) == t and t.start_s == 0.5 and t.rate == 0.25


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("bogus", "unknown fault kind 'bogus'"),
        ("can_lose:cobb=1", "unknown key 'cobb'"),
        ("can_lose:cob=0x800", "cob: expected -1..2047"),
        ("can_lose:rate=1.5", "rate: expected 0..1"),
        ("can_lose:start=0", "start: expected >= 1"),
        ("can_lose:start=1,start_s=0.1", "start or start_s"),
        ("can_lose:start", "expected key=value"),
        ("can_lose:start=1,start=2", "given twice"),
        ("enc_bit:dir=sideways", "dir: expected one of request, reply, both"),
        ("sdo_write:index=0x6072", "value is required"),
        ("sdo_write:index=0x6060,value=300,size=1", "expected -128..255"),
        ("sdo_write:index=0x6060,value=1,size=3", "1, 2 or 4"),
        ("rig_dies:how=maybe", "how: expected one of hang, exit, kill"),
        ("extra_sync:n=x", "n: expected an integer"),
    ],
)
def test_bad_specs_are_refused_naming_the_key(text: str, match: str) -> None:
    with pytest.raises(FaultPlanError, match=match):
        parse_fault(text)


def test_the_config_section_is_validated_on_load() -> None:
    cfg = load_config(
        None, ["inject.faults=can_lose:cob=0x181;extra_sync:n=2,start=5", "inject.seed=7"]
    )
    plan = parse_plan(["can_lose:cob=0x181", "extra_sync:n=2,start=5"], 7)
    from rt_ctrl.sim_plant.faults import plan_of

    assert plan_of(cfg) == plan
    with pytest.raises(ConfigError, match=r"inject\.faults: expected KIND.*unknown key 'x'"):
        load_config(None, ["inject.faults=can_lose:x=1"])
    # faults with the plain in-process driver, which has no protocol: refused, not ignored
    with pytest.raises(ConfigError, match=r"driver\.kind: expected sim_can or cia402"):
        make_driver(load_config(None, ["inject.faults=can_lose"]))


# ---------------------------------------------------------------------- harness


class Enabled:
    """The in-process stack with a plan, the driver enabled (injector tick 0), a sniffer."""

    def __init__(self, faults: list[str], *overrides: str, seed: int = 0) -> None:
        self.cfg = load_config(None, ["driver.kind=sim_can", *overrides])
        self.stack = build_can_stack(self.cfg, parse_plan(faults, seed))
        self.inj = self.stack.injector
        self.sniff = self.stack.hub.bus("sniffer")
        self.drv = cia402_driver(
            self.cfg, self.stack.controller_bus, stack_encoder_client(self.cfg, self.stack)
        )
        self.drv.open()
        self.k = 0
        self.drv.read(0.0, 5e-4)  # enable_step decides from this tick's sample
        while not self.drv.enable_step(self.k * PERIOD):
            self.k += 1
            self.drv.read(self.k * PERIOD, 5e-4)
        self.drv.state = DriverState.ACTIVE
        assert self.inj.tick == 0
        self.frames()

    def frames(self) -> list[tuple[int, bytes]]:
        out = []
        while (m := self.sniff.recv(0.0)) is not None:
            out.append((m.arbitration_id, bytes(m.data)))
        return out

    def tick(self) -> tuple[object, list[tuple[int, bytes]]]:
        """One tick: read (SYNC out, sample in), write 0 Nm; returns (counts or error, frames)."""
        self.k += 1
        try:
            got: object = self.drv.read(self.k * PERIOD, 5e-4).counts
        except DriverError as exc:
            got = exc
            # the driver's supervision faulting is not what these tests look at: keep it
            # cycling so the injector's frames stay observable tick by tick
            self.drv.state = DriverState.ACTIVE
            drive = getattr(self.drv, "actuator", self.drv)  # the drive beside an encoder
            drive.state = DriverState.ACTIVE
            drive.supervision.alarm = None  # (tests/test_drive_supervision.py tests the latch)
        if self.drv.state is DriverState.ACTIVE:
            self.drv.write(0.0)
        return got, self.frames()


def _of(frames: list[tuple[int, bytes]], arb: int) -> list[bytes]:
    return [d for a, d in frames if a == arb]


# ---------------------------------------------------------------------- CAN frames


def test_lost_frames_are_lost_only_in_their_window() -> None:
    e = Enabled(["can_lose:cob=0x181,start=2,duration=2"])
    assert len(_of(e.tick()[1], TPDO)) == 1  # tick 1
    for _ in range(2):  # ticks 2, 3
        got, frames = e.tick()
        assert isinstance(got, DriverTimeoutError) and not _of(frames, TPDO)
    got, frames = e.tick()
    assert isinstance(got, int) and len(_of(frames, TPDO)) == 1
    assert e.inj.armed[0].hits == 2


def test_delayed_frame_arrives_n_periods_later_before_the_fresh_one() -> None:
    e = Enabled(["can_delay:cob=0x181,start=2,periods=3"])
    e.tick()
    e.tick()  # tick 2: its TPDO is held back
    position_at_2 = e.stack.drive.position
    assert [len(_of(e.tick()[1], TPDO)) for _ in range(2)] == [1, 1]  # ticks 3, 4
    tpdos = _of(e.tick()[1], TPDO)  # tick 5: the held one first, then this tick's
    assert len(tpdos) == 2
    assert co.decode_tpdo_tagged(tpdos[0])[1] == position_at_2


def test_duplicated_and_garbled_frames() -> None:
    e = Enabled(["can_dup:cob=0x181,start=1,copies=2", "can_garble:cob=0x181,start=2,bits=1"])
    first = _of(e.tick()[1], TPDO)
    assert len(first) == 3 and first[0] == first[1] == first[2]
    e.drv._drain()  # the extra copies are not under test here
    e.frames()
    e.tick()
    sent = e.inj.log[-1][2]  # "garbled 0x181 from_drive: <true> -> <sent>"
    true_hex, sent_hex = sent.split(": ")[1].split(" -> ")
    flipped = int(true_hex, 16) ^ int(sent_hex, 16)
    assert bin(flipped).count("1") == 1  # exactly one payload bit


def test_garbled_dlc_reaches_the_controller_as_a_short_frame() -> None:
    e = Enabled(["can_garble:cob=0x181,start=1,bits=0,dlc=4"])
    got, frames = e.tick()
    assert [len(d) for d in _of(frames, TPDO)] == [4]
    assert isinstance(got, DriverIOError)


def test_direction_filter() -> None:
    e = Enabled(["can_lose:dir=to_drive,start=1,duration=0"])  # the drive hears nothing more
    syncs = e.stack.drive.syncs
    for _ in range(3):
        got, frames = e.tick()
        assert isinstance(got, DriverTimeoutError)
        assert _of(frames, co.COB_SYNC)  # the bus still carries the controller's SYNC
    assert e.stack.drive.syncs == syncs


# ---------------------------------------------------------------------- per tick


def test_extra_sync_producer_burst_and_the_arm_keeps_the_controllers_time() -> None:
    e = Enabled(["extra_sync:start=2,n=5"])
    e.tick()
    syncs = e.stack.drive.syncs
    _, frames = e.tick()
    assert len(_of(frames, co.COB_SYNC)) == 1 + 5
    assert len(_of(frames, TPDO)) == 1 + 5  # the drive answers every SYNC it sees
    assert e.stack.drive.syncs == syncs + 6
    assert e.stack.rig.t == pytest.approx(e.inj.sync_time())  # extra SYNCs do not move time


def test_extra_sync_at_the_loop_rate() -> None:
    e = Enabled(["extra_sync:start=1,duration=0"])
    for _ in range(4):
        assert len(_of(e.tick()[1], co.COB_SYNC)) == 2


DOWNLOAD = sdo_codec.SdoKind.INITIATE_DOWNLOAD


@pytest.mark.parametrize(
    ("spec", "check"),
    [
        ("index=0x6072,value=0,size=2", lambda d: d.max_torque_pm == 0),
        ("index=0x6076,value=0xFFFFFFFF", lambda d: d.rated_mnm == 0xFFFFFFFF),
        ("index=0x6060,value=0,size=1", lambda d: d.mode == 0),
        ("index=0x6007,value=0,size=2", lambda d: int(d.lost_action) == 0),
        ("index=0x1400,sub=5,value=0,size=2", lambda d: d.rpdo_deadline_s == 0.0),
    ],
)
def test_a_second_tool_writes_drive_objects_mid_run(spec: str, check) -> None:
    e = Enabled([f"sdo_write:start=2,{spec}"])
    e.tick()
    assert not check(e.stack.drive)
    _, frames = e.tick()
    assert check(e.stack.drive)
    # the request is on the bus for all to see (beside the controller's own read-backs)
    writes = [d for d in _of(frames, 0x601) if sdo_codec.decode_sdo_request(d).kind is DOWNLOAD]
    assert len(writes) == 1
    answers = [sdo_codec.decode_sdo_response(d).kind for d in _of(frames, 0x581)]
    assert answers.count(DOWNLOAD) == 1  # accepted


@pytest.mark.parametrize("how", ["power", "reset_node", "reset_comm"])
def test_drive_restart(how: str) -> None:
    e = Enabled([f"drive_restart:start=2,how={how}"])
    e.tick()
    _, frames = e.tick()
    nmt = _of(frames, co.COB_NMT)
    if how == "power":
        assert not nmt  # the drive restarts by itself: only its boot-up shows
    else:
        cmd = co.NmtCommand.RESET_NODE if how == "reset_node" else co.NmtCommand.RESET_COMMUNICATION
        assert nmt == [bytes((cmd, 1))]
    assert _of(frames, 0x701)[-1] == bytes((NmtState.BOOTUP,))
    assert e.stack.drive.nmt is NmtState.PRE_OPERATIONAL
    assert e.stack.drive.state is not State.OPERATION_ENABLED
    assert e.stack.rig.applied_nm == 0.0


def test_rig_dies_and_answers_nothing_more() -> None:
    e = Enabled(["rig_dies:start=2"], "driver.position_source=encoder")
    e.tick()
    heard = e.stack.encoder.requests
    for _ in range(3):
        got, frames = e.tick()
        assert isinstance(got, DriverTimeoutError)
        # the controller's only: SYNC, RPDO, heartbeat, its first unanswered read-back
        assert {a for a, _ in frames} <= {co.COB_SYNC, RPDO, 0x77F, 0x601}
    assert e.inj.dead and e.stack.encoder.requests == heard  # the encoder heard no more


# ---------------------------------------------------------------------- encoder line


def test_request_bit_error_resets_the_multi_turn_count() -> None:
    """0x02 -> 0x62 (two bits) is the multi-turn reset request."""
    e = Enabled(
        ["enc_bit:dir=request,mask=0x60,start=2"],
        "driver.position_source=encoder",
        "plant.q0_rad=-0.5",  # turn -1: the reset moves the reading by a whole turn
    )
    assert isinstance(e.stack.encoder.port, FaultyPort)
    assert isinstance(e.tick()[0], int)
    assert e.stack.encoder.turn_offset == 0
    got, _ = e.tick()
    # the reply echoes 0x62, not 0x02: the client names the unrequested multi-turn reset
    assert isinstance(got, DriverFaultError) and "multi-turn reset" in str(got)
    assert e.stack.encoder.turn_offset == -1
    after, _ = e.tick()  # a turn off the drive's own 0x6064: the second opinion disagrees
    assert isinstance(after, DriverFaultError) and "position sensors disagree" in str(after)
    assert re.search(r"\+13107\d counts after the offset", str(after)), after


@pytest.mark.parametrize(
    ("spec", "error"),
    [
        ("enc_bit:dir=reply,bits=1", DriverIOError),  # CRC or echo
        ("enc_drop:dir=reply,n=1", DriverTimeoutError),  # a short reply
        ("enc_drop:dir=request", DriverTimeoutError),  # the encoder never hears it
    ],
)
def test_line_faults_each_way(spec: str, error: type) -> None:
    e = Enabled([f"{spec},start=2"], "driver.position_source=encoder")
    assert isinstance(e.tick()[0], int)
    assert isinstance(e.tick()[0], error)
    assert isinstance(e.tick()[0], int)


# ---------------------------------------------------------------------- windows, rates, seeds


def test_rate_count_and_start_s() -> None:
    e = Enabled(["can_lose:cob=0x181,duration=0,rate=0.5", "can_dup:cob=0x201,count=3,duration=0"])
    for _ in range(200):
        e.tick()
    lost, dup = e.inj.armed[0].hits, e.inj.armed[1].hits
    assert 60 < lost < 140 and dup == 3
    e = Enabled(["extra_sync:start_s=0.004"])
    assert [len(_of(e.tick()[1], co.COB_SYNC)) for _ in range(5)] == [1, 1, 1, 2, 1]


PLAN = [
    "can_lose:cob=0x181,duration=0,rate=0.01",
    "can_garble:cob=0x181,duration=0,rate=0.002,bits=1",
    "enc_bit:dir=reply,duration=0,rate=0.01,bits=2",
    "can_dup:cob=0x201,duration=0,rate=0.01",
]


def _trace(seed: int) -> tuple[list[tuple[int, bytes]], list, list[float]]:
    cfg = load_config(
        None, ["driver.kind=sim_can", "driver.position_source=encoder", "loop.duration_s=1"]
    )
    stack = build_can_stack(cfg, parse_plan(PLAN, seed))
    sniff = stack.hub.bus("sniffer")
    res = run_config(
        cfg, cia402_driver(cfg, stack.controller_bus, stack_encoder_client(cfg, stack))
    )
    frames = []
    while (m := sniff.recv(0.0)) is not None:
        frames.append((m.arbitration_id, bytes(m.data)))
    return frames, stack.injector.log, list(res.log.column("u_nm"))


def test_same_seed_same_faults_bit_for_bit() -> None:
    a, b, c = _trace(3), _trace(3), _trace(4)
    assert len(a[1]) > 10  # faults were injected
    assert a[0] == b[0] and a[1] == b[1] and a[2] == b[2]
    assert a[1] != c[1] and a[0] != c[0]


def test_a_plan_that_never_fires_changes_nothing() -> None:
    """The hooks are transparent: the torque commands bit for bit as without a plan."""
    over = ["driver.kind=sim_can", "loop.duration_s=1", "plant.noise_counts=2"]
    plain = run_config(load_config(None, over))
    cfg = load_config(None, [*over, "inject.faults=can_lose:start=100000"])
    stack = build_can_stack(cfg)
    res = run_config(cfg, cia402_driver(cfg, stack.controller_bus))
    assert stack.injector is not None and stack.injector.tick == 1000
    assert list(res.log.column("u_nm")) == list(plain.log.column("u_nm"))


# ---------------------------------------------------------------------- sim-plant serve


def _read_until(fd: int, want: bytes, limit_s: float = 10.0) -> bytes:
    """What the pty carries until ``want`` is in it (a pty hands bytes over asynchronously)."""
    import select

    out = b""
    while want not in out:
        ready, _, _ = select.select([fd], [], [], limit_s)
        if not ready:
            break
        out += os.read(fd, 4096)
    return out


@pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs pseudo-terminals")
def test_serve_puts_the_plan_on_its_frame_and_encoder_paths(tmp_path) -> None:
    from rt_ctrl.sim_plant.serve import RigServer

    plan = parse_plan(["extra_sync:start=1,n=3", "rig_dies:start=2"])
    server = RigServer(load_config(), "sync", str(tmp_path / "status.jsonl"), echo=False, plan=plan)
    client = os.open(server.can.path, os.O_RDWR | os.O_NONBLOCK)
    try:
        assert isinstance(server.encoder.port, FaultyPort)
        server._on_can_bytes(b"O\r")
        server.faults.tick = 0  # as if the drive had just been enabled
        server._on_can_bytes(b"t0800\r")  # the controller's SYNC of tick 1
        assert server.drive.syncs == 1 + 3
        out = _read_until(client, b"t0800\r" * 3)
        assert out.count(b"t0800\r") == 3  # the second producer's SYNCs, on the line
        server._on_can_bytes(b"t0800\r")  # tick 2: the rig dies
        assert server.faults.dead and server.drive.syncs == 4
        server.stop()
        server.serve(0.01)
    finally:
        os.close(client)
        server.close()
    events = [json.loads(x) for x in (tmp_path / "status.jsonl").read_text().splitlines()]
    kinds = [e["event"] for e in events]
    assert kinds.count("inject") == 2 and "inject_report" in kinds and kinds[-1] == "exit"
    report = next(e for e in events if e["event"] == "inject_report")
    assert report["hits"] == [1, 1] and report["dead"]


def test_serve_cli_takes_inject_options_and_refuses_bad_ones(capsys) -> None:
    import argparse

    from rt_ctrl.cli.sim_plant_cli import main, plan_from_args

    cfg = load_config(None, ["inject.faults=can_lose:cob=0x181", "inject.seed=5"])
    args = argparse.Namespace(inject=["extra_sync:n=2"], inject_seed=None)
    plan = plan_from_args(cfg, args)
    assert [s.kind for s in plan.faults] == [FaultKind.CAN_LOSE, FaultKind.EXTRA_SYNC]
    assert plan.seed == 5
    assert plan_from_args(cfg, argparse.Namespace(inject=[], inject_seed=9)).seed == 9
    assert main(["serve", "--inject", "can_lose:cob=0x1000"]) == 2
    err = capsys.readouterr().err
    assert "--inject can_lose:cob=0x1000" in err and "cob: expected -1..2047" in err


@pytest.mark.parametrize("how", ["exit", "kill"])
def test_rig_dies_exit_or_kill_reports_then_calls_on_die(how: str) -> None:
    """sim-plant serve passes on_die: exit ends its loop, kill sends itself SIGKILL."""
    e = Enabled([f"rig_dies:start=2,how={how}"])
    died, events = [], []
    e.inj.on_die, e.inj.on_event = died.append, events.append
    e.tick()
    assert not died
    e.tick()
    assert died == [how] and e.inj.dead
    assert [ev["event"] for ev in events] == ["inject", "inject_report"]
    assert events[1]["dead"] and events[1]["q_rad"] == e.stack.rig.plant.q


@pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs pseudo-terminals")
def test_serve_exit_on_rig_death_stops_the_serving_loop() -> None:
    from rt_ctrl.sim_plant.serve import RigServer

    server = RigServer(load_config(), "sync", echo=False, plan=parse_plan(["rig_dies:how=exit"]))
    try:
        assert server.faults.on_die == server._die
        server._die("exit")
        assert server._stop
    finally:
        server.close()
