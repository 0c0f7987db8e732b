"""``rt-ctrl analyze sweep`` and ``bifurcation``: the set and the simulated loop against a gain."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from rt_ctrl.analysis.equilibrium import ClosedLoopParams, equilibrium_set
from rt_ctrl.cli.analyze_common import (
    EXIT_CHECK,
    EXIT_OK,
    PARAM_KEYS,
    analysis_config,
    analysis_params,
    check_value,
    choose_method,
    config_gains,
    finite,
    firmware_run,
    fmt,
    gains_of,
    no_firmware_at_zero_gain,
    simulate_cases,
    sweep_values,
    to_counts,
    verdict_gain,
    write_csv,
)
from rt_ctrl.cli.progress import ProgressBar
from rt_ctrl.config import Config, apply_overrides
from rt_ctrl.config.checks import check_memory_ticks
from rt_ctrl.errors import ConfigError, LawError
from rt_ctrl.runtime.summary import to_json
from rt_ctrl.simulation import continuous as cl

#: simulated time of each case of ``sweep --simulate`` (the simulators' default 20 s
#: transient and 60 s record) [s]
SWEEP_SIM_S = 80.0

#: Simulations smaller than this (cases x simulated seconds / step) get no progress bar.
PROGRESS_MIN_WORK = 2e6
#: ... and for the event-driven reference (cases x simulated seconds; about 1 s of wall)
PROGRESS_MIN_EXACT_S = 20.0


class _NoProgress:
    """Stands in for a :class:`ProgressBar` when none is shown: the library gets None."""

    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> None:
        return None


def simulation_progress(
    method: str, n_cases: int, time_s: float, step_s: float, show: bool
) -> ProgressBar | _NoProgress:
    """The bar of a simulation of ``n_cases`` over ``time_s`` each (steps, or cases for exact).

    ``show`` False, or less work than :data:`PROGRESS_MIN_WORK` (exact:
    :data:`PROGRESS_MIN_EXACT_S`): no bar and no line.
    """
    if method in ("exact", "law"):  # case by case
        if not show or n_cases * time_s < PROGRESS_MIN_EXACT_S:
            return _NoProgress()
        what = "exact loop" if method == "exact" else "law loop"
        return ProgressBar(f"{what}: {n_cases} cases", n_cases, "case")
    if not show or n_cases * time_s / step_s <= PROGRESS_MIN_WORK:
        return _NoProgress()
    # the fixed-step simulator steps all cases at once: its unit is the time step
    # (the simulator reports its own total, which this only anticipates)
    return ProgressBar(f"simulating {n_cases} cases", round(time_s / step_s), "step")


# --------------------------------------------------------------------------- sweep


def sweep_rows(p: ClosedLoopParams, param: str, values: np.ndarray, cfg: Config) -> list[dict]:
    """Equilibrium-set extremes against one parameter, with and without compensation."""
    rows = []
    for value in values:
        q = p.with_gains(**{param: float(value)})
        eq = equilibrium_set(q)
        eq0 = equilibrium_set(q.with_gains(r=0.0))
        lo, inner_neg = eq.x1_interval_rad(eq.positive)
        inner_pos, hi = eq.x1_interval_rad(eq.negative)
        lo0 = eq0.x1_interval_rad(eq0.positive)[0]
        hi0 = eq0.x1_interval_rad(eq0.negative)[1]
        rows.append(
            {
                "value": float(value),
                "x1_min_rad": lo,
                "x1_max_rad": hi,
                "x1_inner_neg_rad": inner_neg,
                "x1_inner_pos_rad": inner_pos,
                "max_abs_x1_rad": eq.max_abs_x1_rad,
                "max_abs_x1_counts": to_counts(cfg, eq.max_abs_x1_rad),
                "x1_min_nocomp_rad": lo0,
                "x1_max_nocomp_rad": hi0,
                "max_abs_x1_nocomp_rad": eq0.max_abs_x1_rad,
            }
        )
    return rows


def add_simulated(
    rows: list[dict],
    p: ClosedLoopParams,
    param: str,
    values: np.ndarray,
    method: str,
    progress: Callable[[int, int], None] | None = None,
) -> None:
    """Add what the simulated loop does at each value (from 0.5, -0.5, 0.05 rad) to ``rows``."""
    q0 = np.array([0.5, -0.5, 0.05])
    res = simulate_cases(
        method,
        p,
        cl.DEFAULT_STEP_S,
        **{param: values[:, None]},
        q0_rad=q0[None, :],
        progress=progress,
    )
    labels = cl.classify(res)
    summ = cl.summarize_cases(res, labels)
    for i, row in enumerate(rows):
        row["sim_method"] = method
        row["sim_label"] = str(summ.label[i])
        row["sim_amplitude_rad"] = float(summ.amplitude_rad[i])
        row["sim_rest_min_rad"] = finite(float(summ.rest_min_rad[i]))
        row["sim_rest_max_rad"] = finite(float(summ.rest_max_rad[i]))


def cmd_sweep(args: argparse.Namespace) -> int:
    cfg = analysis_config(args)
    values = sweep_values(args)
    for v in (values[0], values[-1]):
        check_value(cfg, args.param, v)
    p = analysis_params(cfg, args, "sweep")
    if args.method == "law":
        raise LawError("--method law: sweep is the equilibrium set's theory; bifurcation runs laws")
    if p.kp <= 0.0 and args.param != "kp":
        raise ConfigError("--kp", "controller.kp", "the equilibrium set needs kp > 0")
    rows = sweep_rows(p, args.param, values, cfg)
    if args.simulate:
        n_cases, step = 3 * len(values), cl.DEFAULT_STEP_S
        show = not args.no_progress
        method = args.method or "moreau"
        with simulation_progress(method, n_cases, SWEEP_SIM_S, step, show) as bar:
            add_simulated(rows, p, args.param, values, method, bar)
    if args.csv:
        write_csv(args.csv, rows)
    if args.png:
        from rt_ctrl.cli.analyze_plot import plot_sweep

        lc = verdict_gain(cfg)[1] if args.param == "L" else None
        plot_sweep(rows, args.param, gains_of(p), args.png, critical_gain=lc)
    if args.json:
        print(
            to_json(
                {
                    "param": args.param,
                    "params": gains_of(p),
                    "counts_per_rev": cfg.encoder.counts_per_rev,
                    "rows": rows,
                }
            )
        )
        return EXIT_OK
    print(
        f"equilibrium set against {args.param} (others: "
        + ", ".join(f"{k} {v:g}" for k, v in gains_of(p).items() if k != args.param)
        + ")"
    )
    sim = (
        f"  | simulated ({args.method or 'moreau'}): behaviour, rest min/max or max|x1|"
        if args.simulate
        else ""
    )
    print(
        f"{args.param:>9s} {'x1 min [rad]':>13s} {'x1 max [rad]':>13s} {'max|x1| [c]':>12s}"
        f" {'no comp: min':>13s} {'max':>10s}" + sim
    )
    for r in rows:
        line = (
            f"{r['value']:9.4g} {r['x1_min_rad']:13.5g} {r['x1_max_rad']:13.5g} "
            f"{r['max_abs_x1_counts']:12.1f} {r['x1_min_nocomp_rad']:13.5g} "
            f"{r['x1_max_nocomp_rad']:10.5g}"
        )
        if args.simulate:
            lab = r["sim_label"]
            if lab in (cl.ORIGIN, cl.EQUILIBRIUM_SET):
                tail = f"{fmt(r['sim_rest_min_rad'], '.5g')} / {fmt(r['sim_rest_max_rad'], '.5g')}"
            else:
                tail = f"{r['sim_amplitude_rad']:.5g}"
            line += f"  | {lab:>15s} {tail}"
        print(line)
    return EXIT_OK


# --------------------------------------------------------------------------- bifurcation


def cmd_bifurcation(args: argparse.Namespace) -> int:
    L_default = () if args.L is not None else ("controller.L=73.5",)
    if args.L is None and any(o.split("=")[0].strip() == "controller.L" for o in args.overrides):
        L_default = ()
    cfg = analysis_config(args, L_default)
    if args.firmware:  # refuse a firmware run the log cannot hold now, not after the simulation
        try:
            long = apply_overrides(cfg, [f"loop.duration_s={args.transient + args.record!r}"])
            check_memory_ticks(long, "--firmware")  # the firmware runs keep their ticks
        except ConfigError as exc:
            raise ConfigError("--firmware", "--transient + --record", exc.problem) from None
    values = sweep_values(args)
    for v in (values[0], values[-1]):
        check_value(cfg, args.param, v)
    method = choose_method(cfg, args.method, "moreau")
    theory = method != "law"
    p = analysis_params(cfg, args, "bifurcation") if theory else None
    if args.firmware and p is not None:
        no_firmware_at_zero_gain(p)
    q0 = np.array(args.q0 if args.q0 else [0.5, -0.5, 0.05], dtype=float)
    if args.step <= 0.0 or args.transient < 0.0 or args.record <= 0.0:
        raise ConfigError("--step/--transient/--record", "time", "expected step > 0, record > 0")
    if p is not None:
        h_max = p.plant.max_unique_step_s(p.inertia_kgm2)
        if args.step >= h_max:
            raise ConfigError("--step", "step", f"expected a step below {h_max:.4g} s (uniqueness)")
    n_cases, time_s = len(values) * len(q0), args.transient + args.record
    t0 = time.perf_counter()
    with simulation_progress(method, n_cases, time_s, args.step, not args.no_progress) as bar:
        if p is not None:
            res = simulate_cases(
                method,
                p,
                args.step,
                **{args.param: values[:, None]},
                q0_rad=q0[None, :],
                transient_s=args.transient,
                record_s=args.record,
                progress=bar,
                workers=args.workers,
            )
        else:
            res = _law_cases(cfg, args, values, q0, bar)
    wall = time.perf_counter() - t0
    gains = gains_of(p) if p is not None else config_gains(cfg)
    labels = cl.classify(res)
    summ = cl.summarize_cases(res, labels)
    rows: list[dict[str, Any]] = []
    fw_bar = (
        ProgressBar(f"firmware runs of {args.transient + args.record:g} s", len(values), "run")
        if args.firmware and not args.no_progress
        else _NoProgress()
    )
    with fw_bar:
        for i, value in enumerate(values):
            lo: float | None = None
            hi: float | None = None
            rest_ok: bool | None = None  # the theory's check, where it covers the law
            if p is not None:
                eq = equilibrium_set(p.with_gains(**{args.param: float(value)}))
                lo = eq.x1_interval_rad(eq.positive)[0]
                hi = eq.x1_interval_rad(eq.negative)[1]
                rest_ok = all(
                    eq.contains_x1(float(x), 1e-9 + 1e-6 * abs(float(x)))
                    for x, lab in zip(np.ravel(res.q_rad[i]), labels[i], strict=True)
                    if lab in (cl.ORIGIN, cl.EQUILIBRIUM_SET)
                )
            amp = float(summ.amplitude_rad[i])
            row = {
                "value": float(value),
                "label": str(summ.label[i]),
                "amplitude_rad": amp,
                "amplitude_counts": to_counts(cfg, amp),
                "period_s": finite(float(summ.period_s[i])),
                "stick_fraction": finite(float(summ.stick_fraction[i])),
                "rest_min_rad": finite(float(summ.rest_min_rad[i])),
                "rest_max_rad": finite(float(summ.rest_max_rad[i])),
                "n_cycling": int(summ.n_cycling[i]),
                "n_rest": int(summ.n_rest[i]),
                "set_x1_min_rad": lo,
                "set_x1_max_rad": hi,
                "rest_in_set": rest_ok,
            }
            if args.firmware:
                key = PARAM_KEYS[args.param]
                c = apply_overrides(
                    cfg, [f"{key}={float(value)!r}", f"plant.q0_rad={float(q0[0])!r}"]
                )
                row["firmware"] = firmware_run(c, args.transient + args.record, args.transient)
                if isinstance(fw_bar, ProgressBar):
                    fw_bar(i + 1)
            rows.append(row)
    if args.csv:
        write_csv(args.csv, rows)
    if args.png:
        from rt_ctrl.cli.analyze_plot import plot_bifurcation

        plot_bifurcation(rows, args.param, gains, args.png)
    bad = any(r["rest_in_set"] is False for r in rows)
    out = {
        "param": args.param,
        "method": method,
        "control_law": cfg.controller.law,
        "params": gains,
        "step_s": finite(res.step_s),
        "transient_s": res.transient_s,
        "record_s": res.record_s,
        "q0_rad": q0.tolist(),
        "rows": rows,
        "wall_s": wall,
    }
    if args.json:
        print(to_json(out))
        return EXIT_CHECK if bad else EXIT_OK
    how = {
        "moreau": f"continuous loop, step {res.step_s:g} s",
        "exact": "continuous loop, event-driven reference",
        "law": f"the law {cfg.controller.law} stepped at {res.step_s:g} s on the exact plant "
        "(the theory does not cover it: no set columns)",
    }[method]
    print(
        f"bifurcation in {args.param} (others: "
        + ", ".join(f"{k} {v:g}" for k, v in gains.items() if k != args.param)
        + f"); {how}, "
        + f"{res.transient_s:g} s transient "
        f"discarded, {res.record_s:g} s recorded, starts q0 = "
        + ", ".join(f"{x:g}" for x in q0)
        + f" rad; {wall:.1f} s wall"
    )
    head = (
        f"{args.param:>8s} {'behaviour':>16s} {'max|x1| [rad]':>14s} {'period [s]':>10s} "
        f"{'stick':>6s} {'set: x1 min':>12s} {'max':>9s}"
    )
    if args.firmware:
        head += f"  | {'firmware':>16s} {'max|x1| [rad]':>14s} {'period':>8s}"
    print(head)
    for r in rows:
        line = (
            f"{r['value']:8.4g} {r['label']:>16s} {r['amplitude_rad']:14.5g} "
            f"{fmt(r['period_s'], '.4g'):>10s} {fmt(r['stick_fraction'], '.3f'):>6s} "
            f"{fmt(r['set_x1_min_rad'], '.5g'):>12s} {fmt(r['set_x1_max_rad'], '.5g'):>9s}"
        )
        if args.firmware:
            f = r["firmware"]
            line += (
                f"  | {f['label']:>16s} {f['amplitude_rad']:14.5g} {fmt(f['period_s'], '.4g'):>8s}"
            )
        print(line)
    if bad:
        print("check failed: a simulated rest point lies outside the computed set", file=sys.stderr)
    return EXIT_CHECK if bad else EXIT_OK


def _law_cases(
    cfg: Config,
    args: argparse.Namespace,
    values: np.ndarray,
    q0: np.ndarray,
    progress: Callable[[int, int], None] | None,
) -> Any:
    """The bifurcation's cases (values x starts) for a law the theory does not cover."""
    from rt_ctrl.simulation import law_loop

    key = PARAM_KEYS[args.param]
    cfgs = [
        apply_overrides(cfg, [f"{key}={float(v)!r}", f"plant.q0_rad={float(x)!r}"])
        for v in values
        for x in q0
    ]
    res = law_loop.simulate(
        cfgs, transient_s=args.transient, record_s=args.record, step_s=args.step,
        workers=args.workers, progress=progress,
    )  # fmt: skip
    for name in law_loop.CASE_FIELDS:
        setattr(res, name, getattr(res, name).reshape(len(values), len(q0)))
    return res
