"""Agreement of the Moreau closed loop with the event-driven reference.

The ensemble of the issue: L in {40, 60, 70, 73.5, 80}, r in {0.8, 0.9, 0.99, 1,
1.01, 1.1}, each from six starts (three at rest with qhat = 0, two perturbed
copies of the first, one moving), 20 s transient + 60 s recorded. For every
(L, r) it prints the outcome classes of both simulators and the worst relative
differences of rest points, cycle amplitudes (max |x1|) and periods against the
targets (0.5 %, 0.1 %, 0.5 %). The reference itself is run at two tolerances
(``--rtol`` and 100x tighter) and its own spread is printed the same way.

    python benchmarks/bench_agreement.py [--step 1.25e-3] [--workers 2] [--rtol 1e-10]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from rt_ctrl.analysis.behaviour import classify
from rt_ctrl.analysis.equilibrium import ClosedLoopParams
from rt_ctrl.config import Config
from rt_ctrl.simulation import continuous as cl
from rt_ctrl.simulation import exact as el

L_VALUES = np.array([40.0, 60.0, 70.0, 73.5, 80.0])
R_VALUES = np.array([0.8, 0.9, 0.99, 1.0, 1.01, 1.1])
#: (q0 [rad], v0 [rad/s], qhat0 [rad/s])
STARTS = np.array(
    [
        (0.5, 0.0, 0.0),
        (-0.5, 0.0, 0.0),
        (0.05, 0.0, 0.0),
        (0.5005, 0.0, 0.0),
        (0.5, 0.0, 1e-3),
        (0.3, 0.5, 0.5),
    ]
)
TARGETS = {"rest": 5e-3, "amp": 1e-3, "period": 5e-3}


def run(sim, p, args, **kw):
    t0 = time.perf_counter()
    res = sim(
        p,
        L=L_VALUES[:, None, None],
        r=R_VALUES[None, :, None],
        q0_rad=STARTS[None, None, :, 0],
        v0_rad_s=STARTS[None, None, :, 1],
        qhat0_rad_s=STARTS[None, None, :, 2],
        transient_s=args.transient,
        record_s=args.record,
        **kw,
    )
    return res, time.perf_counter() - t0


def compare(a, b, la, lb, name_a: str, name_b: str) -> dict:
    """Per (L, r): class agreement and worst relative differences of a against b."""
    same = la == lb
    rest = same & (lb == cl.EQUILIBRIUM_SET)
    cyc = same & (lb == cl.LIMIT_CYCLE)
    with np.errstate(invalid="ignore", divide="ignore"):
        d_rest = np.where(rest, np.abs(a.q_rad / b.q_rad - 1.0), np.nan)
        d_amp = np.where(cyc, np.abs(a.amplitude_rad / b.amplitude_rad - 1.0), np.nan)
        d_per = np.where(cyc, np.abs(a.period_s / b.period_s - 1.0), np.nan)
    out = {"same": same, "d_rest": d_rest, "d_amp": d_amp, "d_per": d_per}
    print(
        f"\n{name_a} against {name_b}: classes (o origin, e rest in the set, c cycle, "
        f"d decaying; one letter per start), worst relative differences [%]"
    )
    print(f"{'L':>5s} {'r':>5s}  {name_b:>8s} {name_a:>8s} {'rest':>8s} {'amp':>8s} {'period':>8s}")
    short = {cl.ORIGIN: "o", cl.EQUILIBRIUM_SET: "e", cl.LIMIT_CYCLE: "c", cl.DECAYING: "d"}

    def worst(x):
        return "-" if np.all(np.isnan(x)) else f"{100 * np.nanmax(x):.2g}"

    for i, L in enumerate(L_VALUES):
        for j, r in enumerate(R_VALUES):
            cb = "".join(short[x] for x in lb[i, j])
            ca = "".join(short[x] for x in la[i, j])
            flag = "" if same[i, j].all() else "  <- class differs"
            print(
                f"{L:5g} {r:5g}  {cb:>8s} {ca:>8s} {worst(d_rest[i, j]):>8s} "
                f"{worst(d_amp[i, j]):>8s} {worst(d_per[i, j]):>8s}{flag}"
            )
    return out


def summary(out: dict, label: str) -> None:
    r1 = np.broadcast_to((R_VALUES == 1.0)[None, :, None], out["same"].shape)
    n = out["same"].size
    print(f"\n{label}:")
    print(
        f"  same class: {int(out['same'].sum())} of {n} cases; "
        f"excluding r = 1: {int(out['same'][~r1].sum())} of {int((~r1).sum())}"
    )
    for key, name in (("d_rest", "rest"), ("d_amp", "amp"), ("d_per", "period")):
        x = out[key][~r1]
        if np.all(np.isnan(x)):
            continue
        over = int(np.sum(x > TARGETS[name]))
        print(
            f"  {name:6s} (r != 1): median {100 * np.nanmedian(x):.2g} %, max "
            f"{100 * np.nanmax(x):.2g} %, {over} of {int(np.sum(~np.isnan(x)))} over the "
            f"target {100 * TARGETS[name]:g} %"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--step", type=float, default=cl.DEFAULT_STEP_S)
    ap.add_argument("--rtol", type=float, default=el.RTOL)
    ap.add_argument("--transient", type=float, default=20.0)
    ap.add_argument("--record", type=float, default=60.0)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    p = ClosedLoopParams.from_config(Config())
    n = L_VALUES.size * R_VALUES.size * len(STARTS)
    print(
        f"ensemble: {L_VALUES.size} L x {R_VALUES.size} r x {len(STARTS)} starts = {n} cases, "
        f"{args.transient:g} s transient + {args.record:g} s recorded"
    )
    ex, t_ex = run(
        el.simulate, p, args, rtol=args.rtol, atol=args.rtol * 1e-3, workers=args.workers
    )
    print(
        f"exact (rtol {args.rtol:g}, atol {args.rtol * 1e-3:g}): {t_ex:.1f} s wall, "
        f"{args.workers} processes"
    )
    tight = args.rtol * 1e-2
    ex2, t_ex2 = run(el.simulate, p, args, rtol=tight, atol=tight * 1e-3, workers=args.workers)
    print(f"exact (rtol {tight:g}, atol {tight * 1e-3:g}): {t_ex2:.1f} s wall")
    mo, t_mo = run(cl.simulate, p, args, step_s=args.step, workers=args.workers)
    print(f"moreau (step {args.step:g} s): {t_mo:.1f} s wall, {args.workers} processes")
    le, le2, lm = classify(ex), classify(ex2), classify(mo)
    conv = compare(ex, ex2, le, le2, "rtol", "rtol/100")
    agree = compare(mo, ex, lm, le, "moreau", "exact")
    summary(conv, f"reference, rtol {args.rtol:g} against rtol {tight:g}")
    summary(agree, f"moreau (step {args.step:g} s) against the reference (rtol {args.rtol:g})")


if __name__ == "__main__":
    main()
