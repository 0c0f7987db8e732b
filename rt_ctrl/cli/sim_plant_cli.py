"""The ``sim-plant`` command: the virtual rig as a process (``sim-plant serve``).

Exit status: 0 ok; 1 the rig failed while serving (one line on stderr); 2 bad
configuration, option or output path (checked before the rig starts); 3 real-time
settings refused (--require-rt); 70 an internal error; 141 stdout closed early
(``| head``).
"""

from __future__ import annotations

import argparse
import sys

from rt_ctrl import __version__
from rt_ctrl.cli import (
    EXIT_BROKEN_PIPE,
    EXIT_FAULT,
    EXIT_USAGE,
    add_logging_everywhere,
    add_logging_options,
    internal_error,
    refusal,
    setup_logging,
)
from rt_ctrl.cli.args import add_config_args, config_from_args
from rt_ctrl.cli.checks import Parser, check_options, parse_or_exit, quiet_broken_pipe
from rt_ctrl.cli.completion import add_completion_option
from rt_ctrl.cli.rt_args import add_rt_args, rt_overrides
from rt_ctrl.config import Config, load_config
from rt_ctrl.config.fault_plan import FaultPlan, FaultPlanError, parse_fault, split_faults
from rt_ctrl.errors import ConfigError, RtCtrlError
from rt_ctrl.runtime.realtime import RealtimeSession
from rt_ctrl.sim_plant.playback import CapturedFrame, load_capture
from rt_ctrl.sim_plant.serve import run_server


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="sim-plant",
        description="The virtual rig (plant, CiA 402 drive, serial encoder) as its own process.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    add_completion_option(parser)
    add_logging_options(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    p = sub.add_parser(
        "serve",
        help="serve the virtual drive on a shared bus and as SLCAN on a pty, the encoder on a pty",
        description=(
            "Start the virtual rig: the shared virtual CAN bus (python-can interface rtbus, "
            "channel bus: any number of python-can programs at once), the same bus as SLCAN "
            "on a pseudo-terminal (python-can interface rtslcan or slcan, channel can: one "
            "program), the serial encoder on a second pseudo-terminal (encoder); the names "
            "are links in --link-dir. Drive events are printed as JSON lines."
        ),
    )
    add_config_args(p, "run configuration: plant, encoder, node id")
    p.add_argument(
        "--mode",
        choices=("sync", "wall"),
        default="sync",
        help="sync: one 0x1006 period per SYNC (deterministic); wall: by the monotonic clock",
    )
    p.add_argument(
        "--link-dir",
        metavar="DIR",
        help="the private directory (mode 0700) for the links can and encoder and the "
        "shared bus's socket bus (default: $XDG_RUNTIME_DIR/rt-ctrl, else "
        "~/.cache/rt-ctrl/run); one rig a directory",
    )
    p.add_argument("--paths-file", metavar="FILE", help="write the device paths as JSON here")
    p.add_argument("--status-file", metavar="FILE", help="append drive events as JSON lines")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    add_rt_args(p)  # the loop.rt.* settings, applied to this process
    add_inject_args(p)
    add_playback_args(p)
    add_logging_everywhere(sub)
    return parser


def add_inject_args(p: argparse.ArgumentParser) -> None:
    """``--inject KIND[:key=value,...]`` (repeatable) and ``--inject-seed N`` (docs/faults.md)."""
    p.add_argument(
        "--inject",
        action="append",
        default=[],
        metavar="KIND[:K=V,...]",
        help="inject a fault (repeatable; added to the config's inject.faults), e.g. "
        "enc_bit:dir=request,mask=0x60,start=300; kinds and keys: docs/faults.md",
    )
    p.add_argument("--inject-seed", type=int, metavar="N", help="seed of the faults' draws")


def add_playback_args(p: argparse.ArgumentParser) -> None:
    """``--playback CAPTURE``: the drive's frames of a capture answer the master."""
    p.add_argument(
        "--playback",
        metavar="CAPTURE",
        help="answer the master with the drive's frames of a CAN capture (any format "
        "python-can reads: .log, .asc, .blf, ...), matched to the master's frames by COB-ID "
        "and content, in order within each COB-ID (a wall-clock capture's interleaving does "
        "not matter); the exit event says where the master first differs",
    )
    p.add_argument(
        "--playback-passive",
        action="store_true",
        help="the capture was taken by a passive reader (candump -l): tell the master's "
        "frames by COB-ID instead of by direction",
    )


def playback_from_args(cfg: Config, args: argparse.Namespace) -> list[CapturedFrame] | None:
    if not args.playback:
        return None
    if cfg.driver.position_source == "encoder":
        raise ConfigError(
            "--playback", "driver.position_source", "expected drive (a capture is CAN only)"
        )
    try:
        frames = load_capture(args.playback, master_is_rx=args.playback_passive)
    except (OSError, ValueError) as exc:
        raise ConfigError(args.playback, "(file)", f"expected a CAN capture: {exc}") from None
    if not any(not f.from_master for f in frames):
        raise ConfigError(args.playback, "(file)", "expected drive frames in the capture")
    return frames


def plan_from_args(cfg: Config, args: argparse.Namespace) -> FaultPlan:
    """The config's inject section plus ``--inject``; raises FaultPlanError naming the spec."""
    seed = cfg.inject.seed if args.inject_seed is None else args.inject_seed
    texts = [*split_faults(cfg.inject.faults), *args.inject]
    specs = []
    for text in texts:
        try:
            specs.append(parse_fault(text))
        except FaultPlanError as exc:
            raise FaultPlanError(f"--inject {text}: {exc}") from None
    return FaultPlan(tuple(specs), seed)


def main(argv: list[str] | None = None) -> int:
    args = parse_or_exit(build_parser(), argv)
    setup_logging("sim-plant", args)
    try:
        check_options(args)
        cfg = config_from_args(args)
        if cfg.loop.clock == "paced" and args.mode != "sync":
            # the controller would refuse this rig at bring-up (0x2011): say it here first
            raise ConfigError(
                "--mode", "loop.clock",
                f"expected --mode sync with a paced configuration (its loop runs simulated "
                f"time and needs the arm stepped by SYNC), got --mode {args.mode}",
            )  # fmt: skip
        # the rig's own flags only: the config's loop.rt is the controller's
        rt = load_config(None, rt_overrides(args)).loop.rt
    except RtCtrlError as exc:
        return refusal("sim-plant", exc)
    try:
        plan = plan_from_args(cfg, args)
        playback = playback_from_args(cfg, args)
    except FaultPlanError as exc:
        print(f"sim-plant: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except RtCtrlError as exc:
        return refusal("sim-plant", exc)
    try:
        with RealtimeSession(rt, who="sim-plant"):
            return run_server(
                cfg, args.mode, args.link_dir, args.paths_file, args.status_file, args.duration,
                plan, playback,
            )  # fmt: skip
    except RtCtrlError as exc:
        return refusal("sim-plant", exc)
    except BrokenPipeError:
        quiet_broken_pipe()
        return EXIT_BROKEN_PIPE
    except OSError as exc:
        print(f"sim-plant: {exc}", file=sys.stderr)
        return EXIT_FAULT
    except Exception as exc:
        return internal_error("sim-plant", exc)


if __name__ == "__main__":
    sys.exit(main())
