"""Lockstep speed of two commits side by side: an alternating A/B on this machine, in one run.

    python benchmarks/ab_speed.py A B [--rounds 5] [--cases rest,moving,stack]

A and B are git revisions of this repository (``HEAD``, a hash, a tag). Each is checked
out into a temporary work tree and imported from a tree of symlinks in the installed
package's shape (.ci/package_tree.sh), so neither needs installing. Every measurement
is a fresh process running ``rt_ctrl.app.run_config`` on one case and printing the
summary's ``realtime_factor`` (control seconds per wall second of the loop itself); a
revision before ``rt_ctrl.app`` (such as 4fcd9f9, the issue's baseline) runs its own
``python -m rt_ctrl run --json --set ...`` instead, its CPU time from the child's rusage;
rounds alternate A, B, A, B, ... so that a shared machine's drift hits both alike. The
third table is CPU time after a 1 ms run of the case in the same process, so that
fixed costs (imports, the compiled kernel's load) are out of it. ``--native B`` (or
``A``, ``both``) builds that revision's compiled tick (``rt-ctrl native build``, into a
temporary cache) before the rounds and measures it compiled; otherwise every revision
that has one runs its pure modules (``RT_CTRL_NATIVE=0``). ``A`` and ``B`` may be the
same revision: ``HEAD HEAD --native B`` is the compiled tick against the pure one.
Printed: the medians per case and revision, and the ratio B / A of the medians.

Cases (those of issues 19 and 22):

* ``rest``: the default run for 200 s (at rest after about 9 s);
* ``moving``: a sine q_ref of 0.5 rad at 0.2 Hz for 100 s;
* ``stack``: the in-process protocol stack (driver.kind sim_can) for 20 s.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CASES = {
    "rest": ["loop.duration_s=200"],
    "moving": [
        "reference.kind=sine", "reference.amplitude_rad=0.5", "reference.frequency_hz=0.2",
        "loop.duration_s=100",
    ],
    "stack": ["driver.kind=sim_can", "loop.duration_s=20"],
}  # fmt: skip

_RUN = (
    "import json, sys, time\n"
    "from rt_ctrl.app import run_config\n"
    "from rt_ctrl.config import load_config\n"
    "sets = json.loads(sys.argv[1])\n"
    "cfg = load_config(None, sets)\n"
    "c0 = time.process_time()\n"
    "run_config(load_config(None, [*sets, 'loop.duration_s=0.001']))  # the fixed costs\n"
    "c1 = time.process_time()\n"
    "r = run_config(cfg)\n"
    "c2 = time.process_time()\n"
    "print(json.dumps({'rf': r.summary['realtime_factor'], 'fault': r.summary['fault'],\n"
    "                  'rf_cpu': cfg.loop.duration_s / (c2 - c0),\n"
    "                  'rf_cpu_warm': cfg.loop.duration_s / (c2 - c1)}))\n"
)


def checkout(rev: str, where: Path) -> Path:
    """A work tree of ``rev`` at ``where`` and the package tree that imports it."""
    subprocess.run(
        ["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(where), rev], check=True
    )
    if _old_layout(where):  # its packages import from the work tree itself
        return where
    tree = subprocess.run(
        ["bash", str(ROOT / ".ci" / "package_tree.sh"), str(where)],
        capture_output=True, text=True, check=True,
    ).stdout.strip()  # fmt: skip
    return Path(tree)


def _old_layout(tree: Path) -> bool:
    """A revision before rt_ctrl.app (rt_ctrl at the top level, the CLI in tools/)."""
    return not (tree / "rt_ctrl" / "app").is_dir() and (tree / "tools" / "cli.py").is_file()


#: per package tree: the environment of its runs (the compiled tick on or off)
ENV: dict[Path, dict[str, str]] = {}


def tree_env(tree: Path) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(tree), **ENV.get(tree, {"RT_CTRL_NATIVE": "0"})}


def build_native(tree: Path, cache: Path) -> None:
    """The compiled tick of ``tree`` into ``cache``; its runs then load it."""
    env = {**os.environ, "PYTHONPATH": str(tree), "RT_CTRL_NATIVE_DIR": str(cache)}
    env.pop("RT_CTRL_NATIVE", None)
    subprocess.run(
        [sys.executable, "-m", "rt_ctrl", "native", "build"],
        env=env, cwd=tempfile.gettempdir(), check=True,
    )  # fmt: skip
    ENV[tree] = {"RT_CTRL_NATIVE": "1", "RT_CTRL_NATIVE_DIR": str(cache)}


def measure_cli(tree: Path, overrides: list[str]) -> tuple[float, float, float]:
    """:func:`measure` through the old revision's own ``rt-ctrl run --json``."""
    env = tree_env(tree)
    sets = [x for o in overrides for x in ("--set", o)]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    out = subprocess.run(
        [sys.executable, "-m", "rt_ctrl", "run", "--json", *sets],
        capture_output=True, text=True, env=env, cwd=str(tree), check=True,
    )  # fmt: skip
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    res = json.loads(out.stdout)
    if res.get("fault") not in (None, "", "NONE", 0):
        raise RuntimeError(f"the run faulted: {res['fault']}")
    duration = float(res.get("duration_s") or res["ticks"] * res["period_s"])
    return float(res["realtime_factor"]), duration / cpu, math.nan  # no warm run there


