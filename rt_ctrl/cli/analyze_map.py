"""``rt-ctrl analyze map``: the regime map over two configuration keys (class and colour)."""

from __future__ import annotations

import argparse
import math
import os
import time
from typing import Any

import numpy as np

from rt_ctrl.cli.analyze_common import EXIT_OK, analysis_config, common_args
from rt_ctrl.cli.progress import ProgressBar, progress_arg
from rt_ctrl.config import Config
from rt_ctrl.errors import ConfigError
from rt_ctrl.runtime.summary import to_json
from rt_ctrl.simulation import regime_map as rm
from rt_ctrl.simulation.executor import make_executor

JSON_KEYS = (
    "x_key, y_key, x[], y[] (the grid's values), method, transient_s, record_s, executor, "
    "counts{origin, equilibrium_set, limit_cycle, decaying, fault}, label[y][x], "
    "value_rad[y][x] (the rest error |x1| at rest, the cycle's amplitude when moving), "
    'period_s[y][x] (null without a cycle), fault[y][x] (the latched fault or ""), wall_s'
)

#: one character per class in the text map
GLYPHS = {
    rm.cl.ORIGIN: ".", rm.cl.EQUILIBRIUM_SET: "s", rm.cl.LIMIT_CYCLE: "C",
    rm.cl.DECAYING: "d", rm.FAULT: "X",
}  # fmt: skip
#: the text map is printed up to this many columns
TEXT_MAP_MAX = 80


def parse_axis(text: str, cfg: Config, flag: str) -> tuple[str, float, float]:
    """``KEY=LO:HI`` or ``KEY`` (then 0.5 to 1.5 times the configured value)."""
    key, sep, rng = text.partition("=")
    key = key.strip()
    if sep:
        lo_s, colon, hi_s = rng.partition(":")
        try:
            lo, hi = float(lo_s), float(hi_s)
        except ValueError:
            lo = hi = math.nan
        if not colon or not (math.isfinite(lo) and math.isfinite(hi)) or lo == hi:
            raise ConfigError(flag, key, f"KEY=LO:HI with two different numbers, got {text!r}")
        return key, lo, hi
    value = _configured(cfg, key, flag)
    if value == 0.0:
        raise ConfigError(flag, key, "a range KEY=LO:HI (the configured value is 0)")
    return key, 0.5 * value, 1.5 * value


def _configured(cfg: Config, key: str, flag: str) -> float:
    obj: Any = cfg
    for part in key.split("."):
        if not hasattr(obj, part):
            raise ConfigError(flag, key, "a numeric configuration key (see rt-ctrl config show)")
        obj = getattr(obj, part)
    if isinstance(obj, bool) or not isinstance(obj, int | float):
        raise ConfigError(flag, key, f"a numeric key, got {type(obj).__name__}")
    return float(obj)


def parse_grid(text: str) -> tuple[int, int]:
    nx, sep, ny = text.lower().partition("x")
    try:
        out = int(nx), int(ny)
    except ValueError:
        out = (0, 0)
    if not sep or min(out) < 1 or max(out) > 2000:
        raise ConfigError("--grid", "grid", f"NXxNY with 1..2000 each, got {text!r}")
    return out


def text_map(m: rm.RegimeMap) -> list[str]:
    """The classes as characters, y growing upwards."""
    lines = []
    for j in range(m.y.size - 1, -1, -1):
        row = "".join(GLYPHS.get(str(c), "?") for c in m.label[j])
        lines.append(f"{m.y[j]:>10.4g} |{row}")
    lines.append(f"{'':>10s}  {m.x[0]:<.4g} .. {m.x[-1]:.4g} ({m.x_key})")
    return lines


def map_json(m: rm.RegimeMap, executor: str, wall_s: float) -> dict[str, Any]:
    def nan_none(a: np.ndarray) -> list:
        return [[None if not math.isfinite(v) else float(v) for v in row] for row in a]

    return {
        "x_key": m.x_key, "y_key": m.y_key, "x": m.x.tolist(), "y": m.y.tolist(),
        "method": m.method, "transient_s": m.transient_s, "record_s": m.record_s,
        "executor": executor, "counts": m.counts(), "label": m.label.tolist(),
        "value_rad": nan_none(m.value), "period_s": nan_none(m.period_s),
        "fault": m.fault.tolist(), "wall_s": wall_s,
    }  # fmt: skip


