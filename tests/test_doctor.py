"""rt-ctrl doctor: the host's checks on fake /proc and /sys trees, the command, garbage in."""

from __future__ import annotations

import gzip
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from doctor_tree import HIL, RIG, FakeTree, by_name, check, rig_report
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rt_ctrl.cli import main
from rt_ctrl.config import load_config
from rt_ctrl.lab import doctor
from rt_ctrl.lab.doctor import Status, run_doctor

# --------------------------------------------------------------------------- host


def test_kernel_preemption_model(tree):
    c = check(tree, "kernel preemption")
    assert c.status is Status.WARN and "PREEMPT_DYNAMIC, not PREEMPT_RT" in c.why
    assert "linux-image-rt" in c.fix
    tree.uname = "#1 SMP PREEMPT_RT Debian 6.1.76-1"
    assert check(tree, "kernel preemption").status is Status.PASS
    tree.uname = "#1 SMP"
    assert check(tree, "kernel preemption").why.startswith("no kernel preemption")
    tree.write("sys/kernel/realtime", "1")
    c = check(tree, "kernel preemption")
    assert c.status is Status.PASS and "/sys/kernel/realtime" in c.why


def test_kernel_config_gz(tree):
    with gzip.open(tree.root / "proc/config.gz", "wt") as fh:
        fh.write("CONFIG_SMP=y\nCONFIG_PREEMPT_RT=y\n")
    tree.uname = "#1 SMP"
    c = check(tree, "kernel preemption")
    assert c.status is Status.PASS and "CONFIG_PREEMPT_RT=y" in c.why


def test_rtprio_limit_against_the_configured_priority(tree):
    prio = ["loop.rt.priority=80"]
    c = check(tree, "RLIMIT_RTPRIO", overrides=prio)
    assert c.status is Status.WARN and "0 < loop.rt.priority 80" in c.why
    assert "LimitRTPRIO" in c.fix and "limits.conf" in c.fix
    assert check(tree, "RLIMIT_RTPRIO", overrides=[*prio, "loop.rt.require=true"]).status is (
        Status.FAIL
    )
    tree.limits(rtprio=95, memlock=8388608)
    assert check(tree, "RLIMIT_RTPRIO", overrides=prio).status is Status.PASS
    tree.limits(rtprio=0, memlock=8388608)
    tree.caps(1 << doctor.CAP_SYS_NICE)
    c = check(tree, "RLIMIT_RTPRIO", overrides=prio)
    assert c.status is Status.PASS and "CAP_SYS_NICE" in c.why


def test_memlock_limit(tree):
    lock = ["loop.rt.lock_memory=true"]
    c = check(tree, "RLIMIT_MEMLOCK", overrides=lock)
    assert c.status is Status.WARN and "8 MiB" in c.why and "LimitMEMLOCK" in c.fix
    assert check(tree, "RLIMIT_MEMLOCK", overrides=[*lock, "loop.rt.require=true"]).status is (
        Status.FAIL
    )
    tree.limits(rtprio=0, memlock="unlimited")
    assert check(tree, "RLIMIT_MEMLOCK", overrides=lock).status is Status.PASS
    tree.limits(rtprio=0, memlock=65536)
    tree.caps(1 << doctor.CAP_IPC_LOCK)
    assert check(tree, "RLIMIT_MEMLOCK", overrides=lock).status is Status.PASS


def test_governor(tree):
    assert check(tree, "CPU frequency governor").status is Status.PASS  # none exposed
    tree.write("sys/devices/system/cpu/cpu0/cpufreq/scaling_governor", "performance")
    tree.write("sys/devices/system/cpu/cpu1/cpufreq/scaling_governor", "powersave")
    c = check(tree, "CPU frequency governor")
    assert c.status is Status.WARN and "cpu1 powersave" in c.why and "cpupower" in c.fix
    tree.write("sys/devices/system/cpu/cpu1/cpufreq/scaling_governor", "performance")
    c = check(tree, "CPU frequency governor")
    assert c.status is Status.PASS and "all 2 CPUs" in c.why


