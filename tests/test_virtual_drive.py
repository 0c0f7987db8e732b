"""The virtual drive's CANopen services: EDS object dictionary, SDO server, NMT,
heartbeat, PDO mapping rules and rejection of malformed frames."""

from __future__ import annotations

import pytest
from conftest import DriveOnHub

from rt_ctrl.config import load_config
from rt_ctrl.drivers import canopen_codec as co
from rt_ctrl.drivers import sdo_codec
from rt_ctrl.drivers.canopen_codec import NmtCommand, NmtState
from rt_ctrl.drivers.sdo_client import SdoAbortedError, SdoClient
from rt_ctrl.drivers.sdo_codec import DT_INTEGER8 as I8
from rt_ctrl.drivers.sdo_codec import DT_INTEGER16 as I16
from rt_ctrl.drivers.sdo_codec import DT_UNSIGNED8 as U8
from rt_ctrl.drivers.sdo_codec import DT_UNSIGNED16 as U16
from rt_ctrl.drivers.sdo_codec import DT_UNSIGNED32 as U32
from rt_ctrl.drivers.sdo_codec import SdoAbort
from rt_ctrl.errors import DriverError
from rt_ctrl.sim_plant.object_dictionary import ObjectDictionary
from rt_ctrl.sim_plant.rig import build_rig
from rt_ctrl.sim_plant.sdo_server import SdoServer
from rt_ctrl.sim_plant.virtual_drive import DEFAULT_EDS, VirtualDrive


class Rig(DriveOnHub):
    def __init__(self) -> None:
        super().__init__()
        self.sdo = SdoClient(self.bus, 1, timeout_s=0.01)


@pytest.fixture
def r() -> Rig:
    return Rig()


def test_eds_loads_with_node_id_arithmetic() -> None:
    od = ObjectDictionary.from_eds(DEFAULT_EDS, node_id=5)
    assert od[(0x1800, 1)] == 0x185 and od[(0x1400, 1)] == 0x205 and od[(0x1014, 0)] == 0x85
    assert od[(0x1A00, 0)] == 3 and od[(0x1A00, 2)] == 0x60640020
    assert od.entries[(0x6041, 0)].access == "ro" and od.entries[(0x6064, 0)].signed
    assert od[(0x1008, 0)] == "rt-ctrl virtual CiA 402 torque drive"


def test_eds_agrees_with_the_canopen_package() -> None:
    canopen = pytest.importorskip("canopen")
    theirs = canopen.import_od(str(DEFAULT_EDS), 1)
    ours = ObjectDictionary.from_eds(DEFAULT_EDS, 1)
    for (index, sub), entry in ours.entries.items():
        obj = theirs[index]
        var = obj if sub == 0 and not hasattr(obj, "subindices") else obj[sub]
        assert var.data_type == entry.data_type, (hex(index), sub)
        if isinstance(entry.default, int):
            assert var.default == entry.default, (hex(index), sub)


def test_sdo_expedited_and_segmented_upload(r: Rig) -> None:
    assert r.sdo.read(0x1000, 0, U32) == 0x00020192
    assert r.sdo.read(0x1008, 0, 0x0009) == "rt-ctrl virtual CiA 402 torque drive"  # segmented
    r.sdo.write(0x6060, 0, I8, 10)
    assert r.sdo.read(0x6061, 0, I8) == 10
    r.sdo.write(0x6072, 0, U16, 1500)
    assert r.drive.max_torque_pm == 1500


