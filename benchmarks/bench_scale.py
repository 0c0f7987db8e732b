"""Scale: the scalar loop against the batch, 1 against 2 workers, local processes against a
Dask LocalCluster, and a map's time, in one run.

    python benchmarks/bench_scale.py [--n 1,100,10000] [--duration 1] [--rounds 3]
                                     [--map 100x100] [--map-s 20]

* throughput: run-seconds per wall second and per CPU second of ``rt-ctrl run``
  (the scalar loop, one run) and of the batch of N runs (rt_ctrl/simulation/batched.py):
  the chosen path on one thread (compiled where numba is), ``--numpy`` also the numpy
  path, ``--threads 2`` also the compiled path on 2 threads (CPU seconds: of all
  threads); alternating, medians, the ratio of each to the scalar loop by wall; runs over
  q0 in [0.3, 0.7] rad with r = 1.3, L = 73.5 (moving); the load average before and after;
* executors: the same map (a 20 x 20 grid of controller.L x controller.r, --duration s
  each) in process, on 2 local processes and on a Dask LocalCluster of 2 workers on the
  loopback (the extra 'cluster'), and whether the three maps are bit for bit one;
* the map: ``--map NXxNY`` of (controller.L 20..120, controller.r 0..2), --map-s
  simulated seconds a cell, on 2 local processes (0x0 skips it).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from rt_ctrl.app import run_config
from rt_ctrl.config import load_config
from rt_ctrl.simulation import batched
from rt_ctrl.simulation import regime_map as rm
from rt_ctrl.simulation.executor import DaskCluster, InProcess, LocalProcesses

MOVING = ["controller.r=1.3", "controller.L=73.5"]


def _timed(fn) -> tuple[float, float]:
    w0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w0, time.process_time() - c0


def throughput(sizes: list[int], duration: float, rounds: int, numpy: bool, threads: int) -> None:
    paths = {"batch": {}}
    if numpy:
        paths["numpy"] = {"path": "numpy"}
    if threads > 1:
        paths[f"{threads} threads"] = {"path": "compiled", "threads": threads}
    head = f"{'N':>6s} {'scalar s/s':>11s} {'(cpu)':>8s}"
    for name in paths:
        head += f" {name + ' s/s':>16s} {'(cpu)':>8s} {'ratio':>7s}"
    print(head)
    for n in sizes:
        cfgs = [
            load_config(None, [*MOVING, f"plant.q0_rad={q!r}", f"loop.duration_s={duration!r}"])
            for q in np.linspace(0.3, 0.7, n).tolist()
        ]  # fmt: skip
        for kw in paths.values():  # compile or load each path before the clock runs
            batched.simulate(cfgs[:2], **kw)
        sw, sc = [], []
        bw: dict[str, list[float]] = {name: [] for name in paths}
        bc: dict[str, list[float]] = {name: [] for name in paths}
        for _ in range(rounds):
            w, c = _timed(lambda: run_config(cfgs[0]))  # noqa: B023
            sw.append(duration / w)
            sc.append(duration / c)
            for name, kw in paths.items():
                w, c = _timed(lambda: batched.simulate(cfgs, **kw))  # noqa: B023
                bw[name].append(n * duration / w)
                bc[name].append(n * duration / c)
        s = statistics.median(sw)
        line = f"{n:6d} {s:11.1f} {statistics.median(sc):8.1f}"
        for name in paths:
            b = statistics.median(bw[name])
            line += f" {b:16.1f} {statistics.median(bc[name]):8.1f} {b / s:7.2f}"
        print(line, flush=True)


def executors(duration: float) -> None:
    cfg = load_config(None, [])
    xs, ys = np.linspace(20, 120, 20), np.linspace(0, 2, 20)
    maps = {}

    def one(name: str, ex) -> None:
        t0 = time.perf_counter()
        maps[name] = rm.regime_map(cfg, "controller.L", xs, "controller.r", ys,
                                   transient_s=duration / 2, record_s=duration / 2,
                                   executor=ex)  # fmt: skip
        print(f"  {name:22s} {time.perf_counter() - t0:7.2f} s", flush=True)

    print(f"the same 20 x 20 map ({duration:g} s a cell), wall time:")
    one("in process", InProcess())
    with LocalProcesses(2) as ex:
        one("2 local processes", ex)
    try:
        with DaskCluster.local(2) as ex:
            one("Dask LocalCluster (2)", ex)
    except Exception as exc:  # the extra may be missing, the loopback refused
        print(f"  Dask LocalCluster: not run ({exc})")
    first = next(iter(maps.values()))
    same = all((m.label == first.label).all() and m.value.tobytes() == first.value.tobytes()
               for m in maps.values())  # fmt: skip
    print(f"  bit for bit the same map on each: {same}")


def big_map(grid: str, seconds: float) -> None:
    nx, ny = (int(v) for v in grid.lower().split("x"))
    if nx * ny == 0:
        return
    cfg = load_config(None, [])
    with LocalProcesses(2) as ex:
        t0 = time.perf_counter()
        m = rm.regime_map(cfg, "controller.L", np.linspace(20, 120, nx), "controller.r",
                          np.linspace(0, 2, ny), transient_s=seconds / 2,
                          record_s=seconds / 2, executor=ex)  # fmt: skip
        wall = time.perf_counter() - t0
    print(f"{nx} x {ny} map, {seconds:g} s a cell, 2 local processes: {wall:.1f} s; {m.counts()}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", default="1,100,10000", help="batch sizes, comma-separated")
    ap.add_argument("--duration", type=float, default=1.0, help="simulated seconds per run")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--map", default="100x100", help="the map's grid (0x0: none)")
    ap.add_argument("--map-s", type=float, default=20.0, help="simulated seconds a map cell")
    ap.add_argument("--numpy", action="store_true", help="also the batch's numpy path")
    ap.add_argument("--threads", type=int, default=1, help="also the batch on N threads")
    ap.add_argument("--no-executors", action="store_true", help="skip the executors' map")
    args = ap.parse_args()
    print("load average before: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()), flush=True)
    throughput([int(x) for x in args.n.split(",")], args.duration, args.rounds, args.numpy,
               args.threads)  # fmt: skip
    print("load average after the throughput: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    if args.no_executors:
        return
    executors(args.duration)
    big_map(args.map, args.map_s)


if __name__ == "__main__":
    main()
