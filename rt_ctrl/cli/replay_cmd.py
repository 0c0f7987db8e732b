"""``rt-ctrl replay RECORD``: the bit-exact check, what-if commands, the plant beside the rig."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from typing import Any

from rt_ctrl.app.replay import replay, replay_against_plant, what_if_config
from rt_ctrl.cli.args import add_set_arg
from rt_ctrl.cli.progress import LazyProgressBar, file_progress, progress_arg
from rt_ctrl.files import save_figure
from rt_ctrl.record.csv_table import write_columns
from rt_ctrl.record.reader import read_record

HELP = "replay a run record through the firmware (bit-exact check, what-if, against the plant)"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "replay",
        help=HELP,
        description=(
            "Without options: build the firmware from the record's own configuration, step it "
            "on the recorded samples at the recorded control times (missing samples and "
            "skipped periods as they were) and check that every command comes out identical, "
            "bit for bit (exit 0; 1 if not). With --set: the commands the changed firmware "
            "would have sent on the same samples, open loop, side by side with the recorded "
            "ones. With --plant: the virtual plant in closed loop from the record's start, "
            "beside the recorded run."
        ),
    )
    p.add_argument("path", metavar="RECORD.mcap")
    add_set_arg(p, "change the recorded configuration (repeatable): a what-if replay")
    p.add_argument("--plant", action="store_true", help="closed loop against the virtual plant")
    p.add_argument("--csv", metavar="OUT.csv", help="recorded and replayed values side by side")
    p.add_argument("--plot", metavar="FILE.png", help="recorded and replayed, and the difference")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    progress_arg(p)
    p.set_defaults(func=cmd_replay)


def _print(args: argparse.Namespace, out: dict[str, Any], lines: list[str]) -> None:
    if args.json:
        print(json.dumps(out, sort_keys=True, allow_nan=False))
    else:
        print("\n".join(lines))


#: a replay of this many ticks or more shows its progress: about 10 s of work
PROGRESS_MIN_TICKS = 1_000_000


def _ticks_bar(args: argparse.Namespace, n: int, desc: str):
    if args.no_progress or n < PROGRESS_MIN_TICKS:
        return contextlib.nullcontext()
    return LazyProgressBar(desc, n, "tick")


def cmd_replay(args: argparse.Namespace) -> int:
    with file_progress(args.path, "reading", not args.no_progress) as bar:
        rec = read_record(args.path, bar)
    if rec.truncated:
        print(
            f"rt-ctrl: note: {args.path} is incomplete ({rec.truncated_reason}); "
            f"replaying the {len(rec.ticks)} ticks before that",
            file=sys.stderr,  # stdout may be --json
        )
    if args.plant:
        return _against_plant(args, rec)
    cfg = what_if_config(rec, args.overrides) if args.overrides else None
    with _ticks_bar(args, len(rec.ticks), "replaying") as bar:
        res = replay(rec, cfg, bar)
    out: dict[str, Any] = {
        "record": args.path,
        "ticks": res.n,
        "identical": res.identical,
        "first_difference_tick": res.first_difference,
        "max_abs_difference_nm": res.max_abs_difference_nm,
        "what_if": bool(args.overrides),
        "overrides": list(args.overrides),
    }
    lines = []
    i = res.first_difference
    if args.overrides:
        lines += [
            f"what-if: {' '.join(args.overrides)} on the {res.n} recorded samples, open loop.",
            "The recorded arm did not react to these commands: from the first difference on,",
            "they show what the changed firmware would have sent, not what it would have done.",
            f"{res.identical} of {res.n} commands identical; max |difference| "
            f"{res.max_abs_difference_nm:.6g} Nm",
        ]
    elif i is None:
        lines.append(f"{res.n} of {res.n} commands identical (bit for bit)")
    else:
        lines.append(
            f"{res.identical} of {res.n} commands identical; first difference at tick {i} "
            f"(t = {res.t_s[i]:.6f} s): recorded {res.recorded_u_nm[i]!r} Nm, "
            f"replayed {res.replayed_u_nm[i]!r} Nm"
        )
    if args.csv:
        write_columns(
            args.csv,
            ("t_s", "recorded_u_nm", "replayed_u_nm", "difference_nm"),
            (res.t_s, res.recorded_u_nm, res.replayed_u_nm, res.replayed_u_nm - res.recorded_u_nm),
        )
        out["csv"] = args.csv
        lines.append(f"recorded and replayed commands -> {args.csv}")
    if args.plot:
        _plot_commands(res, args.plot, " ".join(args.overrides) or "the record's own config")
        lines.append(f"plot -> {args.plot}")
    _print(args, out, lines)
    if args.overrides:
        return 0
    return 0 if i is None else 1


def _against_plant(args: argparse.Namespace, rec) -> int:
    cfg = what_if_config(rec, args.overrides)
    with _ticks_bar(args, len(rec.ticks), "simulating the plant") as bar:
        cmp = replay_against_plant(rec, cfg, bar)
    out = {
        "record": args.path,
        "ticks": len(cmp.t_s),
        "q_rms_rad": cmp.q_rms_rad,
        "q_max_rad": cmp.q_max_rad,
        "u_rms_nm": cmp.u_rms_nm,
        "u_max_nm": cmp.u_max_nm,
        "rest_note": cmp.rest_note,
        "overrides": list(args.overrides),
    }
    lines = [
        f"the virtual plant, closed loop from {cmp.start}, "
        f"beside the {len(cmp.t_s)} recorded ticks"
        + (f" (with {' '.join(args.overrides)})" if args.overrides else ""),
        f"q: rms difference {cmp.q_rms_rad:.6g} rad, max {cmp.q_max_rad:.6g} rad",
        f"u: rms difference {cmp.u_rms_nm:.6g} Nm, max {cmp.u_max_nm:.6g} Nm",
    ]
    if cmp.rest_note:
        lines.append(cmp.rest_note)
    if args.csv:
        write_columns(
            args.csv,
            ("t_s", "recorded_q_rad", "simulated_q_rad", "recorded_u_nm", "simulated_u_nm"),
            (cmp.t_s, cmp.recorded_q_rad, cmp.simulated_q_rad, cmp.recorded_u_nm,
             cmp.simulated_u_nm),
        )  # fmt: skip
        lines.append(f"side by side -> {args.csv}")
    if args.plot:
        _plot_plant(cmp, args.plot)
        lines.append(f"plot -> {args.plot}")
    _print(args, out, lines)
    return 0


def _two_panels(**kw: Any):
    """A figure of two panels over control time (matplotlib drawn off-screen)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(2, 1, figsize=(9, 6), sharex=True, **kw)


