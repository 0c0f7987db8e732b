"""Cross-process at 1 kHz: the firmware against `sim-plant serve` over SLCAN on a pty
(``--transport pty``) or on the shared virtual bus (``--transport bus``, a Unix socket).

Starts the rig (``sim-plant serve --mode sync``) as a subprocess, runs the
closed loop of configs/hil.yaml with the realtime clock for ``--seconds``
(default 60) and prints, for the SYNC -> TPDO round trip (the driver's
``read``: heartbeat when due, SYNC out, TPDO in), the median, 99th percentile
and maximum, plus the loop's missed deadlines: TPDOs not back within the read
timeout, late and skipped ticks. Goal: 0 missed, p99 <= 400 us.

The real-time settings (rt_ctrl/runtime/realtime.py) apply to both processes:
``--rt-priority`` (SCHED_FIFO), ``--lock-memory``, ``--freeze-gc`` (the
controller; the rig has no GC-heavy phase but takes it too) and
``--cpus-controller`` / ``--cpus-rig`` (pinning). ``--cyclictest`` first runs
cyclictest at the same priority and interval for as long, so the host's own
stalls in the same minute are on the same page. Goal: 0 skipped
ticks and 0 TPDO timeouts whenever cyclictest's max stays below half the period.

    python benchmarks/bench_crossprocess.py [--seconds 60] [--rt-priority 80] [--lock-memory]
        [--freeze-gc] [--cpus-controller 1 --cpus-rig 0] [--cyclictest] [--set k=v ...]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from rt_ctrl.app import make_clock, make_driver
from rt_ctrl.config import apply_overrides, load_config
from rt_ctrl.control.firmware import Firmware
from rt_ctrl.lab.latency import cyclictest_path, run_cyclictest
from rt_ctrl.runtime.loop import run
from rt_ctrl.runtime.realtime import RealtimeSession
from rt_ctrl.sim_plant.serve import spawn

ROOT = Path(__file__).resolve().parent.parent
HIL = ROOT / "configs" / "hil.yaml"


def pct(xs: list[float], p: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, round(p / 100.0 * (len(s) - 1)))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--mode", choices=("sync", "wall"), default="sync")
    ap.add_argument(
        "--transport",
        choices=("pty", "bus"),
        default="pty",
        help="the rig's SLCAN pty (configs/hil.yaml) or the shared bus (configs/bus.yaml)",
    )
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        help="SCHED_FIFO priority for the rig and the controller (0 = normal scheduling)",
    )
    ap.add_argument("--lock-memory", action="store_true", help="mlockall in both processes")
    ap.add_argument("--freeze-gc", action="store_true", help="GC frozen and off in both")
    ap.add_argument("--cpus-controller", default="", help="pin the controller, e.g. 1")
    ap.add_argument("--cpus-rig", default="", help="pin the rig, e.g. 0")
    ap.add_argument("--cyclictest", action="store_true", help="cyclictest first, as long")
    args = ap.parse_args()
    ct = None
    if args.cyclictest and cyclictest_path():
        ct = run_cyclictest(args.rt_priority, 1000, args.seconds, lock_memory=args.lock_memory)
    tmp = Path(tempfile.mkdtemp(prefix="bench-xproc-"))
    rt: list[str] = ["--rt-priority", str(args.rt_priority)] if args.rt_priority else []
    rt += ["--lock-memory"] * args.lock_memory + ["--freeze-gc"] * args.freeze_gc
    rt += ["--cpus", args.cpus_rig] if args.cpus_rig else []
    server, paths = spawn(HIL, tmp, args.mode, extra_args=tuple(rt))
    mine = [
        f"loop.rt.priority={args.rt_priority}",
        f"loop.rt.lock_memory={str(args.lock_memory).lower()}",
        f"loop.rt.freeze_gc={str(args.freeze_gc).lower()}",
        f"loop.rt.cpus='{args.cpus_controller}'",
    ]
    try:
        cfg = apply_overrides(
            load_config(HIL),
            [
                *(
                    ("driver.can.interface=rtbus", f"driver.can.channel={paths['bus']}")
                    if args.transport == "bus"
                    else (f"driver.can.channel={paths['can_link']}",)
                ),
                f"driver.encoder.port={paths['encoder_link']}",
                f"loop.duration_s={args.seconds}",
                *mine,
                *args.overrides,
            ],
        )
        session = RealtimeSession(cfg.loop.rt).__enter__()
        drv = make_driver(cfg)
        rtt_us: list[float] = []
        inner = drv._read
        perf = time.perf_counter

        def timed_read(t_s: float, timeout_s: float):
            t0 = perf()
            try:
                return inner(t_s, timeout_s)
            finally:
                rtt_us.append((perf() - t0) * 1e6)

        drv._read = timed_read  # type: ignore[method-assign]
        clock = make_clock(cfg)
        res = run(
            drv,
            Firmware.from_config(cfg),
            clock,
            cfg.loop.duration_s,
            read_timeout_s=cfg.loop.read_timeout_s,
            enable_timeout_s=cfg.loop.enable_timeout_s,
        )
    finally:
        server.terminate()
        server.wait(10)
        if "session" in locals():
            session.restore()
    rig_rt = [
        line.strip()
        for line in (tmp / "serve.err").read_text(errors="replace").splitlines()
        if "rt:" in line
    ]
    n = len(rtt_us)
    print(
        f"cross-process 1 kHz over the {args.transport}, {args.seconds:g} s, "
        f"position from {cfg.driver.position_source}, "
        f"rig mode {args.mode}, SCHED_FIFO {args.rt_priority or 'off'}, "
        f"lock memory {args.lock_memory}, freeze gc {args.freeze_gc}, "
        f"cpus controller {args.cpus_controller or 'all'} rig {args.cpus_rig or 'all'}, "
        f"read timeout {cfg.loop.read_timeout_s * 1e6:.0f} us"
    )
    refused = [o.setting for o in session.outcomes if not o.ok]
    refused += [line for line in rig_rt if "warning" in line]
    if refused:
        print(f"RT settings refused: {refused}")
    print(
        f"SYNC->TPDO round trip over {n} ticks: p50 {pct(rtt_us, 50):.0f} us, "
        f"p99 {pct(rtt_us, 99):.0f} us, p99.9 {pct(rtt_us, 99.9):.0f} us, "
        f"max {max(rtt_us):.0f} us"
    )
    over = sum(1 for x in rtt_us if x > 400.0)
    print(f"round trips > 400 us: {over} ({100.0 * over / max(n, 1):.3f} %)")
    print(
        f"missed deadlines: {res.bad_samples} TPDO timeouts or bad frames, "
        f"{res.late_ticks} late ticks (> {cfg.loop.late_threshold_s * 1e6:.0f} us, "
        f"worst {res.max_late_s * 1e6:.0f} us), {res.missed_ticks} skipped ticks"
    )
    print(f"run: {res.ticks} control ticks, fault={int(res.fault)} {res.fault_reason}")
    if ct is not None:
        c = ct.summary()
        half = "below" if ct.max_us < 500 else "NOT below"
        print(
            f"cyclictest just before (SCHED_FIFO {args.rt_priority}, 1 ms, {ct.cycles} cycles): "
            f"p50 {c['late_p50_us']:.0f} us, p99 {c['late_p99_us']:.0f} us, "
            f"max {ct.max_us:.0f} us ({half} half the period)"
        )
    for text in sorted(set(res.driver_errors))[:5]:
        print(f"  link error: {text}")


if __name__ == "__main__":
    main()
