"""The small search behind the default gains of the strategies (docs/strategies.md).

    python tools/tune_strategies.py [--laws pid,dither] [--workers 2] [--out tune.json]

For each law, a grid of its parameters (the PID-type laws: the linear part placed at
a triple pole -w on the model J s^3 + (b + kd) s^2 + kp s + ki = J (s + w)^3, so the
grid is over w; the others: their own amplitude, frequency, gain, bandwidth, ...),
each point run on the tuning tasks (the three set-points, the sine and the p2p moves,
each on the exact arm and with dry friction 0.8 and 1.2 times the model's: a tuning
that holds under model error). The cost of a point is the sum over its runs of

    set-point: log10(1 + steady error [counts]) + settling time / duration
               (1 if not settled) + 1 if hunting
    sine:      log10(1 + RMS error [counts])
    p2p:       log10(1 + end error [counts]) + log10(1 + RMS error [counts])

(lower is better; a fault costs 10). It prints, per law, every grid point's cost and
the best one, which are the defaults in the laws' ``Params``.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import math
import os
import sys
import time

from rt_ctrl.app.compare import run_task
from rt_ctrl.app.compare_tasks import all_tasks
from rt_ctrl.config import load_config
from rt_ctrl.simulation.executor import pool_context

J, B = 0.026, 0.5 * (0.0828 + 0.0790)
TUNING_SHAPES = ("setpoint_0.5", "setpoint_0.05", "setpoint_-0.3", "sine", "p2p")
TUNING_CONDITIONS = ("exact", "scale_0.8", "scale_1.2")
COUNTS_PER_RAD = 131072 / (2 * math.pi)


def triple_pole(law: str, w: float) -> tuple[str, ...]:
    """kp, ki, kd of the triple pole -w on the thesis arm's model."""
    kp, ki, kd = 3 * J * w * w, J * w**3, 3 * J * w - B
    return (f"controller.{law}.kp={kp:.4g}", f"controller.{law}.ki={ki:.4g}",
            f"controller.{law}.kd={kd:.4g}")  # fmt: skip


def grid(law: str) -> list[tuple[str, ...]]:
    """The grid points of a law, each a tuple of --set overrides."""
    p = f"controller.{law}"
    if law in ("pid", "pid_reset"):
        return [triple_pole(law, w) for w in (5.0, 10.0, 15.0, 20.0, 25.0, 30.0)]
    if law == "fuzzy_pi":
        return [
            (*triple_pole(law, w), f"{p}.ki_stuck={k}", f"{p}.e_n_rad=0.005")
            for w in (15.0, 20.0, 25.0)
            for k in (0.5, 1.0, 2.0, 4.0)
        ]
    if law == "dither":
        return [
            (f"{p}.amplitude_nm={a}", f"{p}.frequency_hz={f}")
            for a in (0.3, 0.55, 0.8, 1.1)
            for f in (5.0, 10.0, 25.0, 100.0)
        ]
    if law == "impulsive":
        return [
            (f"{p}.pulse_ratio={r}", f"{p}.adapt={g}")
            for r in (1.2, 1.5, 2.5, 3.5)
            for g in (0.3, 0.7)
        ]
    if law == "adaptive":
        return [(f"{p}.k={k}",) for k in (0.05, 0.2, 1.0, 5.0, 20.0, 80.0)]
    if law == "dob":
        return [(f"{p}.omega_q={w}",) for w in (10.0, 25.0, 50.0, 100.0, 200.0, 400.0)]
    if law == "learning":
        return [
            (f"{p}.gamma={g}", f"{p}.lead_s={ld}")
            for g in (0.02, 0.05, 0.1, 0.2, 0.4)
            for ld in (0.0, 0.1)
        ]
    if law == "robust":
        return [
            (f"{p}.lambda_per_s={lam}", f"{p}.phi_rad_s={phi}", f"{p}.margin={m}")
            for lam in (5.0, 20.0, 50.0)
            for phi in (0.001, 0.005, 0.02)
            for m in (1.1, 1.5)
        ]
    if law == "robust_impulsive":  # the handover only: its parts keep their own defaults
        return [
            (f"{p}.enter_counts={n}", f"{p}.leave_counts={3 * n}", f"{p}.enter_speed_rad_s={v}")
            for n in (5, 20, 80)
            for v in (0.001, 0.002, 0.005, 0.01, 0.05)
        ]
    raise SystemExit(f"no grid for {law}")


LAWS = ("pid", "pid_reset", "fuzzy_pi", "dither", "impulsive", "adaptive", "dob", "learning",
        "robust", "robust_impulsive")  # fmt: skip


def cost(run: dict) -> float:
    if run.get("fault"):
        return 10.0
    fam = run["family"]
    if fam == "setpoint":
        settle = run["settling_time_s"]
        dur = 30.0
        return (
            math.log10(1.0 + run["steady_error_counts"])
            + (settle / dur if settle is not None else 1.0)
            + (1.0 if run["hunting"] else 0.0)
        )
    rms = math.log10(1.0 + run["tracking_rms_rad"] * COUNTS_PER_RAD)
    if fam == "p2p":
        return math.log10(1.0 + run["steady_error_counts"]) + rms
    return rms


def _point(law: str, sets: tuple[str, ...]) -> dict:
    base = load_config(None, list(sets))
    tasks = [
        t for t in all_tasks()
        if t.shape.name in TUNING_SHAPES and t.condition.name in TUNING_CONDITIONS
    ]  # fmt: skip
    runs = [run_task(base, t, law) for t in tasks]
    return {"law": law, "sets": list(sets), "cost": sum(cost(r) for r in runs), "runs": runs}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--laws", default=",".join(LAWS))
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", help="write every point's runs as JSON")
    args = ap.parse_args()
    laws = [x for x in args.laws.split(",") if x]
    jobs = [(law, g) for law in laws for g in grid(law)]
    t0 = time.perf_counter()
    with concurrent.futures.ProcessPoolExecutor(args.workers, mp_context=pool_context()) as pool:
        points = list(pool.map(_point, *zip(*jobs, strict=True)))
    print(f"{len(jobs)} grid points x {len(points[0]['runs'])} runs in "
          f"{time.perf_counter() - t0:.0f} s", file=sys.stderr)  # fmt: skip
    for law in laws:
        mine = [p for p in points if p["law"] == law]
        best = min(mine, key=lambda p: p["cost"])
        print(f"== {law}")
        for p in mine:
            mark = "  <- best" if p is best else ""
            sets = " ".join(s.split(".", 2)[2] for s in p["sets"])
            print(f"  cost {p['cost']:7.2f}  {sets}{mark}")
    if args.out:
        with open(args.out, "w", encoding="utf-8") as f:
            json.dump(points, f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
