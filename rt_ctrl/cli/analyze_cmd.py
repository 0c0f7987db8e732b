"""``rt-ctrl analyze``: design rules of the friction-compensated loop, from the same model.

Four tools on the run configuration (the same YAML and ``--set`` overrides as
``rt-ctrl run``), all from :mod:`rt_ctrl.friction.stribeck`'s one friction model:

* ``critical-gain``: the critical observer gain L_c and a verdict on the configured L;
* ``equilibrium``: the equilibrium set (worst steady-state position error) for kp, kd, L, r;
* ``sweep``: that set against one parameter (thesis Figs. 4.4 and 4.6), CSV and PNG;
* ``bifurcation``: the simulated continuous loop against one parameter (Fig. 4.7);
* ``simulate``: one continuous closed loop, its stick and slip phases and a plot.

``--firmware`` on equilibrium and bifurcation runs the real firmware against the
virtual plant at the configured rate and encoder resolution and prints it beside
the continuous prediction. The JSON keys are documented in docs/analysis.md.
Exit status: 0 ok, 1 a requested check failed (see each command), 2 bad usage or config.
"""

from __future__ import annotations

import argparse
import math
import os
from typing import Any

from rt_ctrl.analysis.critical_gain import critical_gains, observer_decay_rate
from rt_ctrl.analysis.equilibrium import EquilibriumSet, equilibrium_set
from rt_ctrl.cli import analyze_friction, analyze_map, analyze_montecarlo, analyze_simulate
from rt_ctrl.cli.analyze_common import (
    EXIT_CHECK,
    EXIT_OK,
    JSON_KEYS,
    MODEL_NOTE,
    PARAM_KEYS,
    analysis_config,
    analysis_params,
    common_args,
    finite,
    firmware_run,
    fmt,
    gains_of,
    method_arg,
    no_firmware_at_zero_gain,
    sweep_args,
    to_counts,
    verdict_gain,
)
from rt_ctrl.cli.analyze_sweep import cmd_bifurcation, cmd_sweep
from rt_ctrl.cli.progress import progress_arg
from rt_ctrl.errors import ConfigError
from rt_ctrl.friction.law import FrictionSet
from rt_ctrl.runtime.summary import to_json
from rt_ctrl.simulation import continuous as cl

HELP = (
    "analysis tools: critical observer gain, equilibrium sets, sweeps, bifurcation diagram, "
    "regime maps, Monte Carlo, friction laws"
)


def cmd_critical_gain(args: argparse.Namespace) -> int:
    cfg = analysis_config(args)
    J = cfg.model.inertia_kgm2
    friction = cfg.model.stribeck(FrictionSet.ASYMMETRIC)
    rows = critical_gains(friction, J)
    branches = {
        "mean": friction.select(FrictionSet.MEAN).positive,
        "positive": friction.positive,
        "negative": friction.negative,
    }
    params = analysis_params(cfg, args, "critical-gain")
    b_obs = params.observer_b_nms_rad
    decay = observer_decay_rate(b_obs, J, params.L)
    # The compensator's parameters decide which L_c matters: with per-direction
    # compensation both directions' sets must vanish.
    verdict_set, lc = verdict_gain(cfg)
    margin = params.L - lc
    above = margin > 0.0
    out: dict[str, Any] = {
        "inertia_kgm2": J,
        "sets": [
            {
                "name": r.name,
                "beta": branches[r.name].beta,
                "lambda_nms_rad": finite(r.lambda_nms_rad),
                "lambda_closed_form_nms_rad": finite(r.lambda_closed_form_nms_rad),
                "speed_at_min_rad_s": r.speed_at_min_rad_s,
                "b_nms_rad": r.b_nms_rad,
                "critical_gain_per_s": finite(r.critical_gain_per_s),
                "critical_gain_closed_form_per_s": finite(r.critical_gain_closed_form_per_s),
            }
            for r in rows
        ],
        "L_per_s": params.L,
        "observer_b_nms_rad": b_obs,
        "decay_rate_per_s": decay,
        "verdict_set": verdict_set,
        "critical_gain_per_s": finite(lc),
        "margin_per_s": finite(margin),
        "margin_percent": finite(100.0 * margin / lc) if lc and math.isfinite(lc) else None,
        "above": bool(above),
    }
    if args.json:
        print(to_json(out))
    else:
        print(f"critical observer gain L_c = (-lambda - b)/J, lambda = min dg/dv, J = {J:g}")
        print(
            f"{'set':9s} {'beta':>5s} {'lambda':>11s} {'closed form':>11s} "
            f"{'at v':>9s} {'b':>8s} {'L_c [1/s]':>10s}"
        )
        for s in out["sets"]:
            at = "0+" if s["speed_at_min_rad_s"] == 0.0 else f"{s['speed_at_min_rad_s']:.4g}"
            print(
                f"{s['name']:9s} {s['beta']:5g} {fmt(s['lambda_nms_rad'], '.6g'):>11s} "
                f"{fmt(s['lambda_closed_form_nms_rad'], '.6g'):>11s} {at:>9s} "
                f"{s['b_nms_rad']:8.4g} {fmt(s['critical_gain_per_s'], '.2f'):>10s}"
            )
        print("  (lambda [Nm s/rad], v [rad/s], b [Nm s/rad]; each direction with its own b)")
        print(
            f"configured L = {params.L:g} 1/s: the observer error decays at b/J + L = "
            f"{decay:.2f} 1/s (time constant {1e3 / decay:.1f} ms)"
        )
        if math.isfinite(lc):
            word = "ABOVE" if above else "BELOW"
            print(
                f"verdict: L is {word} L_c = {lc:.2f} 1/s ({verdict_set} set, as the compensator "
                + ("uses" if verdict_set == "mean" else "uses, with the observer's mean b")
                + f") by {abs(margin):.2f} 1/s ({100.0 * margin / lc:+.1f} %): "
                + (
                    "with exact compensation (r = 1) only the origin is an equilibrium."
                    if above
                    else "even exact compensation (r = 1) leaves a set of equilibria, a "
                    "steady-state position error (see rt-ctrl analyze equilibrium)."
                )
            )
        else:
            print("verdict: no finite L_c (beta < 1: the Stribeck curve starts vertically).")
    return EXIT_CHECK if args.check and not above else EXIT_OK


