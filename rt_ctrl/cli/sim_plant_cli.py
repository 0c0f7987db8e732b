"""The ``sim-plant`` command: the virtual rig as a process (``sim-plant serve``).

Exit status: 0 ok; 1 the rig failed while serving (one line on stderr); 2 bad
configuration, option or output path (checked before the rig starts); 70 an
internal error; 141 stdout closed early (``| head``).
"""

from __future__ import annotations

import argparse
import sys

from rt_ctrl.cli import EXIT_BROKEN_PIPE, internal_error
from rt_ctrl.cli.args import add_config_args, config_from_args
from rt_ctrl.cli.checks import Parser, check_options, quiet_broken_pipe
from rt_ctrl.errors import ConfigError, RtCtrlError
from rt_ctrl.sim_plant.serve import DEFAULT_LINK_DIR, run_server, set_realtime_priority


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="sim-plant",
        description="The virtual rig (plant, CiA 402 drive, serial encoder) as its own process.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    p = sub.add_parser(
        "serve",
        help="serve the virtual drive as SLCAN on a pty and the encoder on a second pty",
        description=(
            "Start the virtual rig: CAN as SLCAN on a pseudo-terminal (python-can interface "
            "slcan, channel = the printed path or <link-dir>/can), the serial encoder on a "
            "second pseudo-terminal (<link-dir>/encoder). Drive events are printed as JSON lines."
        ),
    )
    add_config_args(p, "run configuration: plant, encoder, node id")
    p.add_argument(
        "--mode",
        choices=("sync", "wall"),
        default="sync",
        help="sync: one 0x1006 period per SYNC (deterministic); wall: by the monotonic clock",
    )
    p.add_argument("--link-dir", default=DEFAULT_LINK_DIR, help="where to link can and encoder")
    p.add_argument("--paths-file", metavar="FILE", help="write the device paths as JSON here")
    p.add_argument("--status-file", metavar="FILE", help="append drive events as JSON lines")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        metavar="N",
        help="run under SCHED_FIFO priority N (1..99; needs CAP_SYS_NICE); 0 = normal",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        check_options(args)
        cfg = config_from_args(args)
    except ConfigError as exc:
        print(f"sim-plant: config error: {exc}", file=sys.stderr)
        return 2
    if args.rt_priority:
        try:
            set_realtime_priority(args.rt_priority)
        except (OSError, ValueError) as exc:
            print(f"sim-plant: cannot set SCHED_FIFO {args.rt_priority}: {exc}", file=sys.stderr)
            return 2
    try:
        return run_server(
            cfg, args.mode, args.link_dir, args.paths_file, args.status_file, args.duration
        )
    except BrokenPipeError:
        quiet_broken_pipe()
        return EXIT_BROKEN_PIPE
    except (OSError, RtCtrlError) as exc:
        print(f"sim-plant: {exc}", file=sys.stderr)
        return 1
    except Exception as exc:
        return internal_error("sim-plant", exc)


if __name__ == "__main__":
    sys.exit(main())
