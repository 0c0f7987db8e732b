"""``rt-ctrl lab-files --out DIR``: the lab's files from the installed package."""

from __future__ import annotations

import argparse

from rt_ctrl.lab.files import LAB_FILES, write_lab_files

HELP = "write the lab's files (CAN script, udev rule, systemd unit, docs/lab.md) into a folder"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "lab-files",
        help=HELP,
        description=(
            "Copy the files doctor's fixes name, " + ", ".join(LAB_FILES) + ", from this "
            "installation (a clone, or the wheel's data files) into DIR/tools and DIR/docs."
        ),
    )
    p.add_argument("--out", required=True, metavar="DIR", help="the folder to write into")
    p.add_argument("--force", action="store_true", help="replace files that exist")
    p.set_defaults(func=cmd_lab_files)


def cmd_lab_files(args: argparse.Namespace) -> int:
    for path in write_lab_files(args.out, args.force):
        print(path)
    return 0