@pytest.mark.parametrize(
    ("index", "sub", "dt", "value", "code"),
    [
        (0x6041, 0, U16, 1, SdoAbort.READ_ONLY),
        (0x2000, 0, U16, 1, SdoAbort.NO_OBJECT),
        (0x1018, 9, U32, 1, SdoAbort.NO_SUBINDEX),
        (0x6040, 0, U32, 1, SdoAbort.LENGTH_TOO_HIGH),
        (0x6060, 0, I8, 5, SdoAbort.VALUE_RANGE),
        (0x6007, 0, I16, 9, SdoAbort.VALUE_RANGE),
        (0x1A00, 1, U32, 0x60410010, SdoAbort.DEVICE_STATE),  # PDO still valid
    ],
)
def test_sdo_aborts(r: Rig, index: int, sub: int, dt: int, value: int, code: int) -> None:
    with pytest.raises(SdoAbortedError) as info:
        r.sdo.write(index, sub, dt, value)
    assert info.value.code == code


def test_sdo_block_transfer_and_garbage_are_refused(r: Rig) -> None:
    r.tx(0x601, bytes.fromhex("c040600000000000"))  # block upload initiate
    resp = sdo_codec.decode_sdo_response(bytes(r.frames()[-1].data))
    assert resp.kind is sdo_codec.SdoKind.ABORT and resp.abort_code == SdoAbort.INVALID_COMMAND
    r.tx(0x601, b"\x40\x00")  # wrong DLC: ignored and not answered
    assert r.frames() == []


def test_sdo_server_segmented_download_and_toggle_error() -> None:
    store: dict[tuple[int, int], bytes] = {}

    def write(index: int, sub: int, data: bytes) -> None:
        store[(index, sub)] = data

    def read(index: int, sub: int) -> bytes:
        if (index, sub) not in store:
            raise DriverError("no object", code=SdoAbort.NO_OBJECT)
        return store[(index, sub)]

    srv = SdoServer(read, write)
    payload = b"0123456789abcdefXYZ"
    assert sdo_codec.decode_sdo_response(
        srv.handle(sdo_codec.sdo_initiate_download(0x2001, 0, payload))
    ).kind
    toggle = 0
    for pos in range(0, len(payload), 7):
        chunk = payload[pos : pos + 7]
        resp = srv.handle(sdo_codec.sdo_download_segment(toggle, chunk, pos + 7 >= len(payload)))
        assert sdo_codec.decode_sdo_response(resp).toggle == toggle
        toggle ^= 1
    assert store[(0x2001, 0)] == payload
    # upload it back in segments, then break the toggle
    first = sdo_codec.decode_sdo_response(srv.handle(sdo_codec.sdo_initiate_upload(0x2001, 0)))
    assert first.size == len(payload)
    seg = sdo_codec.decode_sdo_response(srv.handle(sdo_codec.sdo_upload_segment_request(0)))
    assert seg.data == payload[:7]
    bad = sdo_codec.decode_sdo_response(srv.handle(sdo_codec.sdo_upload_segment_request(0)))
    assert bad.kind is sdo_codec.SdoKind.ABORT and bad.abort_code == SdoAbort.TOGGLE_BIT
    # a segment without a transfer in progress
    stray = sdo_codec.decode_sdo_response(srv.handle(sdo_codec.sdo_download_segment(0, b"x", True)))
    assert stray.abort_code == SdoAbort.INVALID_COMMAND


def test_nmt_states_gate_pdos(r: Rig) -> None:
    r.tx(*co.SYNC_FRAME)
    assert not [m for m in r.frames() if m.arbitration_id == 0x181]  # pre-operational
    r.tx(*co.make_nmt(NmtCommand.START, 1))
    r.tx(*co.SYNC_FRAME)
    assert [m for m in r.frames() if m.arbitration_id == 0x181]
    r.tx(*co.make_nmt(NmtCommand.STOP, 0))  # broadcast
    r.tx(*co.SYNC_FRAME)
    r.tx(0x601, sdo_codec.sdo_initiate_upload(0x1000, 0))
    assert r.frames() == []  # stopped: no PDO, no SDO
    r.tx(*co.make_nmt(NmtCommand.START, 2))  # another node
    assert r.drive.nmt is NmtState.STOPPED


