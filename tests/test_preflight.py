"""The desk profile's preflight (rt_ctrl/lab/preflight.py): measured on a fake clock here."""

from __future__ import annotations

import pytest

from rt_ctrl.config import load_config
from rt_ctrl.errors import HostError
from rt_ctrl.lab import preflight
from rt_ctrl.lab.host import Status
from rt_ctrl.lab.latency import LatencyResult


def _meter(p99_us: float, max_us: float, missed: int = 0):
    def meter(rate_hz: float, duration_s: float, spin_s: float) -> LatencyResult:
        res = LatencyResult(rate_hz, duration_s, spin_s * 1e6)
        for _ in range(99):
            res.lateness.add(1.0)
        res.lateness.add(p99_us)  # one in a hundred: the p99 is this bin
        res.lateness.add(p99_us)
        res.max_late_us, res.missed_ticks, res.ticks = max_us, missed, 101
        return res

    return meter


def test_the_hil_profile_refuses_a_pc_that_cannot_hold_it_in_one_line() -> None:
    cfg = load_config("hil")
    assert cfg.loop.preflight_s > 0 and preflight.slack_us(cfg) == pytest.approx(200.0)
    with pytest.raises(HostError) as exc:
        preflight.check_start(cfg, _meter(6600.0, 7600.0, missed=60))
    text = str(exc.value)
    assert "\n" not in text
    assert "cannot hold loop.rate_hz 1000" in text and "6.6 ms late (p99" in text
    assert "60 period(s) skipped" in text and "may be 200 us late" in text
    if preflight.scheduling() == "normal scheduling":
        assert "--rt-priority 80 --cpus 1" in text
    assert "loop.preflight_s 0 runs anyway" in text
    # against the virtual rig the first fix is the desk profile, which needs no slack
    assert "; fix: the desk profile, --config desk (" in text


def test_the_desk_profile_is_named_against_the_virtual_rig_only() -> None:
    fit = preflight.measure_fit(load_config("bus"), 0.5, _meter(6600.0, 7600.0))
    assert preflight.fixes(load_config("bus"), fit).startswith("the desk profile, --config desk")
    assert "--config desk" not in preflight.fixes(load_config("rig"), fit)  # a real drive
    # the desk profile itself is paced: never measured, never refused
    assert preflight.check_start(load_config("desk"), _meter(1e6, 1e6, 9)) is None
    doc = preflight.check_latency(load_config("desk"), 0.5, _meter(1e6, 1e6, 9))
    assert doc.status is Status.PASS and "loses nothing" in doc.why


def test_a_pc_that_holds_the_loop_runs_and_lockstep_is_never_measured() -> None:
    cfg = load_config("hil")
    fit = preflight.check_start(cfg, _meter(40.0, 150.0))
    assert fit is not None and fit.ok
    assert preflight.check_start(load_config(None), _meter(1e6, 1e6, 9)) is None  # lockstep
    off = load_config("hil", ["loop.preflight_s=0"])
    assert preflight.check_start(off, _meter(1e6, 1e6, 9)) is None


def test_a_slower_rate_is_named_when_it_would_fit() -> None:
    cfg = load_config("hil")
    fit = preflight.measure_fit(cfg, 0.5, _meter(900.0, 1500.0))
    assert not fit.ok
    assert preflight.slower_rate(cfg, fit) == 100.0  # 2 ms of slack at 100 Hz > 2 x 0.9 ms
    assert "--set loop.rate_hz=100 --set loop.read_timeout_s=0.008" in preflight.fixes(cfg, fit)


def test_doctor_recommends_from_the_measured_latency(monkeypatch) -> None:
    cfg = load_config("hil")
    good = preflight.check_latency(cfg, 0.5, _meter(40.0, 150.0))
    assert good.status is Status.PASS and "holds loop.rate_hz 1000 as configured" in good.why
    # normal scheduling too late; SCHED_FIFO (where this process may take it) in time
    calls = []

    def two(rate_hz, duration_s, spin_s):
        calls.append(preflight.scheduling())
        return (_meter(6000.0, 9000.0, 3) if len(calls) == 1 else _meter(60.0, 300.0))(
            rate_hz, duration_s, spin_s
        )

    monkeypatch.setattr(preflight, "scheduling", lambda: "normal scheduling")
    allowed = iter([True])
    monkeypatch.setattr(preflight, "fifo", lambda prio: _yield(next(allowed, False)))
    rt = preflight.check_latency(cfg, 0.5, two)
    assert rt.status is Status.WARN and "only a real-time priority holds this loop" in rt.why
    assert "--rt-priority 80" in rt.fix and rt.fix.startswith("the desk profile")
    bad = preflight.check_latency(cfg, 0.5, _meter(6000.0, 9000.0, 3))
    assert bad.status is Status.FAIL and "cannot hold the loop" in bad.why
    assert preflight.check_latency(load_config(None), 0.5).status is Status.PASS


def _yield(value: bool):
    import contextlib

    @contextlib.contextmanager
    def cm():
        yield value

    return cm()


def test_a_slow_pty_hop_refuses_the_slcan_path_and_names_the_bus() -> None:
    cfg = load_config("hil")
    preflight.check_pty(cfg, lambda: [50.0] * 200)  # 2 x 50 us within 0.8 ms: fine
    with pytest.raises(HostError) as exc:
        preflight.check_pty(cfg, lambda: [50.0] * 190 + [900.0] * 10)
    text = str(exc.value)
    assert "\n" not in text and "pseudo-terminal bytes up to 900 us late" in text
    assert "--config bus" in text and "SCHED_FIFO does not speed up" in text


@pytest.mark.wallclock
def test_the_pty_hop_is_measured_on_a_real_pty() -> None:
    xs = preflight.pty_hop_us(20, 1e-4)
    assert len(xs) == 20 and all(x > 0.0 for x in xs)
