"""``rt-ctrl run``: the closed loop from a configuration, with a summary, log and plot."""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Callable

from rt_ctrl.app import run_config
from rt_ctrl.cli import EXIT_OUTPUT
from rt_ctrl.cli.args import add_config_args, config_from_args
from rt_ctrl.cli.checks import CMDLINE
from rt_ctrl.cli.progress import LazyProgressBar, progress_arg
from rt_ctrl.cli.rt_args import add_rt_args, rt_overrides
from rt_ctrl.config import Config
from rt_ctrl.errors import ConfigError, RtCtrlError
from rt_ctrl.record.reader import read_record, write_csv
from rt_ctrl.runtime.realtime import RealtimeSession
from rt_ctrl.runtime.stop import StopRequest, stop_signals
from rt_ctrl.runtime.summary import exit_status, format_summary, to_json

HELP = "run the firmware closed-loop (default: against the virtual rig, in simulated time)"


#: the exit statuses of ``rt-ctrl run`` (README, "Exit status"), for ``run --help``
EXIT_STATUS_HELP = (
    "exit status: 0 ok, nothing lost; 1 the run latched a fault (the summary says which); "
    "2 bad configuration, option or output path, refused before any work; 3 a device "
    "could not be brought up, --require-rt and a real-time setting was refused, or "
    "loop.preflight_s measured that this PC cannot hold the loop; 4 completed without a "
    "fault but lost ticks, samples or record rows; 5 an output file could not be written "
    "after the run; 70 an internal error (a bug); 129, 130, 143 stopped by SIGHUP, SIGINT, "
    "SIGTERM (drive stopped, summary and record written); 141 stdout closed early"
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help=HELP,
        description=(
            "Run the firmware in closed loop and print a summary. Without --config the "
            "documented defaults are used (the same as configs/default.yaml): thesis "
            "Table 4.1 friction, kp 0.4, kd 0.02, L 80, r 1, 1 kHz, from q0 = 0.5 rad."
        ),
        epilog=EXIT_STATUS_HELP,
    )
    add_config_args(p, "YAML run configuration (see configs/)")
    p.add_argument("--duration", type=float, metavar="S", help="control time to run [s]")
    p.add_argument("--realtime", action="store_true", help="pace the loop by the wall clock")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument(
        "--record",
        dest="record_path",
        metavar="FILE.mcap",
        help="write the run record while the loop runs (every tick, events, config; MCAP)",
    )
    p.add_argument(
        "--record-dir",
        metavar="DIR",
        help="write the run record as a new file DIR/run-<UTC start time>.mcap (one per run)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="replace an existing --record or --can-log file (a symbolic link is always refused)",
    )
    p.add_argument(
        "--can-log",
        metavar="FILE",
        help="capture the CAN traffic of a CAN driver (.blf, .asc, .log, .csv by extension)",
    )
    p.add_argument(
        "--log", metavar="FILE.csv", help="write the ticks as CSV (units in the column names)"
    )
    p.add_argument(
        "--plot", metavar="FILE.png", help="plot q, the error, qhat, the torques (and lateness)"
    )
    p.add_argument(
        "--settle-band-counts",
        type=float,
        default=3.0,
        metavar="N",
        help="band around q_ref for the settling time [counts] (default 3)",
    )
    progress_arg(p)
    add_rt_args(p)
    p.set_defaults(func=cmd_run)


def cmd_run(args: argparse.Namespace) -> int:
    """Run, save and print inside :func:`stop_signals`: SIGINT, SIGTERM and SIGHUP stop the
    drive, and a second one waits until the log and summary are written; 128 + signal."""
    with stop_signals(exiting=True) as stop:
        status = _run_and_report(args, stop)
    return stop.exit_status(status)


def _announce(cfg: Config) -> Callable[[], None] | None:
    """A wall-clock run says on stderr when the drive is enabled and how it is stopped."""
    if cfg.loop.clock == "lockstep":
        return None

    def enabled() -> None:
        print(
            f"rt-ctrl: drive enabled; running {cfg.loop.duration_s:g} s "
            "(Ctrl-C, SIGTERM or SIGHUP stop it)",
            file=sys.stderr,
            flush=True,
        )

    return enabled


#: a lockstep run of this much control time or more shows its progress [s]: about a
#: second of wall time in process (sim), several over the protocol stack (sim_can)
PROGRESS_MIN_CONTROL_S = 300.0


def _progress(cfg: Config, show: bool) -> contextlib.AbstractContextManager[LazyProgressBar | None]:
    """The bar of a long lockstep run (a wall-clock run announces itself and never draws
    on the terminal from its control thread), or nothing. It appears with the first
    chunk of ticks: a run refused at its start shows none."""
    lp = cfg.loop
    if not show or lp.clock != "lockstep" or lp.duration_s < PROGRESS_MIN_CONTROL_S:
        return contextlib.nullcontext()
    n = round(lp.duration_s * lp.rate_hz)
    return LazyProgressBar(f"simulating {lp.duration_s:g} s", n, "tick")


def _run_and_report(args: argparse.Namespace, stop: StopRequest) -> int:
    extra = []
    if args.duration is not None:
        extra.append(f"loop.duration_s={args.duration!r}")
    if args.realtime:
        extra.append("loop.clock=realtime")
    cfg = config_from_args(args, [*extra, *rt_overrides(args)])
    record_dir = args.record_dir or None
    record = None if record_dir else args.record_path or cfg.loop.record or None
    if record_dir and args.record_path:
        raise ConfigError(CMDLINE, "--record-dir", "expected --record FILE or --record-dir DIR")
    can_log = args.can_log or cfg.loop.can_log or None
    with RealtimeSession(cfg.loop.rt), _progress(cfg, not args.no_progress) as bar:
        result = run_config(
            cfg,
            record=record,
            can_log=can_log,
            settle_band_counts=args.settle_band_counts,
            stop=stop,
            on_enabled=_announce(cfg),
            progress=bar,
            overwrite=args.force,
            record_dir=record_dir,
        )
    summary = result.summary
    written = write_outputs(args, cfg, result, summary.get("record_file"))
    print(to_json(summary) if args.json else format_summary(summary))
    status = exit_status(summary, result.enabled)
    return status if status or written else EXIT_OUTPUT


def write_outputs(args: argparse.Namespace, cfg: Config, result, record: str | None) -> bool:
    """Write ``--log`` and ``--plot``; a failure is one line on stderr, never a lost summary.

    The paths were checked before the run; this catches what changed since (a full disk).
    The ticks come from memory, or from the record when the run streamed them to it.
    """
    if not (args.log or args.plot):
        return True
    try:
        ticks = result.log.ticks if result.log.kept or record is None else read_record(record).ticks
        if args.log:
            write_csv(ticks, args.log, "--log")
        if args.plot:
            from rt_ctrl.cli.plotting import plot_run

            c = cfg.controller
            title = f"kp={c.kp:g} kd={c.kd:g} L={c.L:g} r={c.r:g}"
            plot_run(
                ticks, args.plot, cfg.encoder.counts_per_rev, title,
                wall_clock=cfg.loop.clock == "realtime",
            )  # fmt: skip
    except (OSError, ValueError, RtCtrlError) as exc:
        print(f"rt-ctrl: cannot write the output: {exc}", file=sys.stderr)
        return False
    return True
