"""``rt-ctrl compare``: the strategies side by side, a scorecard a lab can decide from.

A thin wrapper over :func:`rt_ctrl.app.compare.compare`: every control law on every
task (shapes x plant conditions, :mod:`rt_ctrl.app.compare_tasks`) in lockstep over
local processes, printed as one table per task family (laws as rows, the best of a
column marked ``*``) and its headline metric per condition; ``--json`` and ``--csv``
write every run, ``--plot`` a PNG panel (a row per shape, a column per condition,
the laws' errors overlaid). Exit status 1 when a run latched a fault.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from typing import Any

from rt_ctrl.app.compare import Scorecard, Table, compare
from rt_ctrl.app.compare_tasks import CONDITIONS, SHAPES, all_tasks, unavailable
from rt_ctrl.cli.args import add_config_args
from rt_ctrl.cli.progress import ProgressBar, progress_arg
from rt_ctrl.plugins import CONTROL_LAWS
from rt_ctrl.runtime.summary import finite_or_none
from rt_ctrl.simulation.executor import make_executor

HELP = "run every control law on every task and print the scorecard"

LEGEND = (
    "* best in its column (lower is better; hunting and faults: fewer);  worst case over a "
    "family's tasks, energy their mean;  'k/N not': not settled in k of N tasks;  "
    "H: hunting, F: a fault there;  errors in encoder counts"
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "compare",
        help=HELP,
        description=(
            "Run every control law (or --laws) on every task (or --tasks: shapes x plant "
            "conditions, e.g. 'setpoint*/exact', '*/noise', 'sine') in lockstep against the "
            "virtual arm, in parallel over local processes, and print the scorecard: a table "
            "per task family with the laws as rows and the best of each column marked. "
            "Each law runs with its own documented default gains (rt-ctrl laws); --set "
            "changes them for every task."
        ),
    )
    p.add_argument("--laws", metavar="LIST", help="comma-separated control laws (default: all)")
    p.add_argument(
        "--tasks", metavar="LIST", help="comma-separated task names, families or patterns"
    )
    p.add_argument("--quick", action="store_true", help="a few short tasks (about 30 s of wall)")
    p.add_argument("--json", action="store_true", help="print the scorecard as one JSON object")
    p.add_argument("--csv", metavar="FILE", help="write one row per run")
    p.add_argument("--plot", metavar="FILE.png", help="a panel of the errors, laws overlaid")
    p.add_argument("--workers", type=int, metavar="N", help="processes (default: the CPUs)")
    p.add_argument(
        "--scheduler",
        metavar="tcp://HOST:PORT",
        help="run the runs on a Dask cluster (the extra 'cluster'; docs/scale.md)",
    )
    p.add_argument("--list", action="store_true", help="list the laws and tasks, run nothing")
    add_config_args(p, "YAML base configuration (model, encoder, gains); tasks override it")
    progress_arg(p)
    p.set_defaults(func=cmd_compare)


def _split(text: str | None) -> list[str] | None:
    return None if text is None else [s for s in text.split(",") if s.strip()]


def cmd_compare(args: argparse.Namespace) -> int:
    if args.list:
        print(listing())
        return 0
    laws = _split(args.laws)
    patterns = _split(args.tasks)
    n_runs = _count(laws, patterns, args.quick)
    show = not args.no_progress
    bar: contextlib.AbstractContextManager[Any] = (
        ProgressBar(f"compare: {n_runs} runs", n_runs, "run") if show else contextlib.nullcontext()
    )
    ex = make_executor(args.workers, args.scheduler) if args.scheduler else None
    try:
        with bar as progress:
            card = compare(
                laws,
                patterns,
                quick=args.quick,
                config=args.config,
                sets=args.overrides,
                workers=args.workers,
                traces=args.plot is not None,
                progress=progress,
                executor=ex,
            )
    finally:
        if ex is not None:
            ex.close()
    if args.csv:
        card.write_csv(args.csv)
    if args.plot:
        from rt_ctrl.cli.compare_plot import plot_scorecard

        plot_scorecard(card, args.plot)
    if args.json:
        print(json.dumps(finite_or_none(card.to_json()), sort_keys=True, allow_nan=False))
    else:
        print(format_scorecard(card))
    faults = [r for r in card.runs if r.get("fault")]
    for r in faults:
        print(f"rt-ctrl: {r['law']} on {r['task']}: {r['fault']}: {r['fault_reason']}",
              file=sys.stderr)  # fmt: skip
    return 1 if faults else 0


def _count(laws: list[str] | None, patterns: list[str] | None, quick: bool) -> int:
    from rt_ctrl.app.compare import resolve_laws
    from rt_ctrl.app.compare_tasks import select

    return len(resolve_laws(laws)) * len(select(all_tasks(quick), patterns))


def format_table(t: Table, title: str) -> str:
    """A table as text: laws as rows, ``*`` after the best of each column."""
    law_w = max(len("law"), *(len(n) for n in t.rows))
    cells = {
        law: [row[c] + ("*" if law in t.best.get(c, []) else " ") for c in t.columns]
        for law, row in t.rows.items()
    }
    heads = [f"{c} [{t.units[c]}]" if t.units.get(c) else c for c in t.columns]
    widths = [max(len(h), *(len(cells[law][i]) for law in cells)) + 1 for i, h in enumerate(heads)]

    def line(first: str, texts: list[str]) -> str:
        return first.ljust(law_w) + "".join(v.rjust(w) for v, w in zip(texts, widths, strict=True))

    lines = [title, line("law", heads)]
    lines += [line(law, row) for law, row in cells.items()]
    return "\n".join(lines)


def format_scorecard(card: Scorecard) -> str:
    """The text scorecard: per family its table and its headline metric per condition."""
    out = []
    for family, t in card.tables.items():
        shapes = sorted({r["shape"] for r in card.runs if r["family"] == family})
        out.append(format_table(t, f"== {family}: {t.n} tasks per law ({', '.join(shapes)})"))
        bc = card.by_condition.get(family)
        if bc is not None:
            head = t.columns[0]
            out.append(format_table(bc, f"   {head} per condition (worst over the shapes)"))
        out.append("")
    out.append(LEGEND)
    for name, why in card.unavailable.items():
        out.append(f"condition {name} left out: {why}")
    return "\n".join(out)


def listing() -> str:
    """The laws and tasks ``compare`` knows (``--list``)."""
    lines = ["control laws:"]
    for name in CONTROL_LAWS.names():
        cls: Any = CONTROL_LAWS.get(name)
        lines.append(f"  {name:12s} {cls.summary}")
    lines.append("shapes (family):")
    for s in SHAPES:
        lines.append(f"  {s.name:14s} {s.family:9s} {s.duration_s:g} s  {s.doc}")
    lines.append("conditions:")
    gone = unavailable()
    for c in CONDITIONS:
        note = f"  (left out: {gone[c.name]})" if c.name in gone else ""
        lines.append(f"  {c.name:12s} {c.doc}{note}")
    lines.append(f"tasks: {len(all_tasks())} (shape/condition), --quick: {len(all_tasks(True))}")
    return "\n".join(lines)
