"""The stop path of the systemd unit, measured: SIGINT to exit of a recording wall-clock run.

tools/rt-ctrl.service stops the controller with SIGINT (KillSignal) and kills it
TimeoutStopSec later. This starts ``rt-ctrl run --realtime --record-dir DIR`` (the unit's
ExecStart, against the virtual rig in process: driver.kind sim, or sim_can for the CiA
402 stop with its quick stop and SDO fallback), lets it run for each ``--after``
duration, sends SIGINT and times the exit: the drive's stop, the record finished (its
summary and footer written), the summary printed. Prints every time, the median and
the largest; the unit's TimeoutStopSec must be well above the largest.

    python benchmarks/bench_stop.py [--after 5 60] [--repeat 3] [--driver sim sim_can]
"""

from __future__ import annotations

import argparse
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rt_ctrl.record.reader import read_record


def one(after_s: float, driver: str, work: Path) -> tuple[float, int, bool]:
    """(seconds from SIGINT to exit, exit status, record complete)."""
    d = work / f"{driver}-{after_s:g}-{time.monotonic_ns()}"
    cmd = [
        sys.executable, "-m", "rt_ctrl", "run", "--realtime", "--duration", "36000",
        "--set", f"driver.kind={driver}", "--record-dir", str(d), "--no-progress",
    ]  # fmt: skip
    # as systemd starts a service: SIGINT at its default (a shell's background job has it
    # ignored, and rt-ctrl keeps a signal ignored at its start ignored, as nohup asks)
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    assert proc.stderr is not None
    line = proc.stderr.readline()  # "rt-ctrl: drive enabled; running ..."
    if "drive enabled" not in line:
        proc.kill()
        raise SystemExit(f"no start: {line.strip()} {proc.stderr.read()[-300:]}")
    time.sleep(after_s)
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    proc.wait()
    dt = time.monotonic() - t0
    recs = list(d.glob("run-*.mcap"))
    # the controller ended the record itself: summary and footer written, nothing cut
    ok = bool(recs) and read_record(recs[0]).complete
    return dt, proc.returncode, ok


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--after", type=float, nargs="+", default=[5.0, 60.0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--driver", nargs="+", default=["sim", "sim_can"])
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="bench-stop-"))
    worst = 0.0
    for driver in args.driver:
        for after in args.after:
            times = []
            for _ in range(args.repeat):
                dt, code, ok = one(after, driver, work)
                times.append(dt)
                print(f"  {driver:7s} SIGINT after {after:5g} s: exit {code} in {dt * 1e3:7.1f} ms,"
                      f" record finished with its summary: {ok}", flush=True)  # fmt: skip
            worst = max(worst, *times)
            print(f"{driver:7s} after {after:5g} s: median {statistics.median(times) * 1e3:.1f} ms,"
                  f" max {max(times) * 1e3:.1f} ms", flush=True)  # fmt: skip
    print(f"largest SIGINT-to-exit: {worst * 1e3:.1f} ms (records in {work})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