def test_smt(tree):
    tree.write("sys/devices/system/cpu/smt/active", "1")
    assert check(tree, "SMT (hyper-threading)").status is Status.WARN
    tree.write("sys/devices/system/cpu/smt/active", "0")
    assert check(tree, "SMT (hyper-threading)").status is Status.PASS


def test_isolcpus_and_nohz_full(tree):
    assert check(tree, "isolcpus / nohz_full").status is Status.WARN
    tree.write("proc/cmdline", "quiet isolcpus=domain,managed_irq,2-3 nohz_full=2-3")
    c = check(tree, "isolcpus / nohz_full")
    assert c.status is Status.WARN and "loop.rt.cpus is not set" in c.why
    assert "'2'" in c.fix
    c = check(tree, "isolcpus / nohz_full", overrides=["loop.rt.cpus='0'"])
    assert c.status is Status.WARN and "not within isolcpus 2,3" in c.why
    c = check(tree, "isolcpus / nohz_full", overrides=["loop.rt.cpus='3'"])
    assert c.status is Status.PASS


def test_realtime_loop_without_rt_settings_warns(tree):
    c = check(tree, "loop.rt settings", RIG)
    assert c.status is Status.WARN and "--rt-priority 80" in c.fix
    c = check(tree, "loop.rt settings", RIG, ["loop.rt.priority=80", "loop.rt.lock_memory=true"])
    assert c.status is Status.PASS


# --------------------------------------------------------------------------- command


def test_cli_json_and_exit_status(tree, capsys):
    tree.can0()
    code = main(
        ["doctor", "--config", str(RIG), "--root", str(tree.root), "--json", "--latency", "0"]
    )
    out = json.loads(capsys.readouterr().out)
    # the CLI runs this machine's `ip` (no can0 here: bitrate and state unknown, WARN);
    # whatever it says, the exit status follows the FAILs
    assert code == (1 if out["counts"]["FAIL"] else 0) and out["ok"] is (code == 0)
    names = [c["name"] for c in out["checks"]]
    assert names[:3] == ["kernel preemption", "RLIMIT_RTPRIO", "RLIMIT_MEMLOCK"]
    assert all(c["status"] in ("PASS", "WARN", "FAIL") for c in out["checks"])
    assert all(c["fix"] for c in out["checks"] if c["status"] != "PASS")


def test_cli_default_config_passes_on_a_good_host(tree, capsys):
    tree.uname = "#1 SMP PREEMPT_RT"
    tree.write("proc/cmdline", "isolcpus=1 nohz_full=1")
    assert main(["doctor", "--root", str(tree.root), "--cpus", "1"]) == 0
    text = capsys.readouterr().out
    assert "PASS  transport: driver.kind sim" in text and " 0 fail" in text


