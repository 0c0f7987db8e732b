"""The lab files in tools/ agree with the commands and checks they go with.

The systemd unit's command lines parse with rt-ctrl's own parser and give RT
settings its limits allow; the udev rule sets the latency timer doctor wants;
every tools/ file a fix text names exists.
"""

from __future__ import annotations

import configparser
import re
import shlex
import subprocess
from pathlib import Path

import pytest
from default_signals import default_signals

from rt_ctrl.cli import build_parser
from rt_ctrl.cli.rt_args import rt_overrides
from rt_ctrl.config import load_config
from rt_ctrl.config.checks import parse_cpu_list
from rt_ctrl.lab import doctor
from rt_ctrl.runtime import realtime

ROOT = Path(__file__).resolve().parent.parent
TOOLS = ROOT / "tools"


def _unit() -> configparser.RawConfigParser:
    unit = configparser.RawConfigParser(strict=False)
    unit.optionxform = str  # type: ignore[assignment,method-assign]
    unit.read(TOOLS / "rt-ctrl.service")
    return unit


def _rt_of(command: str):
    argv = shlex.split(command)[1:]  # drop the executable
    argv[argv.index("--config") + 1] = str(ROOT / "configs" / "rig.yaml")
    args = build_parser().parse_args(argv)
    return load_config(args.config, [*args.overrides, *rt_overrides(args)]).loop.rt


def test_unit_commands_parse_and_fit_the_units_limits():
    svc = _unit()["Service"]
    run_rt = _rt_of(svc["ExecStart"])
    pre_rt = _rt_of(svc["ExecStartPre"])
    assert run_rt == pre_rt  # the doctor checks the settings the run will ask for
    assert run_rt.require and run_rt.lock_memory and run_rt.freeze_gc
    assert 1 <= run_rt.priority <= int(svc["LimitRTPRIO"])
    assert svc["LimitMEMLOCK"] == "infinity"
    assert parse_cpu_list(run_rt.cpus) <= parse_cpu_list(svc["CPUAffinity"])
    assert svc["KillSignal"] == "SIGINT" and svc["Restart"] == "no"
    assert "--probe" in svc["ExecStartPre"] and svc["ExecStartPre"].split()[1] == "doctor"


def test_udev_rule_sets_the_latency_timer_doctor_asks_for():
    text = (TOOLS / "99-rt-ctrl.rules").read_text()
    rule = [ln for ln in text.splitlines() if "latency_timer" in ln and not ln.startswith("#")]
    assert len(rule) == 1
    assert f'ATTR{{latency_timer}}="{doctor.MAX_LATENCY_TIMER_MS}"' in rule[0]
    assert 'SYMLINK+="rt-ctrl-encoder"' in text


def test_can_up_script_is_valid_shell_and_sets_what_doctor_checks():
    subprocess.run(["sh", "-n", str(TOOLS / "can-up.sh")], check=True)
    text = (TOOLS / "can-up.sh").read_text()
    assert "bitrate" in text and "txqueuelen" in text and "restart-ms" in text
    assert int(re.search(r"TXQUEUELEN=\$\{3:-(\d+)\}", text).group(1)) >= doctor.MIN_TXQUEUELEN


def test_fix_texts_name_files_that_exist():
    texts = [realtime.FIX_RTPRIO, realtime.FIX_MEMLOCK]
    texts += [p.read_text() for p in Path(doctor.__file__).parent.glob("doctor*.py")]
    texts.append((ROOT / "docs" / "lab.md").read_text())
    named = {m for t in texts for m in re.findall(r"tools/[\w.@-]+\w", t)}
    assert {"tools/can-up.sh", "tools/99-rt-ctrl.rules", "tools/rt-ctrl.service"} <= named
    for rel in named:
        assert (ROOT / rel).exists(), rel


