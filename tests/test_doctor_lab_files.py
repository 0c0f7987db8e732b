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
