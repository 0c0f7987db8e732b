"""Real-time settings (rt_ctrl/runtime/realtime.py, loop.rt.*) and their flags.

Refusals are injected (a setscheduler that raises EPERM, an mlockall that
returns ENOMEM), so the tests do not depend on what this machine allows; the
CLI tests use a refusal every machine makes (a CPU that does not exist).
"""

from __future__ import annotations

import errno
import gc
import os
import subprocess
import sys
from pathlib import Path

import pytest

from rt_ctrl.cli import main
from rt_ctrl.cli.sim_plant_cli import main as sim_plant_main
from rt_ctrl.config import RtConfig, load_config
from rt_ctrl.config.checks import parse_cpu_list
from rt_ctrl.errors import ConfigError, RealtimeError
from rt_ctrl.runtime import realtime
from rt_ctrl.runtime.realtime import RealtimeSession, RtOutcome

linux_only = pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="Linux only")
NO_SUCH_CPU = "1023"  # no machine this runs on has 1024 CPUs: sched_setaffinity says EINVAL


# --------------------------------------------------------------------------- config


@pytest.mark.parametrize(
    ("text", "cpus"),
    [("1", {1}), ("0,2-3", {0, 2, 3}), ("2-2", {2}), (" 0 , 1 ", {0, 1})],
)
def test_cpu_list(text, cpus):
    assert parse_cpu_list(text) == frozenset(cpus)


@pytest.mark.parametrize("text", ["", "a", "1-", "-1", "3-1", "1,,2", "1.5"])
def test_bad_cpu_list_is_a_config_error_naming_the_key(text):
    with pytest.raises(ValueError):
        parse_cpu_list(text)
    if text:  # '' means "leave the affinity as it is"
        with pytest.raises(ConfigError, match=r"loop\.rt\.cpus: expected a CPU"):
            load_config(None, [f"loop.rt.cpus='{text}'"])


def test_rt_section_defaults_off_and_validates():
    rt = load_config(None).loop.rt
    assert rt == RtConfig() and not RealtimeSession(rt).active
    with pytest.raises(ConfigError, match=r"loop\.rt\.priority: expected an integer >= 0"):
        load_config(None, ["loop.rt.priority=-1"])
    with pytest.raises(ConfigError, match=r"loop\.rt\.priority"):
        load_config(None, ["loop.rt.priority=100"])


# --------------------------------------------------------------------------- settings


def _eperm(*_args):
    raise PermissionError(errno.EPERM, "Operation not permitted")


def test_refused_priority_is_a_warning_that_says_how_to_fix_it():
    out = realtime.set_fifo_priority(80, setscheduler=_eperm)
    assert not out.ok and out.setting == "priority"
    assert "SCHED_FIFO 80 refused (Operation not permitted; RLIMIT_RTPRIO" in out.text
    for fix in ("limits.conf", "LimitRTPRIO", "setcap cap_sys_nice"):
        assert fix in out.fix
    assert out.line().startswith("rt-ctrl: rt: warning: priority: ") and "; fix: " in out.line()


def test_priority_taken_says_what_took_effect():
    seen = []
    out = realtime.set_fifo_priority(
        70, setscheduler=lambda pid, pol, par: seen.append((pid, pol, par.sched_priority))
    )
    assert out.ok and out.text == "SCHED_FIFO priority 70"
    assert seen == [(0, os.SCHED_FIFO, 70)]


def test_refused_memory_lock_names_the_limit_and_the_fix():
    out = realtime.lock_memory(mlockall=lambda flags: errno.ENOMEM)
    assert not out.ok
    assert "mlockall refused (Cannot allocate memory; RLIMIT_MEMLOCK" in out.text
    assert "LimitMEMLOCK" in out.fix and "memlock unlimited" in out.fix


def test_memory_lock_asks_for_current_and_future_pages():
    flags = []
    out = realtime.lock_memory(mlockall=lambda f: flags.append(f) or 0)
    assert out.ok and flags == [realtime.MCL_CURRENT | realtime.MCL_FUTURE] == [3]


def test_refused_affinity():
    def einval(pid, cpus):
        raise OSError(errno.EINVAL, "Invalid argument")

    out = realtime.set_affinity(frozenset({5}), setaffinity=einval)
    assert not out.ok and "CPU affinity 5 refused (Invalid argument)" in out.text


def test_freeze_gc_is_undone():
    assert gc.isenabled()
    with RealtimeSession(RtConfig(freeze_gc=True), report=lambda line: None) as s:
        assert not gc.isenabled() and gc.get_freeze_count() > 0
        assert s.outcomes[0].ok
    assert gc.isenabled() and gc.get_freeze_count() == 0


def _refuse_priority(monkeypatch):
    monkeypatch.setattr(
        realtime,
        "set_fifo_priority",
        lambda p: RtOutcome("priority", False, f"SCHED_FIFO {p} refused", realtime.FIX_RTPRIO),
    )


