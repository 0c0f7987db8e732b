"""Full protocol stack in lockstep, in one process: simulated seconds per wall second.

The firmware's loop talks CANopen to the virtual CiA 402 drive through the CAN
hub (SYNC, TPDO1, RPDO1 and the heartbeat every tick, SDO at bring-up), and,
with ``--set driver.position_source=encoder``, to the virtual serial encoder
too. The same run over the foundation's in-process driver (no wire) is timed
alongside, so the cost of the protocol layers shows. Prints every repeat and
the medians. Goal: >= 20x real time.

    python benchmarks/bench_protocol_stack.py [--seconds 10] [--repeats 5] [--set k=v ...]
"""

from __future__ import annotations

import argparse
import statistics

from rt_ctrl.app import run_config
from rt_ctrl.config import apply_overrides, load_config


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per run")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    args = ap.parse_args()
    base = apply_overrides(load_config(), [f"loop.duration_s={args.seconds}", *args.overrides])
    for kind in ("sim", "sim_can"):
        cfg = apply_overrides(base, [f"driver.kind={kind}", "loop.clock=lockstep"])
        factors, per_tick = [], []
        for i in range(args.repeats):
            res = run_config(cfg)
            f = res.ticks * res.period_s / res.wall_s
            factors.append(f)
            per_tick.append(res.wall_s / res.ticks * 1e6)
            print(
                f"{kind:8s} run {i}: {res.ticks} ticks in {res.wall_s:.3f} s = {f:6.1f}x real time"
                f" ({per_tick[-1]:.1f} us/tick, fault={int(res.fault)})"
            )
        print(
            f"{kind:8s} median: {statistics.median(factors):.1f}x real time, "
            f"{statistics.median(per_tick):.1f} us/tick"
        )


if __name__ == "__main__":
    main()
