"""``rt-ctrl doctor``: a preflight of the lab PC for a configuration (rt_ctrl/lab/doctor.py).

Exit status 0 when no check FAILs (warnings allowed), 1 when one does, 2 for a
bad configuration.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rt_ctrl.app import open_can_bus
from rt_ctrl.cli.args import add_config_args, config_from_args
from rt_ctrl.cli.rt_args import add_rt_args, rt_overrides
from rt_ctrl.lab.doctor import Host, run_doctor

HELP = "check the PC, the CAN interface and the encoder port for a configuration"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "doctor",
        help=HELP,
        description=(
            "Preflight for a run configuration: the kernel's preemption model, the "
            "real-time and memory-lock limits, CPU governor, SMT, isolated CPUs; the CAN "
            "interface (exists, up, bitrate, error state, txqueuelen) or the slcan port; the "
            "encoder port and its USB latency timer; that python-can opens the bus. With "
            "--probe, the drive by SDO (0x1000, 0x6502, 0x6076) and the driver's PDO "
            "objects in its EDS (driver.eds), without enabling it. Each check prints PASS, "
            "WARN or FAIL with why and how to fix it. Run it as the controller will run "
            "(same user, same limits)."
        ),
    )
    add_config_args(p, "the run configuration to check for (e.g. configs/rig.yaml)")
    p.add_argument(
        "--probe", action="store_true", help="also read the drive by SDO (it stays disabled)"
    )
    p.add_argument("--json", action="store_true", help="print the checks as one JSON object")
    p.add_argument(
        "--root",
        default="/",
        metavar="DIR",
        help="read /proc and /sys below DIR (for tests; default /)",
    )
    p.add_argument(
        "--latency",
        type=float,
        default=0.5,
        metavar="S",
        help="for a wall-clock loop: pace its clock S seconds at normal scheduling (then "
        "SCHED_FIFO, where allowed) and recommend the settings this PC needs (default "
        "0.5; 0: skip)",
    )
    add_rt_args(p)  # checked, not applied: give the flags the controller will get
    p.set_defaults(func=cmd_doctor)


def cmd_doctor(args: argparse.Namespace) -> int:
    cfg = config_from_args(args, rt_overrides(args))
    report = run_doctor(
        cfg, Host(root=Path(args.root)), probe=args.probe, open_bus=open_can_bus,
        latency_s=args.latency,
    )  # fmt: skip
    if args.json:
        print(json.dumps(report.to_json(), sort_keys=True))
    else:
        print(report.format())
    return 1 if report.failed else 0
