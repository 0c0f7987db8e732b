"""Latency self-test: the loop's own :class:`~rt_ctrl.runtime.loop.RealtimeClock`, no device.

:func:`measure` paces the realtime clock at the configured rate for a duration
and records, per tick, the wake-up lateness (the time the clock handed the tick
out minus its absolute deadline ``t0 + k * period``) and the period jitter (the
interval between two wake-ups minus the nominal interval), in 1 us bins. A tick
the clock skipped (it was a whole period or more behind) is counted as missed,
and its lateness is taken against the deadline it missed, so a stall shows in
the maximum. :func:`grade` rates the worst of the two maxima against the
period, like LinuxCNC's latency-test (see :data:`GRADES`). :func:`run_cyclictest`
runs rt-tests' cyclictest at the same priority and interval for comparison.

Lateness and jitter are in microseconds throughout; lateness >= 0, jitter is
signed (negative: the interval was short).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from rt_ctrl.files import save_figure
from rt_ctrl.runtime.loop import RealtimeClock

#: Histogram range [us]: 1 us bins from 0 to HIST_MAX_US; the last bin holds the rest.
HIST_MAX_US = 20000

#: Grades of the worst lateness or jitter as a fraction of the period, best first:
#: (name, upper bound as a fraction of the period, meaning). LinuxCNC's latency-test
#: page (docs/src/install/latency-test.adoc) rates the max jitter of its threads:
#: below 20 us very nice, 20-50 us good, 50-500 us usable only with the motion done
#: by hardware (a Mesa card), above 500 us unacceptable; and "if the servo-thread has
#: a period of 1 ms, latency of 100-200 us can still be used". Scaled to the period
#: (those figures against the 1 ms servo thread are 2 %, 5 % and 50 %): the drive does
#: the fast part here, as the hardware card does there, and the tick must still get its
#: TPDO back within the period, which a wake-up later than half of it does not leave
#: room for. Any missed period is "unusable" whatever the figures.
GRADES: tuple[tuple[str, float, str], ...] = (
    ("excellent", 0.02, "worst < 2 % of the period (LinuxCNC: < 20 us of 1 ms)"),
    ("good", 0.05, "worst < 5 % of the period (LinuxCNC: 20-50 us of 1 ms)"),
    ("usable", 0.5, "worst < 50 % of the period: leaves room for the SYNC->TPDO round trip"),
    ("unusable", math.inf, "worst >= 50 % of the period, or a period missed"),
)


#: beyond HIST_MAX_US, bins grow by this factor (HdrHistogram's idea: a relative
#: precision of 0.2 % whatever the size, in a few hundred bins up to seconds)
_GROWTH = 1.0 + 1.0 / 512


class Histogram:
    """Counts in 1 us bins from 0 to :data:`HIST_MAX_US`, and above it in bins 0.2 % wide,
    so every percentile is a measured value to its bin's upper edge, never the overflow.

    ``counts[max_us]`` is the number above the 1 us range (for plots); ``above`` holds them
    by their logarithmic bin. A histogram made from another tool's counts
    (:meth:`from_counts`) knows only how many lay beyond its range: a percentile among
    those is ``math.inf`` (beyond the range, value unknown)."""

    def __init__(self, max_us: int = HIST_MAX_US) -> None:
        self.counts = [0] * (max_us + 1)
        self.max_us = max_us
        self.above: dict[int, int] = {}
        self._unknown_above = 0

    @property
    def n(self) -> int:
        return sum(self.counts)

    def add(self, us: float) -> None:
        i = int(us)
        if i < self.max_us:
            self.counts[i if i >= 0 else 0] += 1
            return
        self.counts[self.max_us] += 1
        b = int(math.log(us / self.max_us) / math.log(_GROWTH)) if us > self.max_us else 0
        self.above[b] = self.above.get(b, 0) + 1

    def percentile(self, p: float) -> float:
        """The p-th percentile (0..100) [us], to the upper edge of its bin."""
        n = self.n
        if n == 0:
            return 0.0
        want, seen = p / 100.0 * n, 0
        for i, c in enumerate(self.counts[: self.max_us]):
            seen += c
            if c and seen >= want:
                return float(i + 1)
        if self._unknown_above:
            seen += self._unknown_above
            if seen >= want:
                return math.inf
        for b in sorted(self.above):
            seen += self.above[b]
            if seen >= want:
                return self.max_us * _GROWTH ** (b + 1)
        return math.inf

    @classmethod
    def from_counts(cls, counts: dict[int, int], overflow: int, max_us: int) -> Histogram:
        h = cls(max_us)
        for us, c in counts.items():
            h.counts[min(max(us, 0), max_us)] += c
        h.counts[max_us] += overflow
        h._unknown_above = h.counts[max_us]
        return h


@dataclass
class LatencyResult:
    """What :func:`measure` saw; times in microseconds."""

    rate_hz: float
    duration_s: float
    spin_us: float
    ticks: int = 0
    missed_ticks: int = 0
    lateness: Histogram = field(default_factory=Histogram)
    jitter: Histogram = field(default_factory=Histogram)  #: of |interval - period|
    max_late_us: float = 0.0
    max_jitter_us: float = 0.0  #: the largest positive jitter (a long interval)
    min_jitter_us: float = 0.0  #: the most negative jitter (a short interval)
    sum_late_us: float = 0.0
    wall_s: float = 0.0

    @property
    def period_us(self) -> float:
        return 1e6 / self.rate_hz

    def summary(self) -> dict[str, float | int]:
        """Percentiles and maxima [us] and tick counts, JSON-ready."""
        lat, jit = self.lateness, self.jitter
        return {
            "rate_hz": self.rate_hz,
            "period_us": self.period_us,
            "duration_s": self.duration_s,
            "spin_us": self.spin_us,
            "ticks": self.ticks,
            "missed_ticks": self.missed_ticks,
            "late_mean_us": self.sum_late_us / self.ticks if self.ticks else 0.0,
            "late_p50_us": lat.percentile(50.0),
            "late_p99_us": lat.percentile(99.0),
            "late_p999_us": lat.percentile(99.9),
            "late_max_us": self.max_late_us,
            "jitter_p99_us": jit.percentile(99.0),
            "jitter_p999_us": jit.percentile(99.9),
            "jitter_max_us": max(self.max_jitter_us, -self.min_jitter_us),
            "jitter_min_us": self.min_jitter_us,
            "wall_s": self.wall_s,
        }


def measure(
    rate_hz: float,
    duration_s: float,
    spin_s: float = 2e-4,
    *,
    monotonic: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> LatencyResult:
    """Pace a :class:`RealtimeClock` for ``duration_s`` [s] and record its lateness and jitter.

    ``monotonic`` and ``sleep`` go to the clock (tests give it a fake clock). The
    wake-up time of a tick is the clock's own last reading of ``monotonic``, the
    one that ended its wait: what the loop sees, without this test's overhead.
    """
    last = [0.0]

    def now() -> float:
        v = monotonic()
        last[0] = v
        return v

    clock = RealtimeClock(rate_hz, spin_s=spin_s, late_threshold_s=0.0, monotonic=now, sleep=sleep)
    res = LatencyResult(rate_hz, duration_s, spin_s * 1e6)
    n = max(1, round(duration_s * rate_hz))
    period = clock.period_s
    lat_add, jit_add = res.lateness.add, res.jitter.add
    wall0 = time.perf_counter()
    clock.start()
    t0 = last[0]
    k, prev_k, prev_wake = 0, -1, 0.0
    max_late = max_jit = min_jit = sum_late = 0.0
    ticks = 0
    while k < n:
        got, _ = clock.wait(k)
        if got >= n:  # a stall skipped past the end: those periods were not run either
            break
        wake = last[0]
        late_us = (wake - (t0 + k * period)) * 1e6  # against the deadline asked for
        lat_add(late_us)
        sum_late += late_us
        if late_us > max_late:
            max_late = late_us
        if prev_k >= 0:
            jit_us = (wake - prev_wake - (got - prev_k) * period) * 1e6
            jit_add(abs(jit_us))
            if jit_us > max_jit:
                max_jit = jit_us
            elif jit_us < min_jit:
                min_jit = jit_us
        prev_k, prev_wake = got, wake
        ticks += 1
        k = got + 1
    res.wall_s = time.perf_counter() - wall0
    res.ticks = ticks
    res.missed_ticks = n - ticks  # the clock counts skips past the end too: not periods here
    res.max_late_us, res.max_jitter_us, res.min_jitter_us = max_late, max_jit, min_jit
    res.sum_late_us = sum_late
    return res


def grade(period_us: float, worst_us: float, missed: int = 0) -> tuple[str, str]:
    """(grade, why) of the worst lateness or jitter [us] against the period [us]."""
    if missed:
        return "unusable", f"{missed} period(s) missed"
    frac = worst_us / period_us
    for name, bound, meaning in GRADES:
        if frac < bound:
            return (
                name,
                f"worst {worst_us:.0f} us = {100 * frac:.1f} % of {period_us:.0f} us: {meaning}",
            )
    raise AssertionError("unreachable: the last grade has no bound")  # pragma: no cover


def grade_result(res: LatencyResult) -> tuple[str, str]:
    s = res.summary()
    return grade(res.period_us, max(s["late_max_us"], s["jitter_max_us"]), res.missed_ticks)


# --------------------------------------------------------------------------- cyclictest


@dataclass
class CyclictestResult:
    """cyclictest's figures [us] from its --json output (its latency: wake-up minus deadline)."""

    command: list[str]
    cycles: int
    min_us: float
    avg_us: float
    max_us: float
    histogram: Histogram

    def summary(self) -> dict[str, float | int | str]:
        h = self.histogram
        return {
            "command": " ".join(self.command),
            "cycles": self.cycles,
            "late_mean_us": self.avg_us,
            "late_p50_us": h.percentile(50.0),
            "late_p99_us": h.percentile(99.0),
            "late_p999_us": h.percentile(99.9),
            "late_max_us": self.max_us,
        }


