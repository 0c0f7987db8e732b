"""Serial encoder costs on this machine, as medians over repeated batches.

Prints:
* encode_reply + decode_reply of one frame [us], for 17- and 32-bit single-turn;
* the client's lockstep transaction (request, virtual encoder answers, read_reply)
  over the in-memory pair [us] -- the CPU cost of the encoder path per tick;
* with --pty: the same transaction across a pseudo-terminal pair, the encoder served
  by a second thread (the kernel's tty hand-off is in the figure; a USB adapter adds
  its own latency timer and USB frame times on top, see docs/protocol_encoder.md).

Usage: python benchmarks/bench_encoder_codec.py [--batches 31] [--per-batch 2000] [--pty]
"""

from __future__ import annotations

import argparse
import os
import statistics
import threading
import time

from rt_ctrl.drivers.encoder_codec import EncoderReply, decode_reply, encode_reply
from rt_ctrl.drivers.serial_encoder import SerialEncoderClient, open_serial_encoder
from rt_ctrl.drivers.serial_link import serial_pair
from rt_ctrl.sim_plant.virtual_encoder import VirtualSerialEncoder


def _median_us(fn, batches: int, per_batch: int) -> float:
    times = []
    for _ in range(batches):
        t0 = time.perf_counter()
        for _ in range(per_batch):
            fn()
        times.append((time.perf_counter() - t0) / per_batch)
    return statistics.median(times) * 1e6


def bench_codec(bits: int, batches: int, per_batch: int) -> float:
    reply = EncoderReply(0x20, (1 << bits) - 12345, 0xFFFE)

    def once() -> None:
        decode_reply(encode_reply(reply, bits), bits)

    return _median_us(once, batches, per_batch)


def bench_lockstep(batches: int, per_batch: int) -> float:
    host, dev = serial_pair()
    pos = [-3 * 131072 + 4242]
    client = SerialEncoderClient(host)
    enc = VirtualSerialEncoder(dev, lambda: pos[0])

    def once() -> None:
        client.request()
        enc.service()
        if client.read_reply(0.0) != pos[0]:
            raise RuntimeError("wrong position")

    return _median_us(once, batches, per_batch)


class _FdPort:
    """Minimal pyserial-like wrapper of a pty master fd, for the encoder side here only."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.timeout = 0.0

    @property
    def in_waiting(self) -> int:
        import fcntl
        import struct
        import termios

        return struct.unpack("I", fcntl.ioctl(self.fd, termios.FIONREAD, b"\0\0\0\0"))[0]

    def read(self, size: int = 1) -> bytes:
        return os.read(self.fd, size)

    def write(self, data: bytes) -> int:
        return os.write(self.fd, data)

    def reset_input_buffer(self) -> None:
        pass

    def close(self) -> None:
        pass


def bench_pty(n: int) -> tuple[float, float, float]:
    """Round trips over a pty [us]: (p50, p99, max)."""
    import select
    import tty

    master, slave = os.openpty()
    tty.setraw(master)
    client = open_serial_encoder(os.ttyname(slave), 1_000_000, timeout_s=0.01)
    enc = VirtualSerialEncoder(_FdPort(master), lambda: 1234)
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            r, _, _ = select.select([master], [], [], 0.05)
            if r:
                enc.service()

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    rtts = []
    try:
        for _ in range(200):  # warm-up
            client.read_position(0.01)
        for _ in range(n):
            t0 = time.perf_counter()
            client.read_position(0.01)
            rtts.append((time.perf_counter() - t0) * 1e6)
    finally:
        stop.set()
        th.join()
        client.close()
        os.close(master)
        os.close(slave)
    rtts.sort()
    return rtts[len(rtts) // 2], rtts[int(0.99 * (len(rtts) - 1))], rtts[-1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, default=31)
    ap.add_argument("--per-batch", type=int, default=2000)
    ap.add_argument("--pty", action="store_true", help="also time round trips over a pty")
    ap.add_argument("--pty-n", type=int, default=5000)
    a = ap.parse_args()
    for bits in (17, 32):
        us = bench_codec(bits, a.batches, a.per_batch)
        print(f"encode+decode, {bits}-bit single-turn: median {us:.2f} us/frame")
    us = bench_lockstep(a.batches, a.per_batch)
    print(f"client transaction, in-memory pair, lockstep: median {us:.2f} us/tick")
    if a.pty:
        p50, p99, mx = bench_pty(a.pty_n)
        print(
            f"client round trip over a pty, encoder in a thread ({a.pty_n} trips):"
            f" p50 {p50:.0f} us, p99 {p99:.0f} us, max {mx:.0f} us"
        )


if __name__ == "__main__":
    main()
