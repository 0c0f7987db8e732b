"""rt-ctrl latency: measurement on a fake clock, percentiles, grades, cyclictest parsing.

The measurement runs the real RealtimeClock on an injected clock whose sleeps
overshoot by scripted amounts, so every figure is known exactly; the CLI tests
run on the wall clock for a fraction of a second and check only the shape of
what comes out, never a timing.
"""

from __future__ import annotations

import json
import shutil

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rt_ctrl.cli import main
from rt_ctrl.lab import latency
from rt_ctrl.lab.latency import Histogram, grade, measure, parse_cyclictest_json

US = 1e-6


class FakeTime:
    """Monotonic time that each reading advances by ``tick_s`` (so a spin ends) and whose
    n-th sleep overshoots by ``overshoot[n]`` [s] (default 0)."""

    def __init__(self, overshoot: dict[int, float] | None = None, tick_s: float = 0.25 * US):
        self.t = 100.0
        self.tick_s = tick_s
        self.overshoot = overshoot or {}
        self.sleeps = 0

    def now(self) -> float:
        self.t += self.tick_s
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += dt + self.overshoot.get(self.sleeps, 0.0)
        self.sleeps += 1


def test_a_punctual_clock_is_excellent():
    ft = FakeTime()
    res = measure(1000.0, 0.5, 2e-4, monotonic=ft.now, sleep=ft.sleep)
    s = res.summary()
    assert res.ticks == 500 and res.missed_ticks == 0
    assert s["late_max_us"] < 1.0 and s["late_p99_us"] == 1.0  # the upper edge of bin 0
    assert s["jitter_max_us"] < 1.0
    assert latency.grade_result(res)[0] == "excellent"


def test_a_late_wake_up_within_the_spin_costs_nothing():
    """The clock sleeps to deadline - spin_s, then spins: an overshoot below spin_s is absorbed."""
    ft = FakeTime({10: 150 * US})
    res = measure(1000.0, 0.1, 2e-4, monotonic=ft.now, sleep=ft.sleep)
    assert res.summary()["late_max_us"] < 1.0


def test_a_stall_shows_as_lateness_jitter_and_missed_periods():
    # sleep 50 overshoots by 3.5 ms: it wakes 3.3 ms after its deadline (spin 0.2 ms)
    ft = FakeTime({50: 3500 * US})
    res = measure(1000.0, 0.2, 2e-4, monotonic=ft.now, sleep=ft.sleep)
    s = res.summary()
    # the late tick is handed out 3.3 ms late; the next asks for a deadline 2.3 ms gone
    # (more than a period): the clock skips to the current slot, missing 2 periods
    assert res.missed_ticks == 2
    assert res.ticks + res.missed_ticks == 200
    assert s["late_max_us"] == pytest.approx(3300, abs=2)
    assert s["jitter_max_us"] == pytest.approx(3300, abs=2)
    # slot 53 is handed out at once after slot 50: 3 periods in no time
    assert res.min_jitter_us == pytest.approx(-3000, abs=2)
    assert s["late_p50_us"] == 1.0
    name, why = latency.grade_result(res)
    assert name == "unusable" and "2 period(s) missed" in why


def test_a_late_tick_short_of_a_period_is_graded_by_its_size():
    ft = FakeTime({20: 500 * US})  # 300 us late at 1 kHz: 30 % of the period
    res = measure(1000.0, 0.1, 2e-4, monotonic=ft.now, sleep=ft.sleep)
    assert res.missed_ticks == 0
    assert res.summary()["late_max_us"] == pytest.approx(300, abs=2)
    assert latency.grade_result(res)[0] == "usable"


@pytest.mark.parametrize(
    ("period_us", "worst_us", "name"),
    [
        (1000, 19.9, "excellent"),
        (1000, 20.0, "good"),
        (1000, 49.9, "good"),
        (1000, 50.0, "usable"),
        (1000, 499.0, "usable"),
        (1000, 500.0, "unusable"),
        (250, 6.0, "good"),  # 4 kHz: the bands scale with the period
        (10000, 150.0, "excellent"),
    ],
)
def test_grade_bands_scale_with_the_period(period_us, worst_us, name):
    assert grade(period_us, worst_us)[0] == name


def test_a_missed_period_is_unusable_whatever_the_figures():
    assert grade(1000, 1.0, missed=1)[0] == "unusable"


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0, 30000, allow_nan=False), min_size=1, max_size=200))
def test_histogram_percentiles_bound_the_samples(xs):
    h = Histogram()
    for x in xs:
        h.add(x)
    assert h.n == len(xs)
    ps = [h.percentile(p) for p in (0.0, 50.0, 99.0, 99.9, 100.0)]
    assert ps == sorted(ps)
    if max(xs) < latency.HIST_MAX_US:
        assert ps[-1] == int(max(xs)) + 1  # the upper edge of the highest non-empty bin
    else:  # beyond the 1 us range: the upper edge of a bin 0.2 % wide, never the overflow
        assert max(xs) <= ps[-1] <= max(xs) * (1 + 2.5e-3) + 1
    assert sum(1 for x in xs if x < ps[1] or x >= latency.HIST_MAX_US) >= len(xs) / 2


CYCLICTEST_JSON = {
    "file_version": 1,
    "num_threads": 1,
    "thread": {
        "0": {
            "histogram": {"12": 90, "13": 5, "40": 2},
            "cycles": 100,
            "min": 12,
            "max": 38389,
            "avg": 400.5,
            "cpu": 0,
            "node": 0,
        }
    },
}