def cmd_map(args: argparse.Namespace) -> int:
    cfg = analysis_config(args)
    xk, x0, x1 = parse_axis(args.x, cfg, "--x")
    yk, y0, y1 = parse_axis(args.y, cfg, "--y")
    nx, ny = parse_grid(args.grid)
    xs = np.linspace(x0, x1, nx)
    ys = np.linspace(y0, y1, ny)
    ex = make_executor(args.workers, args.scheduler)
    t0 = time.perf_counter()
    try:
        n = nx * ny
        show = not args.no_progress and n * (args.transient + args.record) >= 200.0
        bar = ProgressBar(f"map: {n} cells", n, "cell") if show else None
        try:
            m = rm.regime_map(
                cfg, xk, xs, yk, ys, method=args.method, transient_s=args.transient,
                record_s=args.record, executor=ex, progress=bar,
            )  # fmt: skip
        finally:
            if bar is not None:
                bar.close()
    finally:
        ex.close()
    wall = time.perf_counter() - t0
    if args.plot:
        from rt_ctrl.cli.analyze_map_plot import plot_map

        plot_map(m, args.plot)
    if args.json:
        print(to_json(map_json(m, ex.name, wall)))
        return EXIT_OK
    print(
        f"regime map of {yk} ({ny}) x {xk} ({nx}), method {m.method}, {m.transient_s:g} s "
        f"transient + {m.record_s:g} s judged, on {ex.name}: {wall:.1f} s"
    )
    counts = m.counts()
    print("  " + ", ".join(f"{GLYPHS[c]} {c} {counts[c]}" for c in rm.CLASSES))
    if nx <= TEXT_MAP_MAX:
        print("\n".join(text_map(m)))
    if args.plot:
        print(f"plot: {args.plot}")
    return EXIT_OK


def register(s: argparse._SubParsersAction, fmt: Any) -> None:
    p = s.add_parser(
        "map",
        help="regime map over two config keys: rest, equilibrium set, limit cycle (PNG, JSON)",
        formatter_class=fmt,
        description=(
            "What the closed loop settles into over a grid of two configuration keys: each\n"
            "cell is the run configuration with --x and --y set, simulated for --transient +\n"
            "--record seconds and classified over the record: origin (at rest at the set-\n"
            "point, within one count), equilibrium_set (at rest off it), limit_cycle (still\n"
            "moving at a steady amplitude: hunting), decaying (still moving, shrinking) or\n"
            "fault (the firmware latched one). The colour: the rest error |x1| at rest, the\n"
            "cycle's amplitude when moving.\n"
            "--method firmware (default): the firmware against the virtual rig at the\n"
            "configured rate and encoder, batched (rt_ctrl/simulation/batched.py: the counts\n"
            "of rt-ctrl run), any numeric keys, pd_fc on Stribeck friction. --method moreau:\n"
            "the seed's continuous loop, keys controller.kp/kd/L/r and plant.q0_rad.\n"
            "The cells run on local processes (--workers) or a Dask cluster (--scheduler);\n"
            "the results are the same on each."
        ),
        epilog="JSON keys: " + JSON_KEYS + "\nexit status: 0; 2 bad usage or config.",
    )
    common_args(p)
    p.add_argument("--x", required=True, metavar="KEY[=LO:HI]",
                   help="the x axis: a numeric config key and its range (default 0.5 to 1.5 "
                   "times the configured value)")  # fmt: skip
    p.add_argument("--y", required=True, metavar="KEY[=LO:HI]", help="the y axis, as --x")
    p.add_argument("--grid", default="20x20", metavar="NXxNY", help="cells (default 20x20)")
    p.add_argument("--method", choices=rm.METHODS, default="firmware",
                   help="firmware (default) or moreau (the continuous loop)")  # fmt: skip
    p.add_argument("--transient", type=float, default=10.0, metavar="S",
                   help="simulated time discarded first [s] (default 10)")  # fmt: skip
    p.add_argument("--record", type=float, default=10.0, metavar="S",
                   help="simulated time classified after it [s] (default 10)")  # fmt: skip
    p.add_argument("--plot", metavar="FILE", help="save the map as a PNG (class and colour)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="N",
                   help="local processes (default: all cpus; 1: in process)")  # fmt: skip
    p.add_argument(
        "--scheduler",
        metavar="tcp://HOST:PORT",
        help="run the cells on a Dask cluster (the extra 'cluster'; docs/scale.md)",
    )
    progress_arg(p)
    p.set_defaults(func=cmd_map)
