"""Does the identification know its error? Coverage of its 95 % intervals over known arms.

Runs ``rt-ctrl identify`` (the API of it, lockstep against the virtual rig) on
``--arms`` arms with known parameters (tests/identify_arms.py ``coverage_arms``:
friction, Stribeck velocity, viscous friction, inertia and encoder noise drawn
around Table 4.1, asymmetric), each with the default Table 4.1 priors, and prints
per parameter: how many of the printed 95 % intervals hold the truth (goal: at least
90 %), the mean and spread of the relative error (the bias), and the error in units
of the interval's half-width.

    python benchmarks/bench_identify_coverage.py [--arms 20] [--quick] [--workers 2] [--json FILE]
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from identify_arms import coverage_arms, true_params

PARAMS = ("fs_nm", "fc_nm", "vs_rad_s", "b_nms_rad")


def identify_arm(overrides: list[str], quick: bool) -> dict[str, Any]:
    """One arm: {key: (identified, half-width, true)} for the friction parameters and J."""
    from rt_ctrl.app import make_driver
    from rt_ctrl.app.identify import identify
    from rt_ctrl.config import load_config
    from rt_ctrl.identify.plan import Plan, quick_plan

    prior = load_config(None)
    truth = load_config(None, overrides)
    t0 = time.perf_counter()
    rep = identify(
        prior, quick_plan() if quick else Plan(), None,
        driver_factory=lambda _c: make_driver(truth),
    ).report  # fmt: skip
    out: dict[str, Any] = {"wall_s": time.perf_counter() - t0, "rows": {}}
    for d, params in true_params(truth).items():
        fit = rep["friction_fit"][d]
        for k in PARAMS:
            out["rows"][f"{d}.{k}"] = (rep["model"][d][k], fit["ci95"][k], params[k])
    inert = rep["inertia"]
    out["rows"]["inertia_kgm2"] = (
        rep["model"]["inertia_kgm2"], inert["inertia_ci95"], truth.model.inertia_kgm2
    )  # fmt: skip
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arms", type=int, default=20)
    ap.add_argument("--quick", action="store_true", help="the short plan of the tests")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument("--json", metavar="FILE", help="write every arm's rows as JSON")
    a = ap.parse_args()
    arms = coverage_arms(a.arms, a.seed)
    t0 = time.perf_counter()
    with concurrent.futures.ProcessPoolExecutor(a.workers) as pool:
        results = list(pool.map(identify_arm, arms, [a.quick] * len(arms)))
    wall = time.perf_counter() - t0
    print(
        f"{len(arms)} arms, {'quick' if a.quick else 'full'} plan, {a.workers} workers: "
        f"{wall:.0f} s wall (median {statistics.median(r['wall_s'] for r in results):.1f} s an arm)"
    )
    print(f"  {'parameter':22s} {'covered':>9s} {'bias %':>8s} {'sd %':>7s} "
          f"{'|err|/ci':>9s} {'ci %':>7s}")  # fmt: skip
    worst = 1.0
    for key in results[0]["rows"]:
        rows = [r["rows"][key] for r in results]
        hit = sum(abs(got - true) <= ci for got, ci, true in rows)
        rel = [100.0 * (got / true - 1.0) for got, _, true in rows]
        ratio = [abs(got - true) / ci if ci else float("inf") for got, ci, true in rows]
        width = [100.0 * ci / true for _, ci, true in rows]
        worst = min(worst, hit / len(rows))
        print(
            f"  {key:22s} {hit:4d}/{len(rows):<4d} {statistics.mean(rel):+8.3f} "
            f"{statistics.stdev(rel):7.3f} {statistics.median(ratio):9.2f} "
            f"{statistics.median(width):7.3f}"
        )
    print("  (bias: mean relative error; |err|/ci: median error over the 95 % half-width;")
    print(f"   ci %: median half-width) lowest coverage {100 * worst:.0f} % (goal >= 90 %)")
    if a.json:
        Path(a.json).write_text(json.dumps({"arms": arms, "results": results}, indent=1))


if __name__ == "__main__":
    main()