def test_lab_files_are_written_from_the_installation(tmp_path, capsys):
    """Newcomer 6: doctor's fixes name tools/*.sh, the udev rule, the systemd unit and
    docs/lab.md, which a wheel did not ship; `rt-ctrl lab-files --out DIR` writes them."""
    import os
    from pathlib import Path

    from rt_ctrl.cli import main
    from rt_ctrl.lab.files import LAB_FILES

    root = Path(__file__).resolve().parent.parent
    assert main(["lab-files", "--out", str(tmp_path / "lab")]) == 0
    for name in LAB_FILES:
        assert (tmp_path / "lab" / name).read_bytes() == (root / name).read_bytes(), name
    assert os.access(tmp_path / "lab" / "tools" / "can-up.sh", os.X_OK)
    assert main(["lab-files", "--out", str(tmp_path / "lab")]) == 2  # nothing overwritten
    assert "exists: expected a new file (--force replaces it)" in capsys.readouterr().err
    assert main(["lab-files", "--out", str(tmp_path / "lab"), "--force"]) == 0
    victim = tmp_path / "victim"
    victim.write_text("mine")
    planted = tmp_path / "planted"
    (planted / "tools").mkdir(parents=True)
    (planted / "tools" / "can-up.sh").symlink_to(victim)
    assert main(["lab-files", "--out", str(planted), "--force"]) == 2  # a link is refused
    assert victim.read_text() == "mine"


def test_unit_is_hardened_and_keeps_a_record_per_start():
    svc = _unit()["Service"]
    for key, value in (
        ("NoNewPrivileges", "yes"), ("ProtectSystem", "strict"), ("ProtectHome", "yes"),
        ("PrivateTmp", "yes"), ("StateDirectory", "rt-ctrl"),
    ):  # fmt: skip
        assert svc[key] == value, key
    # no capability beyond what SCHED_FIFO and mlock could need, none granted
    assert set(svc["CapabilityBoundingSet"].split()) <= {"CAP_SYS_NICE", "CAP_IPC_LOCK"}
    assert svc["AmbientCapabilities"] == ""
    assert "RestrictRealtime" not in svc  # the loop runs SCHED_FIFO
    run = shlex.split(svc["ExecStart"])
    assert run[run.index("--record-dir") + 1] == "${STATE_DIRECTORY}"
    assert "--log" not in run and "--record" not in run  # nothing overwritten at a start
    # the stop path (quick stop, record finished, summary) fits with room to spare:
    # benchmarks/bench_stop.py measures it at well under a second
    assert int(svc["TimeoutStopSec"]) >= 10


def test_unit_passes_systemd_analyze_verify(tmp_path):
    import shutil
    import sys

    if shutil.which("systemd-analyze") is None:
        pytest.skip("no systemd-analyze here")
    text = (
        (TOOLS / "rt-ctrl.service")
        .read_text()
        .replace("/opt/rt-ctrl/venv/bin/rt-ctrl", sys.executable)
    )  # the unit's own executable is the lab PC's
    unit = tmp_path / "rt-ctrl.service"
    unit.write_text(text)
    out = subprocess.run(
        ["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60
    )
    lines = [ln for ln in (out.stdout + out.stderr).splitlines() if "rt-ctrl.service" in ln]
    assert not lines, lines  # no unknown key, no bad value


@pytest.mark.wallclock
def test_the_units_stop_path_fits_its_timeout(tmp_path):
    """SIGINT (the unit's KillSignal) to a recording wall-clock run: the drive stopped, the
    record finished with its summary, exit 130, all within TimeoutStopSec (the design's
    bound; the time it takes is benchmarks/bench_stop.py's business)."""
    import signal
    import sys
    import time

    from rt_ctrl.record.reader import read_record

    timeout_s = int(_unit()["Service"]["TimeoutStopSec"])
    proc = subprocess.Popen(
        [sys.executable, "-m", "rt_ctrl", "run", "--realtime", "--duration", "3600",
         "--record-dir", str(tmp_path), "--no-progress"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=default_signals,  # as systemd starts the unit, whatever started pytest
    )  # fmt: skip
    assert proc.stderr is not None
    assert "drive enabled" in proc.stderr.readline()
    time.sleep(1.0)
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=timeout_s)
    assert time.monotonic() - t0 < timeout_s
    assert proc.returncode == 130 and "STOPPED" in out
    (rec,) = tmp_path.glob("run-*.mcap")
    r = read_record(rec)
    assert r.complete and r.summary is not None and r.summary["fault"] == "STOPPED"
