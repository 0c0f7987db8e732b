"""``rt-ctrl analyze simulate``: one continuous closed loop, its phases and a plot."""

from __future__ import annotations

import argparse
import math
from typing import Any

import numpy as np

from rt_ctrl.analysis.behaviour import classify, window_stats
from rt_ctrl.cli.analyze_common import (
    EXIT_OK,
    METHODS,
    analysis_config,
    analysis_params,
    choose_method,
    common_args,
    config_gains,
    gains_of,
    to_counts,
)
from rt_ctrl.config import Config, apply_overrides
from rt_ctrl.errors import ConfigError
from rt_ctrl.record.csv_table import write_columns
from rt_ctrl.runtime.summary import to_json
from rt_ctrl.simulation import continuous as cl

JSON_KEYS = (
    "method, params, q0_rad, v0_rad_s, qhat0_rad_s, duration_s, final{q_rad, v_rad_s, "
    "qhat_rad_s, counts, error_rad, error_counts (q_ref - q)}, label (over the second half), "
    "at_rest_since_s, stick_intervals_s, "
    "events{stops, breakaways, reversals, comp_switches, grazes, near_grazes} (exact only), "
    "step_s (moreau only)"
)

COLUMNS = ("t", "q", "v", "qhat", "u_c", "u_fc", "stuck")


def _intervals(t: np.ndarray, stuck: np.ndarray) -> list[tuple[float, float]]:
    """[t0, t1] runs of samples at rest (for the moreau trajectory)."""
    out: list[tuple[float, float]] = []
    edges = np.diff(np.concatenate([[0], stuck.astype(int), [0]]))
    for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1, strict=True):
        out.append((float(t[a]), float(t[b])))
    return out


def run_law(args: argparse.Namespace, cfg: Config) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """``--method law``: the control law stepped at ``--step`` against the exact plant."""
    from rt_ctrl.simulation import law_loop

    step = args.step if args.step_given else law_loop.DEFAULT_STEP_S
    if args.qhat0 != 0.0:
        raise ConfigError("--qhat0", "qhat0", "--method law starts the law at rest (qhat0 0)")
    c = apply_overrides(cfg, [f"plant.q0_rad={args.q0!r}", f"plant.v0_rad_s={args.v0!r}"])
    tr = law_loop.trajectory(c, args.duration, step)
    stick = _intervals(tr["t_s"], tr["stuck"])
    x1 = tr["q_rad"] - tr["q_ref_rad"]
    stats = window_stats(tr["t_s"], x1, tr["stuck"], 0.5 * args.duration)
    q, v = float(tr["q_rad"][-1]), float(tr["v_rad_s"][-1])
    err = float(tr["q_ref_rad"][-1]) - q
    out: dict[str, Any] = {
        "method": "law",
        "control_law": cfg.controller.law,
        "plant_friction_law": cfg.plant.friction_law,
        "params": config_gains(cfg),
        "q0_rad": args.q0,
        "v0_rad_s": args.v0,
        "qhat0_rad_s": 0.0,
        "duration_s": args.duration,
        "step_s": step,
        "label": str(classify(stats)[()]),
        "final": {
            "q_rad": q,
            "v_rad_s": v,
            "qhat_rad_s": float(tr["qhat_rad_s"][-1]) if "qhat_rad_s" in tr else None,
            "counts": to_counts(cfg, q),
            "error_rad": err,
            "error_counts": to_counts(cfg, err),
        },
        "at_rest_since_s": stick[-1][0] if stick and stick[-1][1] == tr["t_s"][-1] else None,
        "stick_intervals_s": stick,
    }
    return out, tr