def test_refusal_warns_and_the_run_goes_on(monkeypatch):
    _refuse_priority(monkeypatch)
    lines: list[str] = []
    with RealtimeSession(RtConfig(priority=80, freeze_gc=True), report=lines.append) as s:
        assert not gc.isenabled()  # what did take effect stays in effect
    assert [o.ok for o in s.outcomes] == [False, True]
    assert len(lines) == 2 and lines[0].startswith("rt-ctrl: rt: warning: priority")
    assert gc.isenabled()


def test_refusal_with_require_raises_and_undoes_the_rest(monkeypatch):
    _refuse_priority(monkeypatch)
    cfg = RtConfig(priority=80, freeze_gc=True, require=True)
    session = RealtimeSession(cfg, report=lambda line: None)
    with pytest.raises(RealtimeError, match=r"priority: SCHED_FIFO 80 refused; fix: .*LimitRTPRIO"):
        session.__enter__()
    # freeze_gc is applied after the priority: nothing left behind either way
    assert gc.isenabled() and gc.get_freeze_count() == 0


@linux_only
def test_affinity_is_applied_and_restored():
    before = os.sched_getaffinity(0)
    one = min(before)
    with RealtimeSession(RtConfig(cpus=str(one)), report=lambda line: None) as s:
        assert os.sched_getaffinity(0) == {one}
        assert s.outcomes[0].ok and s.outcomes[0].text == f"pinned to CPU {one}"
    assert os.sched_getaffinity(0) == before


@linux_only
def test_a_cpu_that_does_not_exist_is_refused():
    lines: list[str] = []
    with RealtimeSession(RtConfig(cpus=NO_SUCH_CPU), report=lines.append) as s:
        assert not s.outcomes[0].ok
    assert f"CPU affinity {NO_SUCH_CPU} refused" in lines[0]


# --------------------------------------------------------------------------- commands


def test_default_run_prints_no_rt_line(capsys):
    assert main(["run", "--duration", "0.2"]) == 0
    assert "rt:" not in capsys.readouterr().err


@linux_only
def test_run_flags_map_to_loop_rt(capsys):
    cpu = str(min(os.sched_getaffinity(0)))
    assert main(["run", "--duration", "0.2", "--freeze-gc", "--cpus", cpu]) == 0
    err = capsys.readouterr().err.splitlines()
    assert any(line.startswith("rt-ctrl: rt: freeze_gc: gc frozen") for line in err)
    assert any(line.startswith("rt-ctrl: rt: cpus: ") for line in err)
    assert gc.isenabled()


@linux_only
def test_run_require_rt_refused_exits_3_in_one_line():
    out = subprocess.run(
        [sys.executable, "-m", "rt_ctrl", "run", "--duration", "0.1", "--cpus", NO_SUCH_CPU,
         "--require-rt"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert out.returncode == 3, out.stderr
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith("rt-ctrl: real-time settings refused: cpus: CPU affinity")
    assert "Traceback" not in out.stderr and out.stdout == ""  # no run, no summary


@linux_only
def test_run_without_require_warns_and_runs(capsys):
    assert main(["run", "--duration", "0.2", "--cpus", NO_SUCH_CPU]) == 0
    captured = capsys.readouterr()
    assert "rt-ctrl: rt: warning: cpus:" in captured.err
    assert "final error" in captured.out


@linux_only
def test_sim_plant_require_rt_refused_exits_3(tmp_path, capsys):
    code = sim_plant_main(
        ["serve", "--link-dir", str(tmp_path), "--duration", "0.1", "--cpus", NO_SUCH_CPU,
         "--require-rt"]
    )  # fmt: skip
    assert code == 3
    assert "sim-plant: real-time settings refused: cpus:" in capsys.readouterr().err


def test_sim_plant_ignores_the_controllers_loop_rt(tmp_path, capsys):
    """The config's loop.rt is the controller's; the rig takes only its own flags."""
    cfg = tmp_path / "c.yaml"
    cfg.write_text(f"loop:\n  rt:\n    cpus: '{NO_SUCH_CPU}'\n    require: true\n")
    code = sim_plant_main(
        ["serve", "--config", str(cfg), "--link-dir", str(tmp_path / "dev"), "--duration", "0.05"]
    )
    assert code == 0
    assert "rt:" not in capsys.readouterr().err


@pytest.mark.wallclock
@linux_only
@pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs pseudo-terminals")
def test_sim_plant_serve_reports_each_setting(tmp_path):
    from rt_ctrl.sim_plant.serve import spawn

    cpu = str(min(os.sched_getaffinity(0)))
    hil = Path(__file__).resolve().parent.parent / "configs" / "hil.yaml"
    proc, _ = spawn(hil, tmp_path, "sync", extra_args=("--freeze-gc", "--cpus", cpu))
    proc.terminate()
    proc.wait(10)
    err = [ln for ln in (tmp_path / "serve.err").read_text().splitlines() if " rt: " in ln]
    assert len(err) == 2, err  # one line per setting, the rig's name on each
    assert err[0] == f"sim-plant: rt: cpus: pinned to CPU {cpu}"
    assert err[1].startswith("sim-plant: rt: freeze_gc: gc frozen (")
