"""Run-seconds per wall second: the batched firmware (rt_ctrl/simulation/batched.py) against
the scalar loop (``rt-ctrl run`` in lockstep on the in-process rig), side by side in one run.

    python benchmarks/bench_batched.py [--n 1,100,1000] [--duration 20] [--rounds 3]

Two cases, each a batch of N runs from starts spread over q0 in [0.3, 0.7] rad:

* ``rest``: the default configuration (the arm comes to rest after a few seconds);
* ``cycle``: r = 1.3, L = 73.5 (over-compensated: a limit cycle, the arm keeps moving).

Per round, the scalar loop runs the first configuration of the batch once
(``run_config``, its wall time including the record in memory) and the batch runs
all N; rounds alternate, so that a shared machine's drift hits both alike. Printed:
the medians of run-seconds per wall second and the ratio batched / scalar.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from rt_ctrl.app import run_config
from rt_ctrl.config import load_config
from rt_ctrl.simulation import batched

CASES = {
    "rest": [],
    "cycle": ["controller.r=1.3", "controller.L=73.5"],
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", default="1,100,1000", help="batch sizes, comma-separated")
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds per run")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    sizes = [int(x) for x in args.n.split(",")]
    print(f"{'case':6s} {'N':>6s} {'scalar run-s/s':>15s} {'batched run-s/s':>16s} {'ratio':>7s}")
    for case, overrides in CASES.items():
        for n in sizes:
            cfgs = [
                load_config(None, [*overrides, f"plant.q0_rad={q0!r}",
                                   f"loop.duration_s={args.duration!r}"])
                for q0 in np.linspace(0.3, 0.7, n).tolist()
            ]  # fmt: skip
            scalar, batch = [], []
            for _ in range(args.rounds):
                t0 = time.perf_counter()
                run_config(cfgs[0])
                scalar.append(args.duration / (time.perf_counter() - t0))
                t0 = time.perf_counter()
                res = batched.simulate(cfgs)
                batch.append(n * args.duration / (time.perf_counter() - t0))
                assert not res.fault.any()
            s, b = statistics.median(scalar), statistics.median(batch)
            print(f"{case:6s} {n:6d} {s:15.1f} {b:16.1f} {b / s:7.2f}", flush=True)


if __name__ == "__main__":
    main()