def run_simulation(args: argparse.Namespace) -> tuple[dict[str, Any], Any]:
    """The run of ``args``: (summary dict, samples: :data:`COLUMNS`, or the law loop's
    named columns for ``--method law``)."""
    cfg = analysis_config(args)
    if not (args.duration > 0.0 and math.isfinite(args.duration)):
        raise ConfigError("--duration", "duration", f"expected a time > 0, got {args.duration}")
    if not (args.sample > 0.0 and math.isfinite(args.sample)):
        raise ConfigError("--sample", "sample", f"expected a time > 0, got {args.sample}")
    args.method = choose_method(cfg, args.method, "exact")
    args.step_given = args.step is not None
    if args.method == "law":
        return run_law(args, cfg)
    p = analysis_params(cfg, args, "simulate")
    out: dict[str, Any] = {
        "method": args.method,
        "control_law": cfg.controller.law,
        "plant_friction_law": cfg.plant.friction_law,
        "params": gains_of(p),
        "q0_rad": args.q0,
        "v0_rad_s": args.v0,
        "qhat0_rad_s": args.qhat0,
        "duration_s": args.duration,
    }
    if args.method == "exact":
        from rt_ctrl.simulation import exact

        tr = exact.run(p, args.q0, args.v0, args.qhat0, args.duration, sample_dt_s=args.sample)
        samples = tr.samples if tr.samples is not None else np.empty((0, len(COLUMNS)))
        stick = [(float(a), float(b)) for a, b in tr.stick if b > a]
        final = (tr.q_rad, tr.v_rad_s, tr.qhat_rad_s)
        out["events"] = {
            "stops": tr.n_stops,
            "breakaways": tr.n_breakaways,
            "reversals": tr.n_reversals,
            "comp_switches": tr.n_comp_switches,
            "grazes": tr.n_grazes,
            "near_grazes": tr.n_near_grazes,
        }
        rest_since = tr.stick[-1][0] if tr.rests_for_ever else None
    else:
        h = args.step if args.step_given else cl.DEFAULT_STEP_S
        h_max = p.plant.max_unique_step_s(p.inertia_kgm2)
        if not (0.0 < h < h_max):
            raise ConfigError("--step", "step", f"expected 0 < step < {h_max:.4g} s (uniqueness)")
        samples = cl.trajectory(p, args.q0, args.v0, args.qhat0, args.duration, h)
        stick = _intervals(samples[:, 0], samples[:, 6] > 0.0)
        final = (float(samples[-1, 1]), float(samples[-1, 2]), float(samples[-1, 3]))
        rest_since = stick[-1][0] if stick and stick[-1][1] == samples[-1, 0] else None
        out["step_s"] = h
        args.step = h
    t, x1 = samples[:, 0], samples[:, 1]
    stats = window_stats(t, x1, samples[:, 6] > 0.0, 0.5 * args.duration)
    out["label"] = str(classify(stats)[()])
    out["final"] = {
        "q_rad": final[0],
        "v_rad_s": final[1],
        "qhat_rad_s": final[2],
        "counts": to_counts(cfg, final[0]),
        # the error of rt-ctrl run (q_ref - q = -q here), in rad and counts
        "error_rad": -final[0] + 0.0,
        "error_counts": to_counts(cfg, -final[0]) + 0.0,
    }
    out["at_rest_since_s"] = rest_since
    out["stick_intervals_s"] = stick
    return out, samples


