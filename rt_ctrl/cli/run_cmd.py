"""``rt-ctrl run``: the closed loop from a configuration, with a summary, log and plot."""

from __future__ import annotations

import argparse
import sys

from rt_ctrl.app import run_config
from rt_ctrl.cli import EXIT_OUTPUT
from rt_ctrl.cli.args import add_config_args, config_from_args
from rt_ctrl.summary import format_summary, summarize, to_json

HELP = "run the firmware closed-loop (default: against the virtual rig, in simulated time)"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help=HELP,
        description=(
            "Run the firmware in closed loop and print a summary. Without --config the "
            "documented defaults are used (the same as configs/default.yaml): thesis "
            "Table 4.1 friction, kp 0.4, kd 0.02, L 80, r 1, 1 kHz, from q0 = 0.5 rad."
        ),
    )
    add_config_args(p, "YAML run configuration (see configs/)")
    p.add_argument("--duration", type=float, metavar="S", help="control time to run [s]")
    p.add_argument("--realtime", action="store_true", help="pace the loop by the wall clock")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--log", metavar="FILE.csv", help="write the per-tick log as CSV")
    p.add_argument("--plot", metavar="FILE.png", help="plot q, qhat and the torques")
    p.add_argument(
        "--settle-band-counts",
        type=float,
        default=3.0,
        metavar="N",
        help="band around q_ref for the settling time [counts] (default 3)",
    )
    p.set_defaults(func=cmd_run)


def cmd_run(args: argparse.Namespace) -> int:
    extra = []
    if args.duration is not None:
        extra.append(f"loop.duration_s={args.duration!r}")
    if args.realtime:
        extra.append("loop.clock=realtime")
    cfg = config_from_args(args, extra)
    result = run_config(cfg)
    summary = summarize(result, cfg.encoder.counts_per_rev, args.settle_band_counts)
    written = write_outputs(args, cfg, result)
    print(to_json(summary) if args.json else format_summary(summary))
    if summary["fault"]:
        return 1
    return 0 if written else EXIT_OUTPUT


def write_outputs(args: argparse.Namespace, cfg, result) -> bool:
    """Write ``--log`` and ``--plot``; a failure is one line on stderr, never a lost summary.

    The paths were checked before the run; this catches what changed since (a full disk).
    """
    try:
        if args.log:
            result.log.to_csv(args.log)
        if args.plot:
            from rt_ctrl.cli.plotting import plot_run

            c = cfg.controller
            title = f"kp={c.kp:g} kd={c.kd:g} L={c.L:g} r={c.r:g}"
            plot_run(result.log, args.plot, cfg.encoder.counts_per_rev, title)
    except (OSError, ValueError) as exc:
        print(f"rt-ctrl: cannot write the output: {exc}", file=sys.stderr)
        return False
    return True
