"""The fuzz targets, one list for both fuzzers: tests/test_fuzz_decoders.py (hypothesis,
a few thousand inputs) and benchmarks/fuzz_decoders.py (seeded, >= 10^5 inputs each).

Pure decoders may raise rt_ctrl's typed errors (RtCtrlError); the stateful receivers
built here (the driver's frame handler, the rig server's SLCAN side, the rtslcan bus)
must not raise at all.
"""

from __future__ import annotations

from collections.abc import Callable

from rt_ctrl.app import cia402_driver
from rt_ctrl.config import apply_overrides, load_config
from rt_ctrl.drivers import canopen_codec as co
from rt_ctrl.drivers import cia402 as ds
from rt_ctrl.drivers import encoder_codec as ec
from rt_ctrl.drivers import sdo_codec, slcan_codec
from rt_ctrl.drivers.cia402_driver import Cia402Driver
from rt_ctrl.drivers.slcan_bus import RtSlcanBus
from rt_ctrl.errors import RtCtrlError
from rt_ctrl.sim_plant.can_stack import build_can_stack
from rt_ctrl.sim_plant.serve import RigServer

#: Valid frames per wire object: the seeds the seeded fuzzer mutates.
GOLDEN: dict[str, list[bytes]] = {
    "tpdo": [co.encode_tpdo(0x0237, -2, 1000)],
    "tpdo2": [co.encode_tpdo2(10, 2000)],
    "rpdo": [co.encode_rpdo(0x000F, -250)],
    "emcy": [co.make_emcy(1, co.Emergency(0x8250, 0x11))[1]],
    "heartbeat": [b"\x05", b"\x00", b"\x7f"],
    "nmt": [b"\x01\x01", b"\x81\x00"],
    "sync": [b"", b"\x05"],
    "sdo_request": [
        sdo_codec.sdo_initiate_download(0x6060, 0, b"\x0a"),
        sdo_codec.sdo_initiate_upload(0x1008, 0),
        sdo_codec.sdo_download_segment(1, b"abc", True),
        sdo_codec.sdo_upload_segment_request(0),
        sdo_codec.sdo_abort(0x6040, 0, 0x05040000),
    ],
    "sdo_response": [
        sdo_codec.sdo_upload_response(0x1000, 0, b"\x92\x01\x02\x00"),
        sdo_codec.sdo_download_response(0x6060, 0),
        sdo_codec.sdo_upload_segment(0, b"rt-ctrl", False),
        sdo_codec.sdo_abort(0x6040, 0, 0x06010002),
    ],
    "statusword": [b"\x37\x02"],
    "slcan": [
        slcan_codec.encode_frame(0x181, bytes.fromhex("3702FEFFFFFFE803"))[:-1],
        b"T1ABCDEF02AABB",
        b"r7011",
        b"S8",
        b"O",
    ],
    "encoder_reply": [
        ec.encode_reply(ec.EncoderReply(0, 12345, 2)),
        ec.encode_reply(ec.EncoderReply(0x20, 131071, 65535, ec.REQUEST_MULTI_TURN_RESET)),
    ],
    "encoder_request": [bytes((r,)) for r in sorted(ec.REQUESTS)],
}


def _statusword(data: bytes) -> object:
    # three bytes: values beyond 16 bits must be refused too
    return ds.decode_statusword(int.from_bytes(data[:3], "little"))


#: Every pure decoder: (name, decode(bytes), key of its seeds in GOLDEN).
PURE: list[tuple[str, Callable[[bytes], object], str]] = [
    ("canopen decode_tpdo", co.decode_tpdo, "tpdo"),
    ("canopen decode_tpdo2", co.decode_tpdo2, "tpdo2"),
    ("canopen decode_rpdo", co.decode_rpdo, "rpdo"),
    ("canopen decode_emcy", co.decode_emcy, "emcy"),
    ("canopen decode_heartbeat", co.decode_heartbeat, "heartbeat"),
    ("canopen decode_nmt", co.decode_nmt, "nmt"),
    ("canopen decode_sync", co.decode_sync, "sync"),
    ("canopen decode_sdo_request", sdo_codec.decode_sdo_request, "sdo_request"),
    ("canopen decode_sdo_response", sdo_codec.decode_sdo_response, "sdo_response"),
    ("cia402 decode_statusword", _statusword, "statusword"),
    ("slcan decode_line", slcan_codec.decode_line, "slcan"),
    ("encoder decode_reply", ec.decode_reply, "encoder_reply"),
    ("encoder decode_request", ec.decode_request, "encoder_request"),
]

#: Identifiers the two ends act on (and 0x77F, one they must ignore).
COB_IDS = [0x000, 0x080, 0x081, 0x181, 0x201, 0x281, 0x581, 0x601, 0x701, 0x77F]


def enabled_driver() -> Cia402Driver:
    """A CiA 402 driver in Operation enabled against the in-process virtual drive."""
    cfg = apply_overrides(load_config(), ["driver.kind=sim_can"])
    stack = build_can_stack(cfg)
    drv = cia402_driver(cfg, stack.controller_bus)
    assert isinstance(drv, Cia402Driver)
    drv.open()
    for k in range(20):
        drv.read(k * 1e-3, 5e-4)
        if drv.enable_step(k * 1e-3):
            break
    return drv


def quiet_rig_server() -> RigServer:
    """A lockstep rig server whose event lines go nowhere (close it after use)."""
    server = RigServer(load_config(), "sync", echo=False)
    server.emit = lambda ev: None  # type: ignore[method-assign]
    return server


def loop_rtslcan_bus() -> RtSlcanBus:
    """An rtslcan bus on pyserial's loop:// port (what is written comes back)."""
    return RtSlcanBus(channel="loop://", bitrate=1000000, sleep_after_open=0)


def feed_rtslcan(bus: RtSlcanBus, data: bytes) -> None:
    """Write one line to the loop port and read back what the bus makes of it."""
    bus.serialPortOrig.write(data + b"\r")
    for _ in range(50):
        try:
            if bus.recv(0.0) is None:
                return
        except RtCtrlError:
            pass
