"""Fuzz every wire decoder on both ends (>= 10^5 inputs each): only typed errors escape.

Inputs are seeded (repeatable): a third random bytes of random length, two thirds
valid frames with 1 to 3 bits flipped, bytes cut off or appended, so the decoders'
deeper checks are reached too. Pure decoders may raise rt_ctrl's typed errors
(RtCtrlError); the stateful receivers (the driver's frame handler, the virtual
drive, the SDO server, the rig's SLCAN side, the rtslcan bus) must not raise at all.
Prints, per target, the inputs, how many were accepted, how many raised a typed
error, how many escaped (must be 0) and the time; exits 1 if anything escaped.

    python benchmarks/fuzz_decoders.py [--n 100000] [--seed 1]
"""

from __future__ import annotations

import argparse
import logging
import random
import sys
import time
from collections.abc import Callable

import can

from rt_ctrl.app import cia402_driver
from rt_ctrl.config import apply_overrides, load_config
from rt_ctrl.drivers import canopen_codec as co
from rt_ctrl.drivers import cia402 as ds
from rt_ctrl.drivers import encoder_codec as ec
from rt_ctrl.drivers import slcan_codec
from rt_ctrl.drivers.slcan_bus import RtSlcanBus
from rt_ctrl.errors import RtCtrlError
from rt_ctrl.sim_plant.can_stack import build_can_stack
from rt_ctrl.sim_plant.serve import RigServer