def cyclictest_path() -> str | None:
    return shutil.which("cyclictest")


def cyclictest_command(
    exe: str, priority: int, interval_us: int, duration_s: float, json_path: str,
    cpus: str = "", lock_memory: bool = False,
) -> list[str]:  # fmt: skip
    """cyclictest, one thread, at ``priority`` (0 = SCHED_OTHER) and ``interval_us``.

    ``--default-system``: cyclictest leaves power management alone (by default it
    holds /dev/cpu_dma_latency at 0), so it measures the machine as our loop meets it.
    """
    cmd = [
        exe, "-q", "-t", "1", "-p", str(priority), "-i", str(interval_us),
        "-D", str(max(1, round(duration_s))), "-h", str(HIST_MAX_US),
        "--default-system", f"--json={json_path}",
    ]  # fmt: skip
    if priority == 0:
        cmd.append("--policy=other")
    if cpus:
        cmd += ["-a", cpus]
    if lock_memory:
        cmd.append("-m")
    return cmd


def parse_cyclictest_json(data: dict, command: Sequence[str]) -> CyclictestResult:
    """The first thread's figures from cyclictest's --json document (ValueError if odd)."""
    threads = data.get("thread") if isinstance(data, dict) else None
    if not isinstance(threads, dict) or not threads:
        raise ValueError("cyclictest --json output has no thread")
    try:
        th = threads[sorted(threads)[0]]
        counts = {int(k): int(v) for k, v in (th.get("histogram") or {}).items()}
        cycles = int(th.get("cycles", 0))
        overflow = max(0, cycles - sum(counts.values()))  # beyond -h: not in the histogram
        return CyclictestResult(
            list(command),
            cycles,
            float(th.get("min", 0)),
            float(th.get("avg", 0.0)),
            float(th.get("max", 0)),
            Histogram.from_counts(counts, overflow, HIST_MAX_US),
        )
    except (AttributeError, TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"cyclictest --json output not understood: {exc}") from None