def cmd_simulate(args: argparse.Namespace) -> int:
    out, samples = run_simulation(args)
    law = out["method"] == "law"
    if args.csv:
        if law:
            names = [n for n in samples if n != "stuck"] + ["stuck"]
            write_columns(args.csv, names, [np.asarray(samples[n], dtype=float) for n in names])
        else:
            write_columns(args.csv, COLUMNS, [samples[:, i] for i in range(len(COLUMNS))])
    if args.png:
        from rt_ctrl.cli.analyze_plot import plot_law_trajectory, plot_trajectory

        if law:
            plot_law_trajectory(samples, out["stick_intervals_s"], out, args.png)
        else:
            plot_trajectory(samples, out["stick_intervals_s"], out, args.png)
    if args.json:
        print(to_json(out))
        return EXIT_OK
    g = out["params"]
    if law:
        print(
            f"{out['control_law']} stepped at {out['step_s']:g} s on the exact plant "
            f"({out['plant_friction_law']} friction; the theory's continuous loop does not "
            f"cover this law): kp {g['kp']:g}, kd {g['kd']:g}, L {g['L']:g}, r {g['r']:g}; "
            f"from q0 {args.q0:g} rad, v0 {args.v0:g} rad/s, {args.duration:g} s"
        )
    else:
        how = (
            "event-driven reference" if args.method == "exact" else f"Moreau, step {args.step:g} s"
        )
        print(
            f"continuous closed loop ({how}): kp {g['kp']:g}, kd {g['kd']:g}, L {g['L']:g}, "
            f"r {g['r']:g}; from q0 {args.q0:g} rad, v0 {args.v0:g} rad/s, qhat0 "
            f"{args.qhat0:g} rad/s, {args.duration:g} s"
        )
    f = out["final"]
    qh = f"{f['qhat_rad_s']:+.4g} rad/s" if f["qhat_rad_s"] is not None else "none"
    print(
        f"  final q {f['q_rad']:+.6g} rad (error q_ref - q {f['error_counts']:+.1f} counts), "
        f"v {f['v_rad_s']:+.4g} rad/s, qhat {qh}"
    )
    since = out["at_rest_since_s"]
    print(
        f"  behaviour over the second half: {out['label']}"
        + (f"; at rest since t = {since:.4f} s" if since is not None else "; moving at the end")
    )
    print(f"  {len(out['stick_intervals_s'])} stick intervals")
    if "events" in out:
        e = out["events"]
        print(
            f"  events: {e['stops']} stops, {e['breakaways']} break-aways, {e['reversals']} "
            f"reversals, {e['comp_switches']} compensator sign changes, {e['grazes']} grazes "
            f"(+{e['near_grazes']} near grazes)"
        )
    return EXIT_OK


def register(s: argparse._SubParsersAction, fmt: Any) -> None:
    p = s.add_parser(
        "simulate",
        help="one continuous closed loop: its phases, final state and a plot",
        formatter_class=fmt,
        description=(
            "Simulate one continuous closed loop (no sampling, delay or quantisation) from\n"
            "(q0, v0, qhat0) and report its stick and slip phases, where it ends and what it\n"
            "does over the second half (origin, a rest point of the equilibrium set, a limit\n"
            "cycle, decaying). --method exact (default) is the event-driven reference\n"
            "(rt_ctrl/simulation/exact.py); moreau the time stepping of the bifurcation tool.\n"
            "--png plots q, the true velocity v and qhat, and u_c, u_fc, with the stick\n"
            "intervals shaded. L >= 0 is allowed here. A control law or friction law that\n"
            "the theory does not cover (not pd_fc on stribeck, coulomb or coulomb_viscous)\n"
            "runs with --method law: the law's own update at --step against the exact plant."
        ),
        epilog="JSON keys: "
        + JSON_KEYS
        + "\nCSV columns: "
        + ", ".join(COLUMNS)
        + "\nexit status: 0; 2 bad config.",
    )
    common_args(p)
    p.add_argument("--q0", type=float, default=0.5, metavar="RAD", help="start position (0.5)")
    p.add_argument("--v0", type=float, default=0.0, metavar="RAD/S", help="start velocity (0)")
    p.add_argument("--qhat0", type=float, default=0.0, metavar="RAD/S", help="start estimate (0)")
    p.add_argument("--duration", type=float, default=20.0, metavar="S", help="time (20 s)")
    p.add_argument(
        "--method",
        choices=METHODS,
        help="exact (the default for pd_fc on a Stribeck-type law), moreau, or law (the default "
        "for every other law: the law stepped against the exact plant)",
    )
    p.add_argument(
        "--step",
        type=float,
        metavar="S",
        help=f"moreau and law: time step ({cl.DEFAULT_STEP_S:g} s for moreau, 0.001 s for law)",
    )
    p.add_argument(
        "--sample", type=float, default=1e-3, metavar="S", help="exact: sample spacing (1 ms)"
    )
    p.add_argument("--csv", metavar="FILE.csv", help="write the samples as CSV")
    p.add_argument("--png", metavar="FILE.png", help="plot the run")
    p.set_defaults(func=cmd_simulate)