@pytest.mark.wallclock
@pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs pseudo-terminals")
def test_probe_over_a_pty_against_the_virtual_rig(tmp_path):
    from rt_ctrl.sim_plant.serve import spawn

    status = tmp_path / "status.jsonl"
    proc, info = spawn(HIL, tmp_path, "sync", status_file=status)
    try:
        out = subprocess.run(
            [sys.executable, "-m", "rt_ctrl", "doctor", "--config", str(HIL), "--probe",
             "--latency", "0", "--json", "--set", f"driver.can.channel={info['can_link']}"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    finally:
        proc.terminate()
        proc.wait(10)
    rep = json.loads(out.stdout)
    got = {c["name"]: c["status"] for c in rep["checks"]}
    for name in ("CAN (slcan) port", "python-can bus", "drive answers SDO",
                 "0x6502 supported modes", "0x6076 rated torque", "EDS"):  # fmt: skip
        assert got[name] == "PASS", rep
    # host checks are this machine's: the exit status follows them, whatever they are
    assert out.returncode == (1 if rep["counts"]["FAIL"] else 0), out.stderr
    events = [json.loads(x) for x in status.read_text().splitlines() if x.strip()]
    (last,) = [e for e in events if e.get("event") == "exit"]
    assert last["state"] == "SWITCH_ON_DISABLED" and last["syncs"] == 0  # never enabled
    assert last["torque_nm"] == 0.0


# --------------------------------------------------------------------------- garbage in


_junk = st.one_of(
    st.text(max_size=60),
    st.sampled_from(["", "0", "1", "-1", "unlimited", "280", "up", "99999999999999999999"]),
)
_leaf = st.one_of(
    st.none(), st.booleans(), st.integers(-1, 2_000_000), st.text(max_size=12),
    st.lists(st.integers(), max_size=2),
)  # fmt: skip
_counters = st.one_of(_leaf, st.fixed_dictionaries({"tx": _leaf, "rx": _leaf}))


def _mostly(obj):
    """``obj`` three times in four, a stray leaf otherwise: deep shapes stay likely."""
    return st.one_of(obj, obj, obj, _leaf)


_info = st.fixed_dictionaries(
    {
        "bittiming": _mostly(st.fixed_dictionaries({"bitrate": _leaf})),
        "state": _leaf,
        "restart_ms": _leaf,
        "berr_counter": _counters,
    }
)
_link = st.fixed_dictionaries(
    {"linkinfo": _mostly(st.fixed_dictionaries({"info_data": _mostly(_info)}))}
)
_ip_junk = st.one_of(
    st.text(max_size=40), st.lists(_link, max_size=2).map(json.dumps), _link.map(json.dumps)
)


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    limits=_junk, status=_junk, cmdline=_junk, smt=_junk, governor=_junk, kind=_junk,
    oper=_junk, qlen=_junk, timer=_junk, ip=_ip_junk,
)  # fmt: skip
def test_garbage_in_the_tree_is_a_verdict_never_a_crash(
    tmp_path_factory, limits, status, cmdline, smt, governor, kind, oper, qlen, timer, ip
):
    tree = FakeTree(tmp_path_factory.mktemp("junk"))
    for rel, text in (
        ("proc/self/limits", limits), ("proc/self/status", status), ("proc/cmdline", cmdline),
        ("sys/devices/system/cpu/smt/active", smt),
        ("sys/devices/system/cpu/cpu0/cpufreq/scaling_governor", governor),
        # mostly a CAN interface, so that what follows the type check is reached
        ("sys/class/net/can0/type", kind if kind.startswith("x") else "280"),
        ("sys/class/net/can0/operstate", oper),
        ("sys/class/net/can0/tx_queue_len", qlen),
        ("sys/bus/usb-serial/devices/ttyUSB0/latency_timer", timer),
    ):  # fmt: skip
        tree.write(rel, text)
    tree.ip_out = ip
    port = tree.root / "ttyUSB0"
    port.write_text("")
    cfg = load_config(
        RIG,
        ["loop.rt.priority=80", "loop.rt.lock_memory=true", "driver.position_source=encoder",
         f"driver.encoder.port={port}"],
    )  # fmt: skip
    rep = run_doctor(cfg, tree.host())
    assert rep.checks and all(c.status in Status for c in rep.checks)
    assert all(c.fix for c in rep.checks if c.status is not Status.PASS)


@pytest.mark.parametrize(
    "ip",
    [
        '[{"linkinfo": []}]',
        '[{"linkinfo": {"info_data": []}}]',
        '[{"linkinfo": {"info_data": {"bittiming": {"bitrate": "fast"}}}}]',
        '[{"linkinfo": {"info_data": {"bittiming": [1000000]}}}]',
        '[{"linkinfo": {"info_data": {"state": 5, "berr_counter": [0, 0]}}}]',
        '{"ifname": "can0"}',
        "[]",
        "not json",
    ],
)
def test_odd_ip_output_is_a_warning_not_a_crash(tree, ip):
    tree.can0()
    tree.ip_out = ip
    rep = rig_report(tree)
    for name in ("CAN bitrate", "CAN error state"):
        c = by_name(rep, name)
        assert c.status in (Status.WARN, Status.FAIL) and c.fix, c


@settings(max_examples=100, deadline=None)
@given(st.text(max_size=400))
def test_garbage_eds_is_a_fail_never_a_crash(text):
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "x.eds"
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        (c,) = list(doctor.check_eds(str(path)))
    assert c.status is Status.FAIL and c.fix  # none of the mapped objects is in it
