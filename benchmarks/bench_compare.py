"""How long the scorecard takes: ``rt-ctrl compare`` in full and ``--quick``.

    python benchmarks/bench_compare.py [--workers 2] [--rounds 3] [--no-full] [--write DIR]

Prints, per case, the median wall time of its rounds, the CPU time its processes
spent (the work itself, whatever else the machine runs: on an idle machine with W
cores the wall time is about CPU / W) and the load average before it started. The
goals (the full scorecard in at most 5 min on 2 cores, --quick in at most 30 s)
are for the wall time on a machine that is otherwise idle.

``--write DIR`` times the full scorecard as a user runs it instead: the command
``rt-ctrl compare --plot DIR/compare.png --csv DIR/compare.csv`` (the traces and
the panel included), its tables in DIR/compare.txt, so that one run gives both the
scorecard of docs/strategies.md and its time.
"""

from __future__ import annotations

import argparse
import csv
import os
import resource
import statistics
import subprocess
import sys
import time

from rt_ctrl.app.compare import compare


def _cpu_s() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def measure(quick: bool, workers: int, rounds: int) -> None:
    walls, cpus = [], []
    load = os.getloadavg()[0]
    n = 0
    for _ in range(rounds):
        c0, t0 = _cpu_s(), time.perf_counter()
        card = compare(quick=quick, workers=workers)
        walls.append(time.perf_counter() - t0)
        cpus.append(_cpu_s() - c0)
        n = len(card.runs)
    name = "--quick" if quick else "full"
    print(
        f"{name:8s} {n:4d} runs  wall {statistics.median(walls):7.1f} s (median of {rounds}: "
        f"{', '.join(f'{w:.1f}' for w in walls)})  CPU {statistics.median(cpus):7.1f} s  "
        f"workers {workers}  load average before {load:.1f}"
    )


def measure_cli(workers: int, out_dir: str) -> None:
    """The full scorecard by the command line, its output written to ``out_dir``."""
    os.makedirs(out_dir, exist_ok=True)
    load = os.getloadavg()[0]
    cmd = [
        sys.executable, "-m", "rt_ctrl", "compare", "--workers", str(workers), "--no-progress",
        "--plot", os.path.join(out_dir, "compare.png"),
        "--csv", os.path.join(out_dir, "compare.csv"),
    ]  # fmt: skip
    c0, t0 = _cpu_s(), time.perf_counter()
    with open(os.path.join(out_dir, "compare.txt"), "w", encoding="utf-8") as out:
        subprocess.run(cmd, stdout=out, check=True)
    wall, cpu = time.perf_counter() - t0, _cpu_s() - c0
    with open(os.path.join(out_dir, "compare.csv"), encoding="utf-8", newline="") as f:
        n = sum(1 for _ in csv.DictReader(f))
    print(
        f"full CLI {n:4d} runs  wall {wall:7.1f} s (with --plot and --csv)  CPU {cpu:7.1f} s  "
        f"workers {workers}  load average before {load:.1f}"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--full-rounds", type=int, default=1)
    ap.add_argument("--no-full", action="store_true")
    ap.add_argument("--write", metavar="DIR", help="the full round by the CLI, output to DIR")
    args = ap.parse_args()
    measure(True, args.workers, args.rounds)
    if args.no_full:
        return 0
    if args.write:
        measure_cli(args.workers, args.write)
    else:
        measure(False, args.workers, args.full_rounds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
