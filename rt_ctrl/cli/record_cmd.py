"""``rt-ctrl record``: look into a run record, export it, recover one cut by a crash."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from rt_ctrl.cli.checks import CMDLINE
from rt_ctrl.cli.progress import file_progress, progress_arg
from rt_ctrl.errors import ConfigError
from rt_ctrl.record.info import export_csv, export_mf4, record_info
from rt_ctrl.record.reader import recover, require_mf4

HELP = "inspect, export or recover a run record (.mcap)"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("record", help=HELP, description=HELP)
    rsub = p.add_subparsers(dest="record_command", metavar="ACTION")
    rsub.required = True

    info = rsub.add_parser(
        "info",
        help="duration, ticks, lateness, samples, faults, config changes from the defaults",
    )
    info.add_argument("path", metavar="FILE.mcap")
    info.add_argument("--json", action="store_true", help="one JSON object")
    progress_arg(info)
    info.set_defaults(func=cmd_info)

    export = rsub.add_parser(
        "export",
        help="write the ticks as CSV (units in the column names) and/or ASAM MDF 4",
    )
    export.add_argument("path", metavar="FILE.mcap")
    export.add_argument("--csv", metavar="OUT.csv", help="the CSV to write")
    export.add_argument(
        "--mf4", metavar="OUT.mf4",
        help="an MF4 file (asammdf, Vector and ETAS tools; needs pip install 'rt-ctrl[mf4]')",
    )  # fmt: skip
    progress_arg(export)
    export.set_defaults(func=cmd_export)

    rec = rsub.add_parser(
        "recover",
        help="write the readable part of a record cut by a crash as a finished file",
        description=(
            "A record whose writer was killed with the controller ends without its "
            "summary and footer. recover reads it up to its last whole chunk (at most "
            "0.2 s before the crash) and writes a finished record beside it."
        ),
    )
    rec.add_argument("path", metavar="FILE.mcap")
    rec.add_argument("--out", metavar="OUT.mcap", help="default: FILE.recovered.mcap")
    progress_arg(rec)
    rec.set_defaults(func=cmd_recover)


def format_info(info: dict[str, Any]) -> str:
    state = "complete" if info["complete"] else (
        f"incomplete ({info['truncated_reason']}): run `rt-ctrl record recover`"
        if info["truncated"] else "ended without the controller's summary"
    )  # fmt: skip
    if info["damaged"]:
        state = f"damaged: {'; '.join(info['damaged'])}"
    lines = [
        f"record           {info['path']}  ({state})",
        f"rt-ctrl          {info['rt_ctrl_version']}  started {info['started_utc']}",
        f"driver, clock    {info['driver']}, {info['clock']}",
        f"ticks            {info['ticks']}  ({info['duration_s']:.3f} s of control time,"
        f" {info['wall_s']:.3f} s of wall time)",
        f"skipped periods  {info['skipped_periods']}",
        f"samples          {info['missing_samples']} missing, {info['rejected_samples']} rejected",
        f"lateness         p99 {info['p99_late_us']:.0f} us, worst {info['max_late_us']:.0f} us;"
        f" longest tick {info['max_tick_run_us']:.0f} us",
        f"fault            {info['fault'] or 'none'}",
        f"events           {info['events']}",
    ]
    changes = info["config_changes"]
    if not info["config_usable"]:
        lines.append("config           none usable (damaged or missing): replay refuses it")
        return "\n".join(lines)
    lines.append(f"config           {len(changes)} keys differ from the defaults")
    lines += [f"  {c['key']} = {c['value']!r}  (default {c['default']!r})" for c in changes]
    return "\n".join(lines)


def cmd_info(args: argparse.Namespace) -> int:
    with file_progress(args.path, "reading", not args.no_progress) as bar:
        info = record_info(args.path, bar)
    if args.json:
        print(json.dumps(info, sort_keys=True, allow_nan=False))
    else:
        print(format_info(info))
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    if args.csv is None and args.mf4 is None:
        raise ConfigError(CMDLINE, "record export", "expected --csv OUT.csv, --mf4 OUT.mf4 or both")
    if args.mf4 is not None:
        require_mf4(args.mf4)  # before reading what may be a long record
    for out, export in ((args.csv, export_csv), (args.mf4, export_mf4)):
        if out is not None:
            with file_progress(args.path, f"exporting to {out}", not args.no_progress) as bar:
                rec = export(args.path, out, bar)
            print(f"{rec.tick_count} ticks -> {out}")
    return 0


def cmd_recover(args: argparse.Namespace) -> int:
    src = Path(args.path)
    out = Path(args.out) if args.out else src.with_name(src.stem + ".recovered.mcap")
    with file_progress(src, "recovering", not args.no_progress) as bar:
        fixed = recover(src, out, bar)
    print(f"{fixed.tick_count} ticks recovered -> {out}")
    return 0