GOLDEN = {
    "tpdo": [co.encode_tpdo(0x0237, -2, 1000)],
    "tpdo2": [co.encode_tpdo2(10, 2000)],
    "rpdo": [co.encode_rpdo(0x000F, -250)],
    "emcy": [co.make_emcy(1, co.Emergency(0x8250, 0x11))[1]],
    "heartbeat": [b"\x05", b"\x00", b"\x7f"],
    "nmt": [b"\x01\x01", b"\x81\x00"],
    "sync": [b"", b"\x05"],
    "sdo_request": [
        co.sdo_initiate_download(0x6060, 0, b"\x0a"),
        co.sdo_initiate_upload(0x1008, 0),
        co.sdo_download_segment(1, b"abc", True),
        co.sdo_upload_segment_request(0),
        co.sdo_abort(0x6040, 0, 0x05040000),
    ],
    "sdo_response": [
        co.sdo_upload_response(0x1000, 0, b"\x92\x01\x02\x00"),
        co.sdo_download_response(0x6060, 0),
        co.sdo_upload_segment(0, b"rt-ctrl", False),
        co.sdo_abort(0x6040, 0, 0x06010002),
    ],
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
COB_IDS = [0x000, 0x080, 0x081, 0x181, 0x201, 0x281, 0x581, 0x601, 0x701, 0x77F]


def _inputs(rng: random.Random, golden: list[bytes], n: int, max_len: int = 12):
    for i in range(n):
        if i % 3 == 0:
            yield rng.randbytes(rng.randint(0, max_len))
            continue
        b = bytearray(rng.choice(golden))
        for _ in range(rng.randint(1, 3)):
            what = rng.random()
            if what < 0.6 and b:
                b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            elif what < 0.8 and b:
                del b[rng.randrange(len(b)) :]
            else:
                b += rng.randbytes(rng.randint(1, 3))
        yield bytes(b)


def _run(name: str, fn: Callable[[bytes], object], inputs, strict: bool) -> bool:
    ok = typed = other = 0
    first: BaseException | None = None
    t0 = time.perf_counter()
    for data in inputs:
        try:
            fn(data)
            ok += 1
        except RtCtrlError as exc:
            typed += 1
            if strict:  # a stateful receiver must count a bad frame, not raise
                first = first or exc
        except Exception as exc:  # what this script looks for
            other += 1
            first = first or exc
    dt = time.perf_counter() - t0
    escaped = other + (typed if strict else 0)
    print(
        f"{name:28s} {ok + typed + other:>7d} inputs {ok:>7d} accepted {typed:>7d} typed errors"
        f" {escaped:>3d} escaped {dt:6.2f} s"
        + (f"  first: {type(first).__name__}: {first}" if escaped else "")
    )
    return escaped == 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100000, help="inputs per target")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    n, rng = args.n, random.Random(args.seed)
    logging.disable(logging.CRITICAL)  # the faults latched on purpose would log each time
    good = True
    pure = [
        ("canopen decode_tpdo", co.decode_tpdo, "tpdo"),
        ("canopen decode_tpdo2", co.decode_tpdo2, "tpdo2"),
        ("canopen decode_rpdo", co.decode_rpdo, "rpdo"),
        ("canopen decode_emcy", co.decode_emcy, "emcy"),
        ("canopen decode_heartbeat", co.decode_heartbeat, "heartbeat"),
        ("canopen decode_nmt", co.decode_nmt, "nmt"),
        ("canopen decode_sync", co.decode_sync, "sync"),
        ("canopen decode_sdo_request", co.decode_sdo_request, "sdo_request"),
        ("canopen decode_sdo_response", co.decode_sdo_response, "sdo_response"),
        ("slcan decode_line", slcan_codec.decode_line, "slcan"),
        ("encoder decode_reply", ec.decode_reply, "encoder_reply"),
        ("encoder decode_request", ec.decode_request, "encoder_request"),
    ]
    for name, fn, key in pure:
        good &= _run(name, fn, _inputs(rng, GOLDEN[key], n, 30), strict=False)
    good &= _run(
        "cia402 decode_statusword",
        lambda d: ds.decode_statusword(int.from_bytes(d[:2], "little")),
        _inputs(rng, [b"\x37\x02"], n),
        strict=False,
    )

    # controller side, stateful: the driver's handler of every frame but this tick's TPDO1
    cfg = apply_overrides(load_config(), ["driver.kind=sim_can"])
    stack = build_can_stack(cfg)
    drv = cia402_driver(cfg, stack.controller_bus)
    drv.open()
    for k in range(20):
        drv.read(k * 1e-3, 5e-4)
        if drv.enable_step(k * 1e-3):
            break
    every = [g for gs in GOLDEN.values() for g in gs]

    def driver_frame(data: bytes) -> None:
        drv._alarm = None  # a latched fault is a right answer; keep fuzzing past it
        arb = rng.choice(COB_IDS) if rng.random() < 0.8 else rng.randrange(0x800)
        drv._poll_wait = 0 if arb == 0x581 else drv._poll_wait
        drv._other_frame(can.Message(arbitration_id=arb, data=data[:8], is_extended_id=False))

    good &= _run("driver frame handler", driver_frame, _inputs(rng, every, n, 8), strict=True)

    # rig side, stateful: the virtual drive (a fresh one every 1000 inputs) and its SDO server
    holder = [build_can_stack(load_config()).drive]

    def drive_frame(data: bytes) -> None:
        if rng.random() < 0.001:
            holder[0] = build_can_stack(load_config()).drive
        arb = rng.choice(COB_IDS) if rng.random() < 0.8 else rng.randrange(0x800)
        holder[0].on_frame(arb, data[:8])

    good &= _run("virtual drive on_frame", drive_frame, _inputs(rng, every, n, 8), strict=True)
    sdo = build_can_stack(load_config()).drive._sdo
    good &= _run(
        "sdo server handle",
        lambda d: sdo.handle(d[:8].ljust(8, b"\0")),
        _inputs(rng, GOLDEN["sdo_request"], n, 8),
        strict=True,
    )
    server = RigServer(load_config(), "sync", echo=False)
    server.emit = lambda ev: None  # type: ignore[method-assign]
    try:
        lines = [g + b"\r" for g in GOLDEN["slcan"]]
        good &= _run(
            "rig slcan side", server._on_can_bytes, _inputs(rng, lines, n, 40), strict=True
        )
    finally:
        server.close()

    bus = RtSlcanBus(channel="loop://", bitrate=1000000, sleep_after_open=0)

    def rtslcan(data: bytes) -> None:
        bus.serialPortOrig.write(data + b"\r")
        for _ in range(50):
            try:
                if bus.recv(0.0) is None:
                    return
            except RtCtrlError:
                pass

    try:
        lines = [g for g in GOLDEN["slcan"]]
        good &= _run("rtslcan bus recv", rtslcan, _inputs(rng, lines, n, 40), strict=True)
    finally:
        bus.shutdown()
    print("nothing escaped" if good else "SOMETHING ESCAPED")
    return 0 if good else 1


if __name__ == "__main__":
    sys.exit(main())
