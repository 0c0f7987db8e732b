"""Firmware tick cost: observer + PD + compensator + limits, per tick, in microseconds.

Replays the encoder counts of a default closed-loop run (10 s at 1 kHz) into a
fresh firmware and times every ``step`` call with perf_counter_ns. Prints the
median and p99 of each of several repetitions and the median over all.
Goal: median <= 5 us on this machine.

    python benchmarks/bench_firmware_tick.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import time

from rt_ctrl.app import run_config
from rt_ctrl.config import load_config
from rt_ctrl.control.firmware import Firmware


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    cfg = load_config(None)
    log = run_config(cfg).log
    counts = [int(c) for c in log.column("counts")]
    times = [float(t) for t in log.column("t_s")]
    pairs = list(zip(counts, times, strict=True))
    clock = time.perf_counter_ns
    all_ns: list[int] = []
    for rep in range(args.repeats):
        fw = Firmware.from_config(cfg)
        step = fw.step
        ns = [0] * len(pairs)
        for i, (c, t) in enumerate(pairs):
            t0 = clock()
            step(c, t)
            ns[i] = clock() - t0
        ns.sort()
        all_ns += ns
        med, p99 = ns[len(ns) // 2] / 1e3, ns[int(0.99 * len(ns))] / 1e3
        print(f"repeat {rep}: {len(ns)} ticks  median {med:.2f} us  p99 {p99:.2f} us")
    all_ns.sort()
    print(
        f"firmware tick: median {statistics.median(all_ns) / 1e3:.2f} us, "
        f"p99 {all_ns[int(0.99 * len(all_ns))] / 1e3:.2f} us "
        f"(perf_counter_ns overhead included; goal median <= 5 us)"
    )


if __name__ == "__main__":
    main()
