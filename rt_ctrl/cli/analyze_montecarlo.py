"""``rt-ctrl analyze montecarlo``: the run's metrics over perturbed plants, per control law."""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

from rt_ctrl.app import montecarlo as mc
from rt_ctrl.cli.analyze_common import EXIT_OK, analysis_config, common_args
from rt_ctrl.cli.progress import ProgressBar, progress_arg
from rt_ctrl.record.csv_table import write_records
from rt_ctrl.runtime.summary import to_json
from rt_ctrl.simulation.executor import make_executor

JSON_KEYS = (
    "n, seed, duration_s, transient_s, vary[{key, dist, args}], laws[], executor, "
    "summary{LAW: {classes{CLASS: share}, faults, final_error_counts, max_error_counts, "
    "stick_fraction: {mean, p5, median, p95, max, missing}}}, samples[{overrides[], LAW: "
    "{label, final_error_counts, max_error_counts, stick_fraction, fault}}], wall_s; with "
    "--scorecard also summary{LAW: {hunting (share), steady_error_counts, settling_time_s, "
    "rest_torque_nm, tracking_rms_rad, hunting_ptp_rad, reversal_spike_rad, peak_torque_nm, "
    "energy_nm2s: {...}}} and those keys and hunting in each sample"
)


def cmd_montecarlo(args: argparse.Namespace) -> int:
    cfg = analysis_config(args)
    varies = [mc.parse_vary(v) for v in args.vary or []]
    laws = [w.strip() for part in args.laws or [] for w in part.split(",") if w.strip()]
    ex = make_executor(args.workers, args.scheduler)
    t0 = time.perf_counter()
    try:
        show = not args.no_progress and args.n * args.duration * max(1, len(laws)) >= 200.0
        bar = ProgressBar(f"montecarlo: {args.n} samples", args.n, "sample") if show else None
        try:
            res = mc.montecarlo(
                cfg, args.n, varies, laws=laws or None, seed=args.seed,
                duration_s=args.duration, transient_s=args.transient, executor=ex,
                progress=bar, scorecard=args.scorecard,
            )  # fmt: skip
        finally:
            if bar is not None:
                bar.close()
    finally:
        ex.close()
    wall = time.perf_counter() - t0
    summary = res.summary()
    samples: list[dict[str, Any]] = [
        {"overrides": o, **{law: res.results[law][i] for law in res.laws}}
        for i, o in enumerate(res.overrides)
    ]
    if args.csv:
        rows = [
            {"sample": i, "law": law, **res.results[law][i],
             **{o.split("=", 1)[0]: o.split("=", 1)[1] for o in res.overrides[i]}}
            for i in range(res.n) for law in res.laws
        ]  # fmt: skip
        write_records(args.csv, rows, "--csv")
    if args.json:
        out: dict[str, Any] = {
            "n": res.n, "seed": res.seed, "duration_s": res.duration_s,
            "transient_s": res.transient_s,
            "vary": [{"key": v.key, "dist": v.dist, "args": list(v.args)} for v in res.varies],
            "laws": list(res.laws), "executor": ex.name, "summary": summary,
            "samples": samples, "wall_s": wall,
        }  # fmt: skip
        print(to_json(out))
        return EXIT_OK
    print(
        f"monte carlo: {res.n} samples (seed {res.seed}), {res.duration_s:g} s each, judged "
        f"after {res.transient_s:g} s, on {ex.name}: {wall:.1f} s"
    )
    for v in res.varies:
        print(f"  {v.key} ~ {v.dist}({', '.join(v.args)})")
    for law, s in summary.items():
        cls = ", ".join(f"{c} {100.0 * f:.1f} %" for c, f in s["classes"].items())
        hunt = f"; hunting {100.0 * s['hunting']:.1f} %" if "hunting" in s else ""
        print(f"{law}: {cls}; faults {s['faults']}{hunt}")
        print(f"  {'metric':20s} {'mean':>9s} {'p5':>9s} {'median':>9s} {'p95':>9s} {'max':>9s}"
              "  missing")  # fmt: skip
        for m in res.metrics():
            d = s[m]
            cells = " ".join("     null" if d[k] is None else f"{d[k]:9.4g}"
                             for k in ("mean", "p5", "median", "p95", "max"))  # fmt: skip
            print(f"  {m:20s} {cells}  {d['missing']:7d}")
    if args.csv:
        print(f"samples: {args.csv}")
    return EXIT_OK


def register(s: argparse._SubParsersAction, fmt: Any) -> None:
    p = s.add_parser(
        "montecarlo",
        help="the run's metrics over perturbed plants, per control law (robustness)",
        formatter_class=fmt,
        description=(
            "Draw --n samples of the --vary keys (friction scale, asymmetry, inertia, noise\n"
            "seed, q0, any config key), run the firmware against the virtual rig on each\n"
            "with every law of --laws, and print per law the share of each class (origin,\n"
            "equilibrium_set, limit_cycle, decaying, fault) and the distribution (mean, 5 %,\n"
            "median, 95 %, max) of the final error and the largest error over the judged\n"
            "window's second half [counts] and the sticking fraction.\n"
            "Sample i draws from its own stream (numpy default_rng([seed, i])), so the\n"
            "results do not depend on --workers or --scheduler. pd_fc runs batched (the\n"
            "counts of rt-ctrl run); other laws one by one in the scalar loop.\n"
            "DIST: " + "; ".join(mc.DISTS.values()) + "."
        ),
        epilog="JSON keys: " + JSON_KEYS + "\nexit status: 0; 2 bad usage or config.",
    )
    common_args(p)
    p.add_argument("--n", type=int, default=100, metavar="N", help="samples (default 100)")
    p.add_argument("--vary", action="append", metavar="KEY=DIST",
                   help="a key and its distribution, e.g. plant.friction_scale=uniform(0.8,1.2) "
                   "(repeatable)")  # fmt: skip
    p.add_argument(
        "--laws",
        action="append",
        metavar="LAW[,LAW...]",
        help="control laws to compare (default: the configured controller.law)",
    )
    p.add_argument("--seed", type=int, default=0, help="the study's seed (default 0)")
    p.add_argument("--duration", type=float, default=20.0, metavar="S",
                   help="simulated time of each run [s] (default 20)")  # fmt: skip
    p.add_argument("--transient", type=float, metavar="S",
                   help="judged after this [s] (default: half the duration)")  # fmt: skip
    p.add_argument("--scorecard", action="store_true",
                   help="every run in the scalar loop, with the scorecard's metrics (steady "
                   "error, settling, rest torque, tracking RMS, hunting, reversal spike, peak "
                   "torque, energy)")  # fmt: skip
    p.add_argument("--csv", metavar="FILE", help="one row per sample and law")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="N",
                   help="local processes (default: all cpus; 1: in process)")  # fmt: skip
    p.add_argument(
        "--scheduler",
        metavar="tcp://HOST:PORT",
        help="run the samples on a Dask cluster (the extra 'cluster'; docs/scale.md)",
    )
    progress_arg(p)
    p.set_defaults(func=cmd_montecarlo)