# --------------------------------------------------------------------------- equilibrium


def _side_dict(eq: EquilibriumSet, side) -> dict[str, Any]:
    lo, hi = eq.x1_interval_rad(side)
    return {
        "x2_intervals_rad_s": [
            sorted((side.sign * a + 0.0, side.sign * b + 0.0)) for a, b in side.intervals
        ],
        "x1_min_rad": lo,
        "x1_max_rad": hi,
        "stiction_nm": side.stiction_nm,
    }


def cmd_equilibrium(args: argparse.Namespace) -> int:
    cfg = analysis_config(args)
    p = analysis_params(cfg, args, "equilibrium")
    if p.kp <= 0.0:
        raise ConfigError("--kp", "controller.kp", "the equilibrium set needs kp > 0")
    eq = equilibrium_set(p)
    eq0 = equilibrium_set(p.with_gains(r=0.0))
    m = eq.max_abs_x1_rad
    out: dict[str, Any] = {
        "params": gains_of(p),
        "k_s": p.position_per_estimate_s,
        "counts_per_rev": cfg.encoder.counts_per_rev,
        "positive": _side_dict(eq, eq.positive),
        "negative": _side_dict(eq, eq.negative),
        "max_abs_x1_rad": m,
        "max_abs_x1_counts": to_counts(cfg, m),
        "origin_only": eq.is_origin_only,
        "no_compensation": {
            "max_abs_x1_rad": eq0.max_abs_x1_rad,
            "max_abs_x1_counts": to_counts(cfg, eq0.max_abs_x1_rad),
        },
    }
    status = EXIT_OK
    if args.firmware:
        no_firmware_at_zero_gain(p)
        # Both runs are judged over the second half of loop.duration_s.
        duration = cfg.loop.duration_s
        q0 = cfg.plant.q0_rad
        sim = cl.simulate(
            p,
            q0_rad=q0,
            v0_rad_s=cfg.plant.v0_rad_s,
            transient_s=0.5 * duration,
            record_s=0.5 * duration,
        )
        label = str(cl.classify(sim)[()])
        x1c = float(sim.q_rad[()])
        fw = firmware_run(cfg, duration, 0.5 * duration)
        tol = 2.0 * math.pi / cfg.encoder.counts_per_rev
        out["firmware"] = {
            **fw,
            "in_set": eq.contains_x1(fw["final_x1_rad"], tol)
            if fw["label"] in (cl.ORIGIN, cl.EQUILIBRIUM_SET)
            else False,
            "continuous": {
                "final_x1_rad": x1c,
                "final_x1_counts": to_counts(cfg, x1c),
                "final_error_rad": -x1c + 0.0,
                "final_error_counts": to_counts(cfg, -x1c) + 0.0,
                "label": label,
                "amplitude_rad": float(sim.amplitude_rad[()]),
                "in_set": eq.contains_x1(x1c, 1e-9)
                if label in (cl.ORIGIN, cl.EQUILIBRIUM_SET)
                else False,
                "step_s": sim.step_s,
            },
        }
        if fw["fault"]:
            status = EXIT_CHECK
    if args.json:
        print(to_json(out))
        return status
    print(
        f"equilibrium set for kp {p.kp:g} Nm/rad, kd {p.kd:g} Nm s/rad, L {p.L:g} 1/s, "
        f"r {p.r:g} (J {p.inertia_kgm2:g}, observer b {p.observer_b_nms_rad:.4g})"
    )
    print(
        "  rest points need G(x2) = (b + L J) x2 + r Ffhat(x2) within the stiction band, "
        f"and sit at x1 = -k x2, k = (L J + b + kd)/kp = {p.position_per_estimate_s:.4g} s"
    )
    for side, name in ((eq.positive, "x2 > 0, x1 < 0"), (eq.negative, "x2 < 0, x1 > 0")):
        lo, hi = eq.x1_interval_rad(side)
        if side.intervals:
            iv = ", ".join(
                f"[{min(side.sign * a, side.sign * b) + 0.0:+.5g}, "
                f"{max(side.sign * a, side.sign * b) + 0.0:+.5g}]"
                for a, b in side.intervals
            )
            print(
                f"  side {name} (held by Fs = {side.stiction_nm:.4g} Nm): x2 in {iv} rad/s -> "
                f"x1 in [{lo:+.5g}, {hi:+.5g}] rad, error q_ref - q in "
                f"[{to_counts(cfg, -hi) + 0.0:+.0f}, {to_counts(cfg, -lo) + 0.0:+.0f}] counts"
            )
        else:
            print(f"  side {name}: no equilibrium but the origin")
    print(
        f"  worst steady-state error max |q_ref - q| = max |x1| = {m:.5g} rad = "
        f"{to_counts(cfg, m):.1f} counts "
        f"({cfg.encoder.counts_per_rev} counts/rev)"
        + ("  -> the origin alone" if eq.is_origin_only else "")
    )
    print(
        f"  without compensation (r = 0): max |x1| = {eq0.max_abs_x1_rad:.5g} rad = "
        f"{to_counts(cfg, eq0.max_abs_x1_rad):.1f} counts"
    )
    if args.firmware:
        fw = out["firmware"]
        c = fw["continuous"]
        print(
            f"firmware check from q0 = {cfg.plant.q0_rad:g} rad over {fw['duration_s']:g} s "
            f"({fw['rate_hz']:g} Hz, {fw['counts_per_rev']} counts/rev, one-period delay):"
        )
        print(f"  {'':16s} {'continuous model':>26s}   {'firmware + virtual plant':>26s}")
        print(
            f"  {'final error':16s} {c['final_error_rad']:+13.6f} rad"
            f" {c['final_error_counts']:+8.0f} c   {fw['final_error_rad']:+13.6f} rad"
            f" {fw['final_error_counts']:+8d} c   (q_ref - q, as in rt-ctrl run)"
        )
        print(
            f"  {'max|error| [rad]':16s} {c['amplitude_rad']:26.6f}   {fw['amplitude_rad']:26.6f}"
            "   (over the second half)"
        )
        print(f"  {'behaviour':16s} {c['label']:>26s}   {fw['label']:>26s}")
        print(
            f"  {'in the set':16s} {c['in_set']!s:>26s}   {fw['in_set']!s:>26s}"
            f"   (firmware within 1 count)"
        )
        print(
            f"  firmware: {fw['ptp_counts_last_tenth']} counts peak-to-peak over the last tenth"
            + (f", fault {fw['fault']}" if fw["fault"] else "")
        )
    return status


