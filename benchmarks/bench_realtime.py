"""What each real-time setting buys: the closed loop at 1 kHz on the wall clock, in process.

Runs ``rt-ctrl run``'s loop (sim driver: the virtual rig called directly,
``loop.clock: realtime``) for ``--seconds`` (default 60) once per setting set,
each in a fresh process, and cyclictest (rt-tests) at the same priority and
interval in the same run when it is installed. Per run: wake-up lateness p50,
p99, p99.9 and max (1 us bins, the clock's own last reading against its
absolute deadline), skipped periods, and the ratio of p99 and max to
cyclictest's. What the settings act on is also counted, not timed: page
faults taken during the run (mlockall, prefault), garbage-collector runs
(freeze_gc) and involuntary context switches, i.e. preemptions (SCHED_FIFO).
``--load N`` keeps N CPU-bound processes busy meanwhile.
Goal: p99 lateness <= 50 us with the RT settings, and <= cyclictest's p99.

    python benchmarks/bench_realtime.py [--seconds 60] [--priority 80] [--cpu 1] [--load 2]
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import resource
import subprocess
import sys
import time

from rt_ctrl.app import make_driver
from rt_ctrl.config import load_config
from rt_ctrl.control.firmware import Firmware
from rt_ctrl.lab.latency import Histogram, cyclictest_path, run_cyclictest
from rt_ctrl.runtime.loop import RealtimeClock, run
from rt_ctrl.runtime.realtime import RealtimeSession


def settings_sets(priority: int, cpu: str) -> dict[str, list[str]]:
    """Name -> loop.rt overrides, each adding one setting to the one before."""
    p = [f"loop.rt.priority={priority}"]
    lock = [*p, "loop.rt.lock_memory=true"]
    gc_ = [*lock, "loop.rt.freeze_gc=true"]
    sets = {"none": [], "fifo": p, "fifo+mlock": lock, "fifo+mlock+gc": gc_}
    if cpu:
        sets["fifo+mlock+gc+cpu"] = [*gc_, f"loop.rt.cpus='{cpu}'"]
    return sets


def _collections() -> int:
    return sum(g["collections"] for g in gc.get_stats())


def one(overrides: list[str], seconds: float) -> dict:
    """One closed-loop run in this process; lateness measured per tick like rt-ctrl latency."""
    cfg = load_config(None, ["loop.clock=realtime", f"loop.duration_s={seconds}", *overrides])
    last = [0.0]

    def now() -> float:
        v = time.monotonic()
        last[0] = v
        return v

    lp = cfg.loop
    clock = RealtimeClock(lp.rate_hz, spin_s=lp.spin_s, late_threshold_s=lp.late_threshold_s,
                          monotonic=now)  # fmt: skip
    hist = Histogram()
    period = clock.period_s
    inner = clock.wait
    t0 = [0.0]
    inner_start = clock.start

    def start() -> None:
        inner_start()
        t0[0] = last[0]

    worst = [0.0]

    def wait(k: int) -> tuple[int, float]:
        got = inner(k)
        late_us = (last[0] - (t0[0] + k * period)) * 1e6  # against the deadline asked for
        hist.add(late_us)
        if late_us > worst[0]:
            worst[0] = late_us
        return got

    clock.start, clock.wait = start, wait  # type: ignore[method-assign]
    lines: list[str] = []
    with RealtimeSession(cfg.loop.rt, report=lines.append) as session:
        ru0, gc0 = resource.getrusage(resource.RUSAGE_SELF), _collections()
        res = run(
            make_driver(cfg),
            Firmware.from_config(cfg),
            clock,
            lp.duration_s,
            read_timeout_s=lp.read_timeout_s,
            enable_timeout_s=lp.enable_timeout_s,
        )
        ru1, gc1 = resource.getrusage(resource.RUSAGE_SELF), _collections()
    return {
        # what the settings act on, counted rather than timed: page faults taken in the
        # run (mlockall, prefault), collector runs (freeze_gc), preemptions (SCHED_FIFO)
        "minflt": ru1.ru_minflt - ru0.ru_minflt,
        "majflt": ru1.ru_majflt - ru0.ru_majflt,
        "gc_runs": gc1 - gc0,
        "nivcsw": ru1.ru_nivcsw - ru0.ru_nivcsw,
        "rt": lines,
        "refused": [o.setting for o in session.outcomes if not o.ok],
        "ticks": res.ticks,
        "missed": res.missed_ticks,
        "fault": res.fault.name,
        "p50": hist.percentile(50),
        "p99": hist.percentile(99),
        "p999": hist.percentile(99.9),
        "max": worst[0],
        "wall_s": res.wall_s,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--priority", type=int, default=80)
    ap.add_argument("--cpu", default="1", help="CPU for the pinned run ('' = no pinned run)")
    ap.add_argument("--load", type=int, default=0, help="CPU-bound background processes")
    ap.add_argument("--only", help="run only this setting set (see the table)")
    ap.add_argument("--one", help=argparse.SUPPRESS)  # child mode: JSON overrides
    args = ap.parse_args()
    if args.one is not None:
        print(json.dumps(one(json.loads(args.one), args.seconds)))
        return
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.load)]
    try:
        rows = {}
        ct = None
        if cyclictest_path():
            ct = run_cyclictest(args.priority, 1000, args.seconds, lock_memory=True).summary()
        for name, ov in settings_sets(args.priority, args.cpu).items():
            if args.only and name != args.only:
                continue
            out = subprocess.run(
                [sys.executable, __file__, "--seconds", str(args.seconds), "--one", json.dumps(ov)],
                capture_output=True, text=True, check=True,
            )  # fmt: skip
            rows[name] = json.loads(out.stdout)
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    print(
        f"closed loop (sim driver) at 1 kHz on the wall clock, {args.seconds:g} s per row, "
        f"{os.cpu_count()} CPUs, {args.load} CPU-bound background processes"
    )
    head = f"{'settings':20} {'p50':>6} {'p99':>6} {'p99.9':>7} {'max':>7} {'skipped':>8}"
    if ct:
        head += f" {'p99/ct':>7} {'max/ct':>7}"
    print(head + f" {'faults':>7} {'gc runs':>8} {'preempted':>10}   [us; counts in the run]")
    for name, r in rows.items():
        line = (
            f"{name:20} {r['p50']:6.0f} {r['p99']:6.0f} {r['p999']:7.0f} {r['max']:7.0f} "
            f"{r['missed']:8d}"
        )
        if ct:
            line += f" {r['p99'] / ct['late_p99_us']:7.2f} {r['max'] / ct['late_max_us']:7.2f}"
        line += f" {r['minflt'] + r['majflt']:7d} {r['gc_runs']:8d} {r['nivcsw']:10d}"
        if r["refused"]:
            line += f"   refused: {', '.join(r['refused'])}"
        if r["fault"] != "NONE":
            line += f"   fault {r['fault']}"
        print(line)
    if ct:
        print(
            f"{'cyclictest':20} {ct['late_p50_us']:6.0f} {ct['late_p99_us']:6.0f} "
            f"{ct['late_p999_us']:7.0f} {ct['late_max_us']:7.0f} {'':>8}   "
            f"(SCHED_FIFO {args.priority}, -m, {ct['cycles']} cycles)"
        )
    else:
        print("cyclictest: not installed (apt-get install rt-tests)")


if __name__ == "__main__":
    main()