def run_cyclictest(
    priority: int, interval_us: int, duration_s: float, cpus: str = "", lock_memory: bool = False
) -> CyclictestResult:
    """Run cyclictest (rt-tests) and parse its figures; RuntimeError if it is missing or fails."""
    exe = cyclictest_path()
    if exe is None:
        raise RuntimeError("cyclictest not found: install rt-tests (apt-get install rt-tests)")
    fd, json_path = tempfile.mkstemp(prefix="rt-ctrl-cyclictest-", suffix=".json")
    os.close(fd)
    try:
        cmd = cyclictest_command(
            exe, priority, interval_us, duration_s, json_path, cpus, lock_memory
        )
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=duration_s + 30)
        if proc.returncode != 0:
            err = (proc.stderr or proc.stdout).strip().splitlines()
            raise RuntimeError(
                f"cyclictest exited {proc.returncode}: {err[-1] if err else '(no output)'}"
            )
        with open(json_path, encoding="utf-8") as fh:
            return parse_cyclictest_json(json.load(fh), cmd)
    finally:
        os.unlink(json_path)


# --------------------------------------------------------------------------- output


def format_report(
    res: LatencyResult, rt_lines: Sequence[str] = (), ct: CyclictestResult | None = None
) -> str:
    """The figures as text: ours beside cyclictest's, then the grade."""
    s = res.summary()
    rows = [
        ("ticks", f"{s['ticks']}", f"{ct.cycles}" if ct else ""),
        ("missed periods", f"{s['missed_ticks']}", ""),
        ("lateness mean", f"{s['late_mean_us']:.1f} us", f"{ct.avg_us:.1f} us" if ct else ""),
    ]
    cts = ct.summary() if ct else {}
    for key, label in (("late_p50_us", "p50"), ("late_p99_us", "p99"), ("late_p999_us", "p99.9")):
        theirs = float(cts[key]) if ct else 0.0
        rows.append((
            f"lateness {label}", f"{s[key]:.0f} us",
            "" if not ct
            else f"{theirs:.0f} us" if math.isfinite(theirs) else "beyond its histogram",
        ))  # fmt: skip
    rows.append(("lateness max", f"{s['late_max_us']:.0f} us", f"{ct.max_us:.0f} us" if ct else ""))
    rows += [
        ("period jitter p99", f"{s['jitter_p99_us']:.0f} us", ""),
        ("period jitter p99.9", f"{s['jitter_p999_us']:.0f} us", ""),
        (
            "period jitter max",
            f"{s['jitter_max_us']:.0f} us  (shortest {s['jitter_min_us']:+.0f} us)",
            "",
        ),
    ]
    name, why = grade_result(res)
    head = (
        f"latency test: RealtimeClock at {res.rate_hz:g} Hz (period {res.period_us:.0f} us, "
        f"spin {res.spin_us:.0f} us), {res.duration_s:g} s, no device"
    )
    lines = [head, *rt_lines]
    if ct:
        lines.append(f"{'':22}{'rt-ctrl':>28}  {'cyclictest':>12}")
        lines += [f"{a:22}{b:>28}  {c:>12}" for a, b, c in rows]
    else:
        lines += [f"{a:22}{b}" for a, b, _ in rows]
    lines.append(f"grade            {name}  ({why})")
    if ct:
        ct_name, ct_why = grade(res.period_us, ct.max_us)
        lines.append(f"cyclictest grade {ct_name}  ({ct_why})")
    return "\n".join(lines)