# --------------------------------------------------------------------------- parser


def register(sub: argparse._SubParsersAction) -> None:
    top = sub.add_parser(
        "analyze",
        help=HELP,
        description=(
            "Design rules for the friction-compensated position loop, computed from the "
            "same parameter files and friction model as the firmware and the virtual plant. "
            + MODEL_NOTE
        ),
    )
    s = top.add_subparsers(dest="analysis", metavar="TOOL")
    s.required = True
    fmt = argparse.RawDescriptionHelpFormatter

    p = s.add_parser(
        "critical-gain",
        help="the critical observer gain L_c and a verdict on the configured L",
        formatter_class=fmt,
        description=(
            "With exact compensation (r = 1) a steady-state position error can remain when\n"
            "the observer gain L is too low: the velocity estimate then lags so much that\n"
            "the arm can stop off target while the compensator and the PD balance the\n"
            "stiction. Above the critical gain L_c = (-lambda - b)/J, lambda = the steepest\n"
            "(most negative) slope of the Stribeck curve g(v), only the set-point remains.\n"
            "Prints L_c for the mean parameters and each direction, the observer-error decay\n"
            "rate b/J + L at the configured L, and whether L is above or below L_c."
        ),
        epilog="JSON keys: "
        + JSON_KEYS["critical-gain"]
        + "\nexit status: 0; with --check, 1 when L <= L_c; 2 bad config.",
    )
    common_args(p)
    p.add_argument("--check", action="store_true", help="exit 1 when the configured L <= L_c")
    p.set_defaults(func=cmd_critical_gain)

    p = s.add_parser(
        "equilibrium",
        help="the equilibrium set: worst steady-state position error for kp, kd, L, r",
        formatter_class=fmt,
        description=(
            "The set of rest points of the closed loop: where the arm can stay stuck for\n"
            "ever although q != q_ref, because PD, compensation and observer balance inside\n"
            "the stiction band. Solved exactly (root finding on G(x), no grid) for either\n"
            "sign of the velocity estimate. Printed as intervals of x2 = qhat and of the\n"
            "position error q_ref - q in rad and in encoder counts (the state x1 = q - q_ref\n"
            "is its negative), with the r = 0 reference.\n"
            "--firmware runs the real firmware against the virtual plant from plant.q0_rad\n"
            "for loop.duration_s at the configured rate and encoder resolution, beside the\n"
            "continuous model from the same start."
        ),
        epilog="JSON keys: "
        + JSON_KEYS["equilibrium"]
        + "\nexit status: 0; 1 when the --firmware run faulted; 2 bad config.",
    )
    common_args(p)
    p.add_argument("--firmware", action="store_true", help="also run firmware + virtual plant")
    p.set_defaults(func=cmd_equilibrium)

    p = s.add_parser(
        "sweep",
        help="the equilibrium set against L, r, kp or kd (thesis Figs. 4.4, 4.6): CSV, PNG",
        formatter_class=fmt,
        description=(
            "The extremes of x1 = q - q_ref (minus the error q_ref - q) over the equilibrium set\n"
            "against one parameter, with the configured compensation and without (r = 0).\n"
            "--param L gives Fig. 4.4 (the set collapses at L_c for r = 1); --param r gives\n"
            "Fig. 4.6 (under-compensation leaves a set for every L)."
        ),
        epilog="JSON keys: " + JSON_KEYS["sweep"] + "\nexit status: 0; 2 bad config.",
    )
    common_args(p)
    sweep_args(p, "L", tuple(PARAM_KEYS))
    p.add_argument(
        "--simulate",
        action="store_true",
        help="also simulate the loop for each value from q0 = 0.5, -0.5, 0.05 rad (20 s "
        "transient, 60 s recorded) and report where it rests or cycles",
    )
    progress_arg(p)
    method_arg(p)
    p.set_defaults(func=cmd_sweep)

    p = s.add_parser(
        "bifurcation",
        help="simulated continuous loop against r (Fig. 4.7): rest, set point or limit cycle",
        formatter_class=fmt,
        description=(
            "For each value, simulate the continuous closed loop with exact set-valued\n"
            "friction (no smoothing) from several starts, all values and starts at once\n"
            "(--method moreau: fixed steps, vectorised, the default; exact: the event-driven\n"
            "reference, slower); discard the transient; classify what remains:\n"
            "origin, a rest point of the equilibrium set, a limit cycle (or decaying: still\n"
            "converging at the end). Reports max |x1| over the window (the cycle's\n"
            "amplitude), the period (mean spacing of upward zero crossings of x1) and the\n"
            "sticking fraction. L defaults to 73.5 (just above L_c, as the seed's Fig. 4.7).\n"
            "--firmware also runs the firmware against the virtual plant for each value\n"
            "from the first start (slow: one full run per value)."
        ),
        epilog="JSON keys: "
        + JSON_KEYS["bifurcation"]
        + "\nexit status: 0; 1 when a simulated rest point lies outside the exact set; 2 bad"
        " config.",
    )
    common_args(p)
    sweep_args(p, "r", tuple(PARAM_KEYS))
    p.add_argument(
        "--q0",
        type=float,
        action="append",
        metavar="RAD",
        help="a start position [rad] (repeatable; default 0.5, -0.5, 0.05)",
    )
    p.add_argument(
        "--step",
        type=float,
        default=cl.DEFAULT_STEP_S,
        metavar="S",
        help=f"time step [s] (default {cl.DEFAULT_STEP_S:g})",
    )
    p.add_argument(
        "--transient",
        type=float,
        default=20.0,
        metavar="S",
        help="simulated time discarded first [s] (default 20)",
    )
    p.add_argument(
        "--record",
        type=float,
        default=60.0,
        metavar="S",
        help="simulated time analysed after it [s] (default 60)",
    )
    progress_arg(p)
    p.add_argument(
        "--workers",
        type=int,
        default=os.cpu_count() or 1,
        metavar="N",
        help="processes to share the cases (default: all cpus)",
    )
    p.add_argument("--firmware", action="store_true", help="also run firmware + virtual plant")
    method_arg(p)
    p.set_defaults(func=cmd_bifurcation)

    analyze_simulate.register(s, fmt)
    analyze_map.register(s, fmt)
    analyze_montecarlo.register(s, fmt)
    analyze_friction.register(s, fmt)