def _save(fig, axes, title: str, path: str) -> None:
    import matplotlib.pyplot as plt

    axes[-1].set_xlabel("control time t [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def _plot_commands(res, path: str, what: str) -> None:
    fig, (a, b) = _two_panels(height_ratios=[3, 2])
    a.plot(res.t_s, res.recorded_u_nm, "k", lw=0.9, label="recorded u")
    a.plot(res.t_s, res.replayed_u_nm, "C1", lw=0.9, ls="--", label=f"replayed u ({what})")
    a.set_ylabel("torque [Nm]")
    a.legend(loc="upper right")
    diff = res.replayed_u_nm - res.recorded_u_nm
    b.plot(res.t_s, diff, "C3", lw=0.8, label="replayed - recorded")
    b.set_ylabel("difference [Nm]")
    b.legend(loc="upper right")
    _save(fig, (a, b), "replay on the recorded samples (open loop)", path)


def _plot_plant(cmp, path: str) -> None:
    fig, (a, b) = _two_panels()
    a.plot(cmp.t_s, cmp.recorded_q_rad, "k", lw=0.9, label="recorded q")
    a.plot(cmp.t_s, cmp.simulated_q_rad, "C0", lw=0.9, ls="--", label="virtual plant q")
    a.set_ylabel("position [rad]")
    a.legend(loc="upper right", title=f"rms {cmp.q_rms_rad:.3g} rad, max {cmp.q_max_rad:.3g}")
    b.plot(cmp.t_s, cmp.recorded_u_nm, "k", lw=0.8, label="recorded u")
    b.plot(cmp.t_s, cmp.simulated_u_nm, "C1", lw=0.8, ls="--", label="virtual plant u")
    b.set_ylabel("torque [Nm]")
    b.legend(loc="upper right", title=f"rms {cmp.u_rms_nm:.3g} Nm, max {cmp.u_max_nm:.3g}")
    _save(fig, (a, b), "the virtual plant beside the recorded run", path)
