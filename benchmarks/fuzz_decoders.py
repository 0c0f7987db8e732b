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
from pathlib import Path

import can

from rt_ctrl.config import load_config
from rt_ctrl.errors import RtCtrlError
from rt_ctrl.sim_plant.can_stack import build_can_stack

# the targets are the test suite's (tests/fuzz_targets.py): the same list, more inputs
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from fuzz_targets import (
    COB_IDS,
    GOLDEN,
    PURE,
    enabled_driver,
    feed_rtslcan,
    loop_rtslcan_bus,
    quiet_rig_server,
)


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
    for name, fn, key in PURE:
        good &= _run(name, fn, _inputs(rng, GOLDEN[key], n, 30), strict=False)

    # controller side, stateful: the driver's handler of every frame but this tick's TPDO1
    drv = enabled_driver()
    every = [g for gs in GOLDEN.values() for g in gs]

    def driver_frame(data: bytes) -> None:
        drv.supervision.alarm = None  # a latched fault is a right answer; keep fuzzing past it
        arb = rng.choice(COB_IDS) if rng.random() < 0.8 else rng.randrange(0x800)
        drv.supervision.poll_wait = 0 if arb == 0x581 else drv.supervision.poll_wait
        frame = can.Message(arbitration_id=arb, data=data[:8], is_extended_id=False)
        drv.supervision.other_frame(frame)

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
    server = quiet_rig_server()
    try:
        lines = [g + b"\r" for g in GOLDEN["slcan"]]
        good &= _run(
            "rig slcan side", server._on_can_bytes, _inputs(rng, lines, n, 40), strict=True
        )
    finally:
        server.close()

    bus = loop_rtslcan_bus()
    try:
        lines = [g for g in GOLDEN["slcan"]]
        good &= _run(
            "rtslcan bus recv",
            lambda d: feed_rtslcan(bus, d),
            _inputs(rng, lines, n, 40),
            strict=True,
        )
    finally:
        bus.shutdown()
    print("nothing escaped" if good else "SOMETHING ESCAPED")
    return 0 if good else 1


if __name__ == "__main__":
    sys.exit(main())
