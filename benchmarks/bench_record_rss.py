"""Peak memory of `record info`, `record export --csv` and `--mf4` against the record's length.

Makes a 10-minute and a 1-hour record (lockstep runs of the default configuration at
1 kHz with 0.5 counts of encoder noise, so the ticks do not compress to nothing),
then runs each command on each record as its own process, ``--repeat`` times, and
prints the median of the peak RSS (``ru_maxrss`` of the child) and of the wall time.
The commands stream the ticks (rt_ctrl/record/info.py), so the goal is a peak RSS
that does not grow with the record: within 20 MB from 10 minutes to 1 hour.

    python benchmarks/bench_record_rss.py [--minutes 10 60] [--repeat 3] [--keep DIR]
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _child(cmd: list[str]) -> tuple[float, float]:
    """Run ``cmd``; (peak RSS [MB], wall time [s]) of that process alone."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    err = proc.stderr.read().decode() if proc.stderr else ""
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)}: exit {proc.returncode}: {err.strip()[-300:]}")
    return usage.ru_maxrss / 1024.0, wall  # ru_maxrss is in KiB on Linux


def make_record(path: Path, minutes: float) -> None:
    cmd = [
        sys.executable, "-m", "rt_ctrl", "run", "--duration", str(minutes * 60.0),
        "--set", "plant.noise_counts=0.5", "--record", str(path), "--no-progress", "--force",
    ]  # fmt: skip
    subprocess.run(cmd, check=False, stdout=subprocess.DEVNULL)
    if not path.exists():
        raise SystemExit(f"no record made: {' '.join(cmd)}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, nargs="+", default=[10.0, 60.0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--keep", metavar="DIR", help="make the records here and keep them")
    ap.add_argument("--no-mf4", action="store_true", help="leave out the MF4 export")
    args = ap.parse_args(argv)
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench-rss-"))
    work.mkdir(parents=True, exist_ok=True)
    rt = [sys.executable, "-m", "rt_ctrl"]

    def export(fmt: str):
        return lambda rec, out: [
            *rt, "record", "export", str(rec), f"--{fmt}", str(out / f"x.{fmt}"), "--no-progress"
        ]  # fmt: skip

    commands = {
        "record info": lambda rec, out: [*rt, "record", "info", str(rec), "--no-progress"],
        "export --csv": export("csv"),
    }
    if not args.no_mf4:
        commands["export --mf4"] = export("mf4")
    results: dict[tuple[str, float], tuple[float, float]] = {}
    try:
        for minutes in args.minutes:
            rec = work / f"run-{minutes:g}min.mcap"
            if not rec.exists():
                t0 = time.perf_counter()
                make_record(rec, minutes)
                print(f"made {rec.name}: {rec.stat().st_size / 1e6:.1f} MB "
                      f"in {time.perf_counter() - t0:.0f} s", flush=True)  # fmt: skip
            for name, cmd in commands.items():
                rss, wall = [], []
                for _ in range(args.repeat):
                    r, w = _child(cmd(rec, work))
                    rss.append(r)
                    wall.append(w)
                results[(name, minutes)] = (statistics.median(rss), statistics.median(wall))
                print(f"  {name:14s} {minutes:5g} min: peak RSS {statistics.median(rss):7.1f} MB "
                      f"(runs {', '.join(f'{x:.1f}' for x in rss)}), "
                      f"wall {statistics.median(wall):6.1f} s", flush=True)  # fmt: skip
            for f in ("x.csv", "x.mf4"):
                (work / f).unlink(missing_ok=True)
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    lo, hi = min(args.minutes), max(args.minutes)
    print(f"\npeak RSS, median of {args.repeat} (MB): {hi:g} min against {lo:g} min")
    for name in commands:
        a, b = results[(name, lo)][0], results[(name, hi)][0]
        print(f"  {name:14s} {a:7.1f} -> {b:7.1f}  ({b - a:+.1f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
