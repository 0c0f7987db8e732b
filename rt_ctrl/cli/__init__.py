"""The ``rt-ctrl`` command: one entry point, one module per subcommand.

Each subcommand module has ``register(subparsers)`` that adds its parser and
sets ``func`` (args -> exit status). Exit status: 0 ok, 1 the run faulted or a
check failed, 2 bad configuration or usage, 3 a device could not be brought up.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from rt_ctrl import __version__
from rt_ctrl.cli.completion import add_completion_option
from rt_ctrl.errors import ConfigError, DriverInitError, RealtimeError, RtCtrlError

#: Subcommand modules, in the order ``--help`` lists them.
SUBCOMMANDS = (
    "rt_ctrl.cli.run_cmd",
    "rt_ctrl.cli.analyze_cmd",
    "rt_ctrl.cli.config_cmd",
    "rt_ctrl.cli.record_cmd",
    "rt_ctrl.cli.replay_cmd",
    "rt_ctrl.cli.identify_cmd",
    "rt_ctrl.cli.latency_cmd",
    "rt_ctrl.cli.doctor_cmd",
)

EXIT_OK, EXIT_FAULT, EXIT_USAGE, EXIT_DEVICE = 0, 1, 2, 3


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rt-ctrl",
        description=(
            "Friction-compensating position control of a one-link robot: the firmware "
            "(reduced-order observer + PD + model-based friction compensation), run "
            "against a virtual rig or the lab's drive, and the analysis of the design."
        ),
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    add_completion_option(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in SUBCOMMANDS:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except ConfigError as exc:
        print(f"rt-ctrl: config error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except DriverInitError as exc:
        print(f"rt-ctrl: device error: {exc}", file=sys.stderr)
        return EXIT_DEVICE
    except RealtimeError as exc:
        print(f"rt-ctrl: real-time settings refused: {exc}", file=sys.stderr)
        return EXIT_DEVICE
    except RtCtrlError as exc:
        print(f"rt-ctrl: {exc}", file=sys.stderr)
        return EXIT_FAULT
    except KeyboardInterrupt:
        print("rt-ctrl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
