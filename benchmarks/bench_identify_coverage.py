"""Does the identification know its error? Coverage of its 95 % intervals over known arms.

Runs ``rt-ctrl identify`` (the API of it, lockstep against the virtual rig) on
``--arms`` arms with known parameters (tests/identify_arms.py ``coverage_arms``:
friction, Stribeck velocity, viscous friction, inertia and encoder noise drawn
around Table 4.1, asymmetric), each with the default Table 4.1 priors, and prints
per parameter: how many of the printed 95 % intervals hold the truth (goal: at least
90 %), the mean and spread of the relative error (the bias), and the error in units
of the interval's half-width.

    python benchmarks/bench_identify_coverage.py [--arms 20] [--quick] [--workers 2] [--json FILE]

``--lugre``: the same arms with LuGre friction (the Stribeck curve as its steady state,
sigma0 drawn log-uniform in 4e3..2e4 Nm/rad), the breakaway and presliding experiments:
Fs (from the LuGre onset model where the arm creeps), the identified sigma0 (from the
presliding experiment, else the ramps' creep) and the presliding experiment's own
sigma0 (``sine.sigma0_nm_rad``). Where sigma0 is only bounded, the arm counts as
covered when the printed lower bound is below the truth, and is counted.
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
    out: dict[str, Any] = {
        "wall_s": time.perf_counter() - t0, "rows": {},
        "onset_model": rep["breakaway"]["onset_model"], "sigma0_source": rep.get("sigma0_source"),
    }  # fmt: skip
    for d, params in true_params(truth).items():
        fit = rep["friction_fit"][d]
        for k in PARAMS:
            out["rows"][f"{d}.{k}"] = (rep["model"][d][k], fit["ci95"][k], params[k])
    inert = rep["inertia"]
    out["rows"]["inertia_kgm2"] = (
        rep["model"]["inertia_kgm2"], inert["inertia_ci95"], truth.model.inertia_kgm2
    )  # fmt: skip
    return out


def identify_lugre_arm(overrides: list[str], quick: bool) -> dict[str, Any]:
    """One LuGre arm, breakaway and presliding: Fs per direction and sigma0 (docstring)."""
    from rt_ctrl.app import make_driver
    from rt_ctrl.app.identify import identify
    from rt_ctrl.config import load_config
    from rt_ctrl.identify.plan import Plan, quick_plan

    prior = load_config(None)
    truth = load_config(None, overrides)
    t0 = time.perf_counter()
    rep = identify(
        prior, quick_plan() if quick else Plan(), None, ["breakaway", "presliding"],
        driver_factory=lambda _c: make_driver(truth),
    ).report  # fmt: skip
    out: dict[str, Any] = {
        "wall_s": time.perf_counter() - t0, "rows": {}, "bounded": {},
        "onset_model": rep["breakaway"]["onset_model"], "sigma0_source": rep.get("sigma0_source"),
    }  # fmt: skip
    for d, params in true_params(truth).items():
        fs = rep["breakaway"][d]
        ci = 1.96 * fs["se_nm"]  # the onset model's error is in se_nm
        out["rows"][f"{d}.fs_nm"] = (rep["model"][d]["fs_nm"], ci, params["fs_nm"])
    true_s0 = truth.model.dynamic.sigma0_nm_rad
    src = rep.get("sigma0_source")
    sine, ramps = rep.get("presliding_experiment") or {}, rep.get("presliding") or {}
    chosen = sine if src == "presliding" else ramps if src == "breakaway" else (sine or ramps)
    fits = {"dynamic.sigma0_nm_rad": chosen, "sine.sigma0_nm_rad": sine}
    for key, fit in fits.items():
        if fit.get("sigma0_nm_rad") is not None:
            out["rows"][key] = (fit["sigma0_nm_rad"], fit["sigma0_ci95"], true_s0)
        else:  # only a lower bound: covered when it is below the truth
            lower = fit.get("sigma0_lower_nm_rad") or 0.0
            out["rows"][key] = (true_s0, 0.0 if lower <= true_s0 else -1.0, true_s0)
            out["bounded"][key] = 1
    return out


def lugre_arms(n: int, seed: int) -> list[list[str]]:
    import numpy as np

    rng = np.random.default_rng(seed + 1)
    return [
        [*arm, "plant.friction_law=lugre",
         f"model.dynamic.sigma0_nm_rad={float(np.exp(rng.uniform(np.log(4e3), np.log(2e4)))):.6g}"]
        for arm in coverage_arms(n, seed)
    ]  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arms", type=int, default=20)
    ap.add_argument("--quick", action="store_true", help="the short plan of the tests")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument("--json", metavar="FILE", help="write every arm's rows as JSON")
    ap.add_argument("--lugre", action="store_true", help="LuGre arms, breakaway: Fs, sigma0")
    a = ap.parse_args()
    arms = lugre_arms(a.arms, a.seed) if a.lugre else coverage_arms(a.arms, a.seed)
    one = identify_lugre_arm if a.lugre else identify_arm
    t0 = time.perf_counter()
    with concurrent.futures.ProcessPoolExecutor(a.workers) as pool:
        results = list(pool.map(one, arms, [a.quick] * len(arms)))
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
        hit = sum(ci >= 0.0 and abs(got - true) <= ci for got, ci, true in rows)
        rel = [100.0 * (got / true - 1.0) for got, _, true in rows]
        ratio = [abs(got - true) / ci if ci > 0.0 else float("inf") for got, ci, true in rows]
        width = [100.0 * ci / true for _, ci, true in rows]
        worst = min(worst, hit / len(rows))
        print(
            f"  {key:22s} {hit:4d}/{len(rows):<4d} {statistics.mean(rel):+8.3f} "
            f"{statistics.stdev(rel):7.3f} {statistics.median(ratio):9.2f} "
            f"{statistics.median(width):7.3f}"
        )
    print("  (bias: mean relative error; |err|/ci: median error over the 95 % half-width;")
    print(f"   ci %: median half-width) lowest coverage {100 * worst:.0f} % (goal >= 90 %)")
    if not a.lugre:  # a static law's arm has no presliding: sigma0 must not be reported
        n = sum(r["sigma0_source"] is not None for r in results)
        m = sum(r["onset_model"] != "stribeck" for r in results)
        print(
            f"  sigma0 reported as determined on {n} arms, the LuGre onset model on {m} (0: right)"
        )
    if a.lugre:
        for key in ("dynamic.sigma0_nm_rad", "sine.sigma0_nm_rad"):
            n = sum(r["bounded"].get(key, 0) for r in results)
            print(
                f"  {key}: only bounded below on {n} arms (covered if the bound is below the truth)"
            )
        src = [r["sigma0_source"] or "none" for r in results]
        print(
            "  sigma0 from: "
            + ", ".join(f"{s} {src.count(s)}" for s in sorted(set(src)))
            + "; onset model: "
            + ", ".join(
                f"{m} {sum(r['onset_model'] == m for r in results)}"
                for m in sorted({r["onset_model"] for r in results})
            )
        )
    if a.json:
        Path(a.json).write_text(json.dumps({"arms": arms, "results": results}, indent=1))


if __name__ == "__main__":
    main()
