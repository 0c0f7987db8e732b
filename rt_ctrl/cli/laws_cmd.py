"""``rt-ctrl laws``: every friction and control law with its parameters (rt_ctrl/app/laws.py)."""

from __future__ import annotations

import argparse
import json
import textwrap
from typing import Any

from rt_ctrl.app.laws import catalogue

HELP = "list the friction and control laws with their parameters, units and defaults"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "laws",
        help=HELP,
        description=HELP + ". A law is picked by plant.friction_law, controller.friction_law "
        "or controller.law; its own parameters are reached with --set SECTION.LAW.KEY=VALUE. "
        "Laws of other packages appear through their entry points (docs/extending.md).",
    )
    p.add_argument("--json", action="store_true", help="one JSON object")
    p.set_defaults(func=cmd_laws)


def _wrap(text: str, indent: int) -> list[str]:
    return textwrap.wrap(text, 92, initial_indent=" " * indent, subsequent_indent=" " * indent)


def format_catalogue(cat: dict[str, list[dict[str, Any]]]) -> str:
    lines: list[str] = []
    titles = {
        "friction_laws": "friction laws (plant.friction_law, controller.friction_law)",
        "control_laws": "control laws (controller.law)",
    }
    for kind, title in titles.items():
        if lines:
            lines.append("")
        lines.append(title)
        for law in cat[kind]:
            if "error" in law:
                lines.append(f"  {law['name']:16s} cannot be loaded: {law['error']}")
                continue
            origin = "" if law["builtin"] else " (plug-in)"
            lines.append(f"  {law['name']}{origin}")
            lines += _wrap(law["summary"], 6)
            if "reads" in law:
                states = law["internal_states"]
                extra = f"; {states} internal state(s)" if states else ""
                lines += _wrap("reads " + ", ".join(law["reads"]) + extra, 6)
            else:
                lines += _wrap("uses " + ", ".join(law["uses"]), 6)
                sig = ", ".join(s["name"] for s in law["signals"])
                lines += _wrap(f"records {sig}" if sig else "records no signals", 6)
            for p in law["params"]:
                rng = f" ({p['range']})" if p["range"] else ""
                lines.append(f"      {p['key']} = {p['default']!r}")
                lines += _wrap(f"{p['doc']}{rng}", 10)
    return "\n".join(lines)


def cmd_laws(args: argparse.Namespace) -> int:
    cat = catalogue()
    print(json.dumps(cat, sort_keys=True) if args.json else format_catalogue(cat))
    broken = any("error" in law for kind in cat.values() for law in kind)
    return 1 if broken else 0