def test_cyclictest_json_counts_the_overflow_above_the_histogram():
    ct = parse_cyclictest_json(CYCLICTEST_JSON, ["cyclictest"])
    s = ct.summary()
    assert ct.cycles == 100 and ct.max_us == 38389 and ct.avg_us == 400.5
    assert s["late_p50_us"] == 13.0  # bin 12 -> upper edge 13
    # 3 cycles beyond its -h range: cyclictest does not say how far, so neither do we
    assert s["late_p99_us"] == float("inf")
    with pytest.raises(ValueError, match="no thread"):
        parse_cyclictest_json({"thread": {}}, [])


@settings(max_examples=100, deadline=None)
@given(
    st.recursive(
        st.one_of(st.none(), st.booleans(), st.integers(), st.floats(), st.text(max_size=6)),
        lambda c: st.lists(c, max_size=3) | st.dictionaries(
            st.sampled_from(["thread", "0", "histogram", "cycles", "min", "max", "avg", "12"]),
            c, max_size=4,
        ),
        max_leaves=15,
    )
)  # fmt: skip
def test_odd_cyclictest_json_is_a_value_error(doc):
    try:
        ct = parse_cyclictest_json(doc, [])
    except ValueError:
        return
    assert ct.histogram.n >= 0 and ct.summary()["late_p99_us"] >= 0.0


def test_cyclictest_command_uses_the_same_priority_and_interval():
    cmd = latency.cyclictest_command("ct", 80, 1000, 60.0, "/x.json", cpus="1", lock_memory=True)
    assert cmd[:7] == ["ct", "-q", "-t", "1", "-p", "80", "-i"] and cmd[7] == "1000"
    assert "-D" in cmd and cmd[cmd.index("-D") + 1] == "60"
    assert "--json=/x.json" in cmd and "-m" in cmd and cmd[cmd.index("-a") + 1] == "1"
    assert "--policy=other" in latency.cyclictest_command("ct", 0, 250, 1.0, "/y")


def test_report_puts_cyclictest_beside_ours():
    ft = FakeTime()
    res = measure(1000.0, 0.05, 2e-4, monotonic=ft.now, sleep=ft.sleep)
    ct = parse_cyclictest_json(CYCLICTEST_JSON, ["cyclictest"])
    text = latency.format_report(res, [], ct)
    assert "rt-ctrl" in text and "cyclictest" in text
    assert "38389 us" in text and "cyclictest grade unusable" in text


@pytest.mark.wallclock
def test_cli_json_and_png(tmp_path, capsys):
    png = tmp_path / "lat.png"
    code = main(["latency", "--duration", "0.2", "--json", "--png", str(png), "--freeze-gc"])
    out = json.loads(capsys.readouterr().out)
    assert code == (1 if out["grade"] == "unusable" else 0)
    for key in ("late_p50_us", "late_p99_us", "late_p999_us", "late_max_us", "jitter_max_us"):
        assert out[key] >= 0.0
    assert out["ticks"] + out["missed_ticks"] == 200 and out["period_us"] == 1000.0
    assert out["rt"]["freeze_gc"]["ok"] is True
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.wallclock
def test_cli_text_names_the_grade(capsys):
    main(["latency", "--duration", "0.1", "--rate", "500"])
    out = capsys.readouterr().out
    assert "RealtimeClock at 500 Hz (period 2000 us" in out and "\ngrade " in out


@pytest.mark.wallclock
@pytest.mark.skipif(shutil.which("cyclictest") is None, reason="rt-tests not installed")
def test_cli_runs_cyclictest_first(capsys):
    main(["latency", "--duration", "1", "--json", "--cyclictest"])
    out = json.loads(capsys.readouterr().out)
    ct = out["cyclictest"]
    assert "error" not in ct, ct
    assert ct["cycles"] > 0 and "-i 1000" in ct["command"] and "-p 0" in ct["command"]


@pytest.mark.wallclock
def test_cli_without_cyclictest_says_so_and_still_measures(monkeypatch, capsys):
    monkeypatch.setattr(latency, "cyclictest_path", lambda: None)
    main(["latency", "--duration", "0.05", "--json", "--cyclictest"])
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    assert "install rt-tests" in out["cyclictest"]["error"] and out["ticks"] > 0
    assert "rt-ctrl: cyclictest: cyclictest not found" in captured.err


def test_percentiles_beyond_the_1_us_range_are_measured_values_not_the_overflow_bin():
    """Newcomer 10: `rt-ctrl latency` printed p99.9 as 20001 us, its histogram's overflow."""
    h = Histogram()
    for _ in range(990):
        h.add(50.0)
    for us in (25_000.0, 31_000.0, 47_500.0, 120_000.0) * 2 + (31_000.0,) * 2:
        h.add(us)
    assert h.n == 1000 and h.percentile(50.0) == 51.0
    assert h.percentile(99.9) == pytest.approx(120_000.0, rel=2.5e-3)
    assert h.percentile(99.5) == pytest.approx(31_000.0, rel=2.5e-3)
    assert h.percentile(99.1) == pytest.approx(25_000.0, rel=2.5e-3)
    # another tool's histogram knows only how many lay beyond it
    theirs = Histogram.from_counts({10: 99}, overflow=1, max_us=100)
    assert theirs.percentile(50.0) == 11.0 and theirs.percentile(100.0) == float("inf")
