"""The ``rt-ctrl`` command: one entry point, one module per subcommand.

Each subcommand module has ``register(subparsers)`` that adds its parser and
sets ``func`` (args -> exit status). Options are checked before any work
(:mod:`rt_ctrl.cli.checks`). Exit status (README, "Exit status"):

====  ======================================================================
0     ok: the run completed without a fault and lost nothing
1     the run latched a fault, or a requested check failed
2     bad configuration, option or output path (one line on stderr)
3     a device could not be brought up, or the real-time settings were refused (--require-rt)
4     the run completed but lost ticks or samples (skipped periods, missing or rejected
      samples, record rows): it is not a clean run
5     an output file could not be written after the work (the summary was printed first)
70    an internal error (a bug): one line on stderr; RT_CTRL_TRACEBACK=1 shows the traceback
129   stopped by SIGHUP, 130 by SIGINT (Ctrl-C), 143 by SIGTERM: the drive stopped, the
      summary and the record written
141   stdout was closed early (``| head``): the output stops quietly
====  ======================================================================
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

# python-can imports asammdf (the mf4 extra, and with it pandas) whenever it is imported
# itself: 0.29 s and 48 MB on every command. Keep it out until a command reads or writes
# MF4 and asks for it (rt_ctrl.drivers.capture.load_mf4).
if "can" not in sys.modules:
    sys.modules.setdefault("asammdf", None)  # type: ignore[arg-type]

from rt_ctrl import __version__
from rt_ctrl.cli.checks import Parser, check_options, parse_or_exit, quiet_broken_pipe
from rt_ctrl.cli.completion import add_completion_option
from rt_ctrl.errors import (
    ConfigError,
    DriverInitError,
    ExecutorError,
    HostError,
    LawError,
    RealtimeError,
    RegistryError,
    RtCtrlError,
)
from rt_ctrl.record.reader import RecordError

#: Subcommand modules, in the order ``--help`` lists them.
SUBCOMMANDS = (
    "rt_ctrl.cli.run_cmd",
    "rt_ctrl.cli.analyze_cmd",
    "rt_ctrl.cli.laws_cmd",
    "rt_ctrl.cli.config_cmd",
    "rt_ctrl.cli.record_cmd",
    "rt_ctrl.cli.replay_cmd",
    "rt_ctrl.cli.identify_cmd",
    "rt_ctrl.cli.compare_cmd",
    "rt_ctrl.cli.latency_cmd",
    "rt_ctrl.cli.doctor_cmd",
    "rt_ctrl.cli.lab_files_cmd",
    "rt_ctrl.cli.native_cmd",
)

EXIT_OK, EXIT_FAULT, EXIT_USAGE, EXIT_DEVICE, EXIT_LOST, EXIT_OUTPUT = 0, 1, 2, 3, 4, 5
EXIT_INTERNAL, EXIT_INTERRUPTED, EXIT_BROKEN_PIPE = 70, 130, 141


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="rt-ctrl",
        description=(
            "Friction-compensating position control of a one-link robot: the firmware "
            "(reduced-order observer + PD + model-based friction compensation), run "
            "against a virtual rig or the lab's drive, and the analysis of the design."
        ),
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    add_completion_option(parser)
    add_logging_options(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in SUBCOMMANDS:
        importlib.import_module(name).register(sub)
    add_logging_everywhere(sub)
    return parser


def add_logging_everywhere(sub: argparse._SubParsersAction) -> None:
    """``-v`` and ``--log-level`` after a subcommand too (``rt-ctrl run -v``), at every
    depth; given after the subcommand, they replace what was given before it."""
    for p in sub.choices.values():
        add_logging_options(p, default=argparse.SUPPRESS)
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                add_logging_everywhere(action)


LOG_LEVELS = ("debug", "info", "warning", "error")


def add_logging_options(parser: argparse.ArgumentParser, default: object = None) -> None:
    """``-v/--verbose`` (info, twice: debug) and ``--log-level LEVEL`` for stderr.

    ``default`` argparse.SUPPRESS: a subcommand's copy, which leaves the value the
    options before the subcommand gave alone."""
    parser.add_argument(
        "-v", "--verbose", action="count", default=0 if default is None else default,
        help="say more on stderr: -v the events (bring-up steps, faults, link errors), "
        "-vv debugging detail",
    )  # fmt: skip
    parser.add_argument(
        "--log-level",
        choices=LOG_LEVELS,
        default=default,
        help="the level of messages on stderr (warning)",
    )


def setup_logging(prog: str, args: argparse.Namespace) -> None:
    """stdlib logging to stderr, one line a message, at the level the options ask for.

    The loop never logs from the tick; drivers, the rig and the loop log events."""
    level = args.log_level or ("debug" if args.verbose > 1 else "info" if args.verbose else None)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(f"{prog}: %(levelname)s: %(name)s: %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(getattr(logging, (level or "warning").upper()))


#: rt_ctrl's typed errors as a CLI says them: (class, words before the message, exit
#: status), the most specific first
REFUSALS: tuple[tuple[type[RtCtrlError], str, int], ...] = (
    (ConfigError, "config error: ", EXIT_USAGE),
    (LawError, "", EXIT_USAGE),
    (RegistryError, "", EXIT_USAGE),
    (DriverInitError, "device error: ", EXIT_DEVICE),
    (RealtimeError, "real-time settings refused: ", EXIT_DEVICE),
    (ExecutorError, "cluster error: ", EXIT_DEVICE),
    (HostError, "", EXIT_DEVICE),
    (RecordError, "", EXIT_USAGE),
    (RtCtrlError, "", EXIT_FAULT),
)


def refusal(prog: str, exc: RtCtrlError) -> int:
    """One line on stderr for a typed error (:data:`REFUSALS`); its exit status."""
    words, status = next((w, st) for cls, w, st in REFUSALS if isinstance(exc, cls))
    print(f"{prog}: {words}{exc}", file=sys.stderr)
    return status


def internal_error(prog: str, exc: BaseException) -> int:
    """The last resort for an exception nobody expected: one line, exit 70."""
    if os.environ.get("RT_CTRL_TRACEBACK"):
        raise exc
    text = " ".join(str(exc).split())[:200]
    print(
        f"{prog}: internal error: {type(exc).__name__}: {text} "
        "(a bug; RT_CTRL_TRACEBACK=1 shows where)",
        file=sys.stderr,
    )
    return EXIT_INTERNAL


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parse_or_exit(parser, argv)
    setup_logging("rt-ctrl", args)
    try:
        check_options(args)
        return int(args.func(args))
    except RtCtrlError as exc:
        return refusal("rt-ctrl", exc)
    except KeyboardInterrupt:
        print("rt-ctrl: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        quiet_broken_pipe()
        return EXIT_BROKEN_PIPE
    except OSError as exc:  # an output written after the work (paths were checked before)
        print(f"rt-ctrl: cannot write the output: {exc}", file=sys.stderr)
        return EXIT_OUTPUT
    except Exception as exc:  # MemoryError included
        return internal_error("rt-ctrl", exc)


if __name__ == "__main__":
    sys.exit(main())
