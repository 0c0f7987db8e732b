"""The desk profile on a loaded PC: the README's quick path for ``--seconds`` beside CPU burners,
with python-can's own logger joined to the shared bus, counting one SYNC per tick.

Starts ``--burners`` busy loops (normal priority), then, as README.md gives them,
``sim-plant serve --config CONFIG --mode MODE [RIG FLAGS]`` (MODE: sync for the desk
profile, whose paced loop needs an arm stepped by SYNC, else wall) and
``rt-ctrl run --config CONFIG --duration S --json --record R [CONTROLLER FLAGS]``, and
beside them ``python -m can.logger -i rtbus -c bus -f F`` (the rig serves its bus on the
shared socket whichever transport the controller uses). Prints the controller's exit
status, its one-line refusal if the preflight refused, the summary's counts (ticks, lost
samples, skipped periods, fault), and from the logger's file: the SYNCs it saw against the
SYNCs the rig's drive got (the bring-up's, one per control tick, the quick stop's), the
SYNC counter's gaps and the largest interval between two SYNCs. The rig's links live in
a private runtime directory of the script's own, so it runs beside another rig.

    python benchmarks/desk_profile.py [--config desk|bus|hil] [--seconds 60] [--burners 2]
        [--rt] (the README's --rt-priority 70/80 --cpus 1 for the rig and the controller)
        [--set k=v ...] (more controller overrides)
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import can
import numpy as np

RIG_RT = ["--rt-priority", "70", "--cpus", "1"]
CONTROLLER_RT = ["--rt-priority", "80", "--cpus", "1"]


def _drained(log: Path, quiet_s: float = 1.5, most_s: float = 60.0) -> None:
    """Wait until the logger's file has stopped growing for ``quiet_s`` [s]."""
    end = time.monotonic() + most_s
    size, still_since = -1, time.monotonic()
    while time.monotonic() < end:
        now_size = log.stat().st_size if log.exists() else 0
        if now_size != size:
            size, still_since = now_size, time.monotonic()
        elif time.monotonic() - still_since >= quiet_s:
            return
        time.sleep(0.25)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="desk")
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--burners", type=int, default=2)
    ap.add_argument("--rt", action="store_true", help="the README's real-time flags")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    a = ap.parse_args()

    tmp = Path(tempfile.mkdtemp(prefix="desk-"))
    runtime = tmp / "run"
    runtime.mkdir(mode=0o700)
    env = {**os.environ, "XDG_RUNTIME_DIR": str(runtime)}
    procs: list[subprocess.Popen] = []
    try:
        for _ in range(a.burners):
            procs.append(subprocess.Popen([sys.executable, "-c", "while True: pass"]))
        mode = "sync" if a.config == "desk" else "wall"
        serve = subprocess.Popen(
            ["sim-plant", "serve", "--config", a.config, "--mode", mode] + (RIG_RT if a.rt else []),
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
            env=env,
        )
        procs.append(serve)
        assert serve.stdout is not None
        ready = json.loads(serve.stdout.readline())
        rig_events: list[dict] = []  # the rig's events, read as they come (its exit: syncs)
        drain = threading.Thread(
            target=lambda: rig_events.extend(json.loads(ln) for ln in serve.stdout or ())
        )
        drain.start()
        log = tmp / "reader.log"
        logger = subprocess.Popen(
            [sys.executable, "-m", "can.logger", "-i", "rtbus", "-c", "bus", "-f", str(log)],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
            env=env,
        )
        procs.append(logger)
        assert logger.stdout is not None
        for line in logger.stdout:  # python-can prints this once the bus is joined
            if line.startswith("Connected to"):
                break
        record = tmp / "run.mcap"
        cmd = ["rt-ctrl", "run", "--config", a.config, "--duration", f"{a.seconds:g}", "--json"]
        cmd += ["--record", str(record)] + (CONTROLLER_RT if a.rt else [])
        for o in a.overrides:
            cmd += ["--set", o]
        print(f"desk: {a.burners} burners on {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}")
        print("desk: " + " ".join(cmd))
        out = subprocess.run(cmd, capture_output=True, text=True, env=env)
        print(f"desk: exit {out.returncode}, load {os.getloadavg()[0]:.2f}")
        _drained(log)  # a logger behind the bus gets the rest from its backlog: let it
        logger.send_signal(signal.SIGINT)
        logger.wait(10)
        for line in out.stderr.splitlines():
            if "rt: " not in line and "WARNING" not in line:
                print("  " + line)
        warnings = [ln for ln in out.stderr.splitlines() if "WARNING" in ln]
        print(
            f"  ({len(warnings)} warning lines)" + (f", last: {warnings[-1]}" if warnings else "")
        )
        if not out.stdout.strip():
            return out.returncode
        s = json.loads(out.stdout)
        keys = ("ticks", "fault", "lost", "bad_samples", "rejected_samples", "skipped_periods")
        keys += ("missed_ticks", "late_ticks", "max_late_us", "p99_late_us", "final_error_rad")
        print("  summary: " + ", ".join(f"{k} {s[k]}" for k in keys))
        syncs = [m for m in can.LogReader(str(log)) if m.arbitration_id == 0x080]
        counters = np.array([m.data[0] for m in syncs if m.data], dtype=int)
        # the counter runs 1..top (0x1019) and starts again at 1
        nxt, prev = counters[1:], counters[:-1]
        gaps = int(np.count_nonzero((nxt != prev + 1) & (nxt != 1)))
        dt = np.diff([m.timestamp for m in syncs]) * 1e3
        serve.terminate()  # its exit event counts the SYNCs the drive got
        serve.wait(10)
        drain.join(10)
        got = [e["syncs"] for e in rig_events if e.get("event") == "exit"]
        print(
            f"  reader ({ready['bus']}): {len(syncs)} SYNCs; the rig's drive got "
            f"{got[0] if got else '?'}; the controller ran {s['ticks']} control ticks (one "
            f"SYNC each, and before them the bring-up's, after them the quick stop's); "
            f"SYNC counter gaps {gaps}; SYNC interval median {np.median(dt):.3f} ms, "
            f"max {dt.max():.3f} ms"
        )
        return out.returncode
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.terminate()
                p.wait(10)


if __name__ == "__main__":
    sys.exit(main())