def _log_bins(h: Histogram, edges: Sequence[float]) -> list[int]:
    """Counts of the 1 us histogram ``h`` summed into bins [edges[i], edges[i+1]) [us]."""
    out = [0] * (len(edges) - 1)
    j = 0
    for us, c in enumerate(h.counts):
        if not c:
            continue
        x = us + 0.5
        while j < len(out) - 1 and x >= edges[j + 1]:
            j += 1
        if x >= edges[0]:
            out[j] += c
    return out


def plot_histogram(
    res: LatencyResult, path: str, ct: CyclictestResult | None = None, title: str = ""
) -> None:
    """The lateness histogram as PNG: ticks per bin (log) over lateness [us] (log bins),
    over the grade bands, with p99 and max marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    period = res.period_us
    s = res.summary()
    top = max(s["late_max_us"], ct.max_us if ct else 0.0, period)
    xmax = min(float(HIST_MAX_US + 1), top * 1.5)
    edges = [0.5, 1.0]  # the first bin: under 1 us (a tick the spin caught in time)
    while edges[-1] < xmax:
        edges.append(edges[-1] * 1.12)  # 20 bins a decade
    fig, ax = plt.subplots(figsize=(9.5, 5), constrained_layout=True)
    colors = {"excellent": "#cdebcd", "good": "#e7f2c4", "usable": "#fbe9c2", "unusable": "#f4cccc"}
    lo = edges[0]
    for name, bound, _ in GRADES:
        hi = min(bound * period, edges[-1])
        label = f"{name} (< {bound * period:.0f} us)" if math.isfinite(bound) else name
        if hi > lo:
            ax.axvspan(lo, hi, color=colors[name], zorder=0, label=label)
        lo = hi
    ours = _log_bins(res.lateness, edges)
    ax.stairs(
        ours, edges, color="#1f4e9c", lw=1.6, label=f"rt-ctrl RealtimeClock, {res.ticks} ticks"
    )
    ax.axvline(max(s["late_p99_us"], 0.6), color="#1f4e9c", ls="--", lw=1)
    ax.axvline(max(s["late_max_us"], 0.6), color="#1f4e9c", ls=":", lw=1.2)
    if ct:
        theirs = _log_bins(ct.histogram, edges)
        ax.stairs(theirs, edges, color="#c0392b", lw=1.3, label=f"cyclictest, {ct.cycles} cycles")
        ax.axvline(max(float(ct.summary()["late_p99_us"]), 0.6), color="#c0392b", ls="--", lw=1)
        ax.axvline(max(ct.max_us, 0.6), color="#c0392b", ls=":", lw=1.2)
    ax.axvline(period, color="k", lw=0.8)
    ax.text(period, 0.02, " period", transform=ax.get_xaxis_transform(), va="bottom", fontsize=8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(edges[0], edges[-1])
    ax.set_ylim(0.7, None)
    ax.set_xlabel("wake-up lateness [us]   (dashed: p99, dotted: max)")
    ax.set_ylabel("ticks per bin")
    name = grade_result(res)[0]
    ax.set_title(
        (title + "\n" if title else "")
        + f"{res.rate_hz:g} Hz, {res.duration_s:g} s, spin {res.spin_us:.0f} us: "
        f"p50 {s['late_p50_us']:.0f}, p99 {s['late_p99_us']:.0f}, "
        f"p99.9 {s['late_p999_us']:.0f}, max {s['late_max_us']:.0f} us, "
        f"{res.missed_ticks} missed; grade {name}",
        fontsize=10,
    )
    ax.legend(fontsize=8, loc="upper right", framealpha=0.9)
    ax.grid(True, which="major", alpha=0.35)
    save_figure(fig, path, dpi=110)
    plt.close(fig)