def measure(tree: Path, overrides: list[str]) -> tuple[float, float, float]:
    """(realtime factor by the loop's wall time, control seconds per CPU second of the run,
    the same after a 1 ms run of the case in the process: without the fixed costs of
    imports, caches and compiled kernels)."""
    if _old_layout(tree):
        return measure_cli(tree, overrides)
    env = tree_env(tree)
    out = subprocess.run(
        [sys.executable, "-c", _RUN, json.dumps(overrides)],
        capture_output=True, text=True, env=env, cwd=tempfile.gettempdir(), check=True,
    )  # fmt: skip
    res = json.loads(out.stdout.strip().splitlines()[-1])
    if res["fault"]:
        raise RuntimeError(f"the run faulted: {res['fault']}")
    return float(res["rf"]), float(res["rf_cpu"]), float(res["rf_cpu_warm"])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("a", help="the revision before (A)")
    ap.add_argument("b", help="the revision after (B)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument(
        "--native", choices=("none", "A", "B", "both"), default="none",
        help="measure that revision's compiled tick (built first; see the docstring)",
    )  # fmt: skip
    args = ap.parse_args()
    cases = args.cases.split(",")
    with tempfile.TemporaryDirectory() as tmp:
        trees = {}
        try:
            for label, rev in (("A", args.a), ("B", args.b)):
                trees[label] = checkout(rev, Path(tmp) / label)
                if args.native in (label, "both"):
                    build_native(trees[label], Path(tmp) / f"native-{label}")
            got: dict[tuple[str, str], list[float]] = {}
            cpu: dict[tuple[str, str], list[float]] = {}
            warm: dict[tuple[str, str], list[float]] = {}
            for rnd in range(args.rounds):
                for case in cases:
                    for label in ("A", "B") if rnd % 2 == 0 else ("B", "A"):
                        rf, rf_cpu, rf_warm = measure(trees[label], CASES[case])
                        got.setdefault((case, label), []).append(rf)
                        cpu.setdefault((case, label), []).append(rf_cpu)
                        warm.setdefault((case, label), []).append(rf_warm)
                print(f"round {rnd + 1}/{args.rounds} done", file=sys.stderr)
        finally:
            for label in ("A", "B"):
                where = str(Path(tmp) / label)
                subprocess.run(
                    ["git", "-C", str(ROOT), "worktree", "remove", "--force", where],
                    check=False, capture_output=True,
                )  # fmt: skip
    print(f"lockstep speed, median of {args.rounds} alternating rounds")
    print(f"A = {args.a}, B = {args.b}; load average {os.getloadavg()[0]:.1f} at the end")
    print(f"compiled tick (rt-ctrl native): {args.native}")
    for title, table in (
        ("realtime factor (control s per wall s of the loop)", got),
        ("control s per CPU s of the run (less sensitive to other load)", cpu),
        (
            "control s per CPU s after a 1 ms warm-up run (the loop without fixed costs; nan: "
            "an old revision's CLI)",
            warm,
        ),
    ):
        print(f"\n{title}")
        print(f"{'case':8s} {'A':>9s} {'B':>9s} {'B / A':>7s}   (all rounds A | B)")
        for case in cases:
            a, b = table[(case, "A")], table[(case, "B")]
            ma, mb = statistics.median(a), statistics.median(b)
            rounds = " ".join(f"{x:.0f}" for x in a) + " | " + " ".join(f"{x:.0f}" for x in b)
            print(f"{case:8s} {ma:8.1f}x {mb:8.1f}x {mb / ma:7.3f}   ({rounds})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