def test_reset_node_restores_defaults_and_boots(r: Rig) -> None:
    r.sdo.write(0x1017, 0, U16, 10)
    r.tx(*co.make_nmt(NmtCommand.RESET_NODE, 1))
    boot = [m for m in r.frames() if m.arbitration_id == 0x701]
    assert boot and co.decode_heartbeat(bytes(boot[0].data)) is NmtState.BOOTUP
    assert r.drive.hb_producer_s == 0.0 and r.drive.nmt is NmtState.PRE_OPERATIONAL


def test_heartbeat_producer_on_sync_time(r: Rig) -> None:
    r.sdo.write(0x1017, 0, U16, 10)  # 10 ms
    r.frames()
    for _ in range(31):  # SYNC at 0, 1, ..., 30 ms
        r.tx(*co.SYNC_FRAME)
    hbs = [m for m in r.frames() if m.arbitration_id == 0x701]
    assert len(hbs) == 4  # at 0, 10, 20, 30 ms
    assert all(co.decode_heartbeat(bytes(m.data)) is NmtState.PRE_OPERATIONAL for m in hbs)


def test_pdo_remap_follows_cia301_order(r: Rig) -> None:
    r.sdo.write(0x1800, 1, U32, 0x181 | co.COB_ID_INVALID)  # 1. invalidate
    r.sdo.write(0x1A00, 0, U8, 0)  # 2. clear the count
    r.sdo.write(0x1A00, 1, U32, 0x60770010)  # 3. entries
    r.sdo.write(0x1A00, 2, U32, 0x60410010)
    r.sdo.write(0x1A00, 3, U32, 0x10000020)  # 0x1000 is not PDO-mappable
    with pytest.raises(SdoAbortedError) as bad:
        r.sdo.write(0x1A00, 0, U8, 3)
    assert bad.value.code == SdoAbort.PDO_MAPPING
    r.sdo.write(0x1A00, 0, U8, 2)  # 4. set the count
    with pytest.raises(SdoAbortedError) as busy:
        r.sdo.write(0x1A00, 1, U32, 0x60410010)  # entries only while the count is 0
    assert busy.value.code == SdoAbort.DEVICE_STATE
    r.sdo.write(0x1800, 1, U32, 0x181)  # 5. validate
    r.tx(*co.make_nmt(NmtCommand.START, 1))
    r.frames()
    r.tx(*co.SYNC_FRAME)
    tpdo = [m for m in r.frames() if m.arbitration_id == 0x181][-1]
    assert len(tpdo.data) == 4  # torque actual, statusword
    assert int.from_bytes(tpdo.data[2:4], "little") == 0x0240  # switch on disabled + remote


def test_malformed_frames_are_counted_not_fatal(r: Rig) -> None:
    r.tx(*co.make_nmt(NmtCommand.START, 1))
    r.tx(0x080, b"\x00\x00")  # SYNC with DLC 2
    r.tx(0x201, b"\x0f\x00\x00")  # RPDO with DLC 3
    r.tx(0x000, b"\x09\x01")  # unknown NMT command
    assert r.drive.rx_errors == 3
    assert r.drive.syncs == 0
    r.tx(*co.SYNC_FRAME)
    assert r.drive.syncs == 1


class FakeClock:
    """A monotonic clock the test moves by hand."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_wall_clock_mode_advances_the_plant_between_syncs() -> None:
    clock = FakeClock()
    rig = build_rig(load_config())
    sent: list[tuple[int, bytes]] = []
    d = VirtualDrive(rig, lambda a, b: sent.append((a, b)), clock=clock)
    d.on_frame(*co.make_nmt(NmtCommand.START, 1))
    d.on_frame(0x601, sdo_codec.sdo_initiate_download(0x6060, 0, b"\x0a"))
    for cw in (0x06, 0x07, 0x0F):
        clock.t += 0.001
        d.on_frame(*co.make_rpdo(1, cw, 1500))
        d.on_frame(*co.SYNC_FRAME)
    assert d.state.name == "OPERATION_ENABLED" and rig.applied_nm == pytest.approx(1.5)
    q0 = rig.plant.q
    clock.t += 0.05
    d.poll()  # no SYNC: the plant still moves with the applied torque, by the clock
    assert rig.t == pytest.approx(clock.t) and rig.plant.q > q0


def _running_wall_drive(clock: FakeClock):
    rig = build_rig(load_config())
    d = VirtualDrive(rig, lambda a, b: None, clock=clock, supervision_clock=clock)
    d.on_frame(*co.make_nmt(NmtCommand.START, 1))
    d.on_frame(0x601, sdo_codec.sdo_initiate_download(0x6060, 0, b"\x0a"))
    d.on_frame(0x601, sdo_codec.sdo_initiate_download(0x1400, 5, (20).to_bytes(2, "little")))
    for cw in (0x06, 0x07, 0x0F, 0x0F):
        clock.t += 0.001
        d.on_frame(*co.make_rpdo(1, cw, 1500))
        d.on_frame(*co.SYNC_FRAME)
    assert d.state.name == "OPERATION_ENABLED" and rig.applied_nm == pytest.approx(1.5)
    return d, rig


@pytest.mark.parametrize("late_s", [0.0005, 0.030, 0.200])
def test_a_lost_controller_loses_its_torque_at_the_deadline_however_late_the_rig_looks(
    late_s: float,
) -> None:
    """The drive's timer (0x1400 sub 5) runs on the drive's own clock: a rig process that
    got the CPU late_s after the deadline (a loaded machine) still takes the torque off
    at the deadline; the arm moves as it would have with a drive of its own."""
    clock = FakeClock()
    d, rig = _running_wall_drive(clock)
    t_last = clock.t  # the last RPDO
    deadline = d.rpdo_deadline_s
    assert deadline == 0.02
    _, ref = _running_wall_drive(FakeClock())  # the same arm, integrated by hand below
    clock.t = t_last + deadline + late_s
    d.poll()
    (ev,) = [e for e in d.events if e["event"] == "comm_lost"]
    assert ev["reason"] == "rpdo" and ev["torque_nm"] == 0.0
    assert ev["t_react_s"] == pytest.approx(t_last + deadline)
    assert ev["t_detect_s"] == pytest.approx(clock.t)
    ref.sync(t_last + deadline)  # the applied 1.5 Nm until the deadline ...
    ref.command(0.0)
    ref.sync(t_last + deadline)
    ref.sync(clock.t)  # ... and none after it
    assert rig.t == pytest.approx(clock.t)
    assert rig.plant.q == pytest.approx(ref.plant.q, abs=1e-12)
    assert rig.plant.v == pytest.approx(ref.plant.v, abs=1e-12)


def test_serve_speaks_slcan_to_the_drive(tmp_path) -> None:
    """RigServer's SLCAN side in-process: open, SDO over t-lines, answers in t-lines."""
    import os
    import select

    from rt_ctrl.sim_plant.serve import RigServer

    srv = RigServer(load_config(), "sync", str(tmp_path / "status.jsonl"), echo=False)
    try:
        fd = os.open(srv.can.path, os.O_RDWR | os.O_NOCTTY)
        srv._on_can_bytes(b"C\rS8\r\rO\r")
        assert srv.channel_open
        req = sdo_codec.sdo_initiate_upload(0x1000, 0).hex().upper().encode()
        srv._on_can_bytes(b"t6018" + req + b"\r")
        srv._on_can_bytes(b"t60\r")  # malformed: BEL, counted
        out = b""
        while b"\x07" not in out:  # the pty hands bytes over asynchronously
            ready, _, _ = select.select([fd], [], [], 5.0)
            assert ready, out
            out += os.read(fd, 4096)
        assert (
            b"t5818"
            + sdo_codec.sdo_upload_response(0x1000, 0, bytes.fromhex("92010200"))
            .hex()
            .upper()
            .encode()
            in out
        )
        assert b"\x07" in out and srv.slcan_errors == 1
        os.close(fd)
    finally:
        srv.close()
