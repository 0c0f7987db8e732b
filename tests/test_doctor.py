"""rt-ctrl doctor: host checks on fake /proc and /sys trees, the probe in process and over a pty.

The fake tree is what a lab PC would show: tests write the few files a check
reads below a temporary root and hand ``ip -details -json`` output in through
the injectable command runner.
"""

from __future__ import annotations

import gzip
import json
import os
import subprocess
import sys
from pathlib import Path

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rt_ctrl import configs, doctor
from rt_ctrl.cli import main
from rt_ctrl.config import load_config
from rt_ctrl.doctor import Host, Status, run_doctor
from rt_ctrl.sim_plant.can_stack import build_can_stack

ROOT = Path(__file__).resolve().parent.parent
HIL = ROOT / "configs" / "hil.yaml"
RIG = ROOT / "configs" / "rig.yaml"

LIMITS = """\
Limit                     Soft Limit           Hard Limit           Units
Max cpu time              unlimited            unlimited            seconds
Max locked memory         {memlock}            {memlock}            bytes
Max realtime priority     {rtprio}             {rtprio}
Max realtime timeout      unlimited            unlimited            us
"""


def ip_json(bitrate=1000000, state="ERROR-ACTIVE", restart_ms=100):
    return json.dumps(
        [
            {
                "ifname": "can0",
                "operstate": "UP",
                "txqlen": 1000,
                "link_type": "can",
                "linkinfo": {
                    "info_kind": "can",
                    "info_data": {
                        "ctrlmode": [],
                        "state": state,
                        "berr_counter": {"tx": 0, "rx": 0},
                        "restart_ms": restart_ms,
                        "bittiming": {"bitrate": bitrate, "sample_point": "0.875"},
                    },
                },
            }
        ]
    )


class FakeTree:
    """A fake root with the files the host checks read; ``host()`` looks at it."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.uname = "#1 SMP PREEMPT_DYNAMIC"
        self.ip_out: str | None = ip_json()
        self.limits(rtprio=0, memlock=8388608)
        self.caps(0)
        self.write("proc/cmdline", "BOOT_IMAGE=/vmlinuz root=/dev/sda1 quiet")

    def write(self, rel: str, text: str) -> Path:
        p = self.root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text + "\n")
        return p

    def limits(self, rtprio, memlock) -> None:
        self.write("proc/self/limits", LIMITS.format(rtprio=rtprio, memlock=memlock))

    def caps(self, eff: int) -> None:
        self.write("proc/self/status", f"Name:\tpython\nCapEff:\t{eff:016x}")

    def can0(self, type_="280", operstate="up", txq="1000") -> None:
        self.write("sys/class/net/can0/type", type_)
        self.write("sys/class/net/can0/operstate", operstate)
        self.write("sys/class/net/can0/tx_queue_len", txq)

    def host(self) -> Host:
        return Host(self.root, uname_version=self.uname, run=lambda cmd: self.ip_out)


@pytest.fixture
def tree(tmp_path):
    return FakeTree(tmp_path / "root")


def by_name(report, name):
    found = [c for c in report.checks if c.name == name]
    assert len(found) == 1, [c.name for c in report.checks]
    return found[0]


def check(tree, name, config=None, overrides=()):
    cfg = load_config(config, list(overrides))
    return by_name(run_doctor(cfg, tree.host()), name)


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


# --------------------------------------------------------------------------- socketcan


def rig_report(tree, *overrides):
    return run_doctor(load_config(RIG, list(overrides)), tree.host())


def test_socketcan_all_good(tree):
    tree.can0()
    rep = rig_report(tree)
    for name in ("CAN interface", "CAN bitrate", "CAN error state", "CAN txqueuelen"):
        assert by_name(rep, name).status is Status.PASS, by_name(rep, name)
    assert "restart-ms 100" in by_name(rep, "CAN error state").why
    assert by_name(rep, "encoder port").why.startswith("not used: the position comes from")


def test_socketcan_missing_interface_fails_with_the_bring_up_script(tree):
    c = by_name(rig_report(tree), "CAN interface")
    assert c.status is Status.FAIL and c.why == "can0 does not exist"
    assert c.fix == "sudo tools/can-up.sh can0 1000000"


@pytest.mark.parametrize(
    ("setup", "name", "status", "text"),
    [
        (dict(type_="1"), "CAN interface", Status.FAIL, "not a CAN interface (type 1"),
        (dict(operstate="down"), "CAN interface", Status.FAIL, "can0 is down"),
        (dict(txq="10"), "CAN txqueuelen", Status.WARN, "10: a short stall"),
    ],
)
def test_socketcan_interface_faults(tree, setup, name, status, text):
    tree.can0(**setup)
    c = by_name(rig_report(tree), name)
    assert c.status is status and text in c.why


@pytest.mark.parametrize(
    ("ip", "status", "text"),
    [
        (dict(bitrate=500000), Status.FAIL, "runs at 500000 bit/s, driver.can.bitrate is 1000000"),
        (dict(state="ERROR-PASSIVE"), Status.WARN, "ERROR-PASSIVE (tx errors 0, rx errors 0)"),
        (dict(state="BUS-OFF"), Status.FAIL, "BUS-OFF"),
        (dict(state="STOPPED"), Status.FAIL, "STOPPED"),
    ],
)
def test_socketcan_bitrate_and_error_state(tree, ip, status, text):
    tree.can0()
    tree.ip_out = ip_json(**ip)
    rep = rig_report(tree)
    c = [c for c in rep.checks if text in c.why]
    assert c and c[0].status is status
    assert rep.failed is (status is Status.FAIL)


def test_socketcan_without_ip_details_warns(tree):
    tree.can0()
    tree.ip_out = None
    rep = rig_report(tree)
    assert by_name(rep, "CAN bitrate").status is Status.WARN
    assert by_name(rep, "CAN error state").status is Status.WARN


# --------------------------------------------------------------------------- serial ports


def encoder_setup(tree, tmp_path, timer: str | None):
    port = tmp_path / "ttyUSB0"  # the name the latency timer is looked up by
    port.write_text("")
    if timer is not None:
        tree.write("sys/bus/usb-serial/devices/ttyUSB0/latency_timer", timer)
    tree.can0()
    return rig_report(tree, "driver.position_source=encoder", f"driver.encoder.port={port}")


def test_encoder_latency_timer(tree, tmp_path):
    rep = encoder_setup(tree, tmp_path, "16")
    assert by_name(rep, "encoder port").status is Status.PASS
    c = by_name(rep, "encoder USB latency timer")
    assert c.status is Status.WARN and c.why.startswith("16 ms")
    assert "echo 1 > /sys/bus/usb-serial/devices/ttyUSB0/latency_timer" in c.fix
    assert "tools/99-rt-ctrl.rules" in c.fix


def test_encoder_latency_timer_1ms_passes(tree, tmp_path):
    rep = encoder_setup(tree, tmp_path, "1")
    assert by_name(rep, "encoder USB latency timer").status is Status.PASS


def test_encoder_not_usb_serial(tree, tmp_path):
    c = by_name(encoder_setup(tree, tmp_path, None), "encoder USB latency timer")
    assert c.status is Status.PASS and "not a USB-serial adapter" in c.why


def test_missing_encoder_port_fails(tree, tmp_path):
    tree.can0()
    rep = rig_report(tree, "driver.position_source=encoder", f"driver.encoder.port={tmp_path}/no")
    c = by_name(rep, "encoder port")
    assert c.status is Status.FAIL and "does not exist" in c.why and rep.failed


@pytest.mark.skipif(os.geteuid() == 0, reason="root may open any file")
def test_encoder_port_without_permission_fails(tree, tmp_path):
    port = tmp_path / "ttyUSB0"
    port.write_text("")
    port.chmod(0)
    tree.can0()
    rep = rig_report(tree, "driver.position_source=encoder", f"driver.encoder.port={port}")
    c = by_name(rep, "encoder port")
    assert c.status is Status.FAIL and "dialout" in c.fix


def test_slcan_port_missing_skips_opening(tree, tmp_path):
    rep = run_doctor(
        load_config(HIL, [f"driver.can.channel={tmp_path}/nope"]),
        tree.host(),
        open_bus=lambda cfg: pytest.fail("must not open"),
    )
    assert by_name(rep, "CAN (slcan) port").status is Status.FAIL
    assert by_name(rep, "python-can bus").why.startswith("not opened")


# --------------------------------------------------------------------------- probe


def test_rated_torque_plausibility():
    ok = doctor.check_rated_torque(1000, 2.0)
    assert ok.status is Status.PASS and "2000 per mille" in ok.why
    for rated in (0, 0xFFFFFFFF):
        assert doctor.check_rated_torque(rated, 2.0).status is Status.FAIL
    tiny = doctor.check_rated_torque(20, 2.0)  # 0.02 Nm: 2 Nm is 100000 per mille
    assert tiny.status is Status.FAIL and "over 0x6072's 65535" in tiny.why
    huge = doctor.check_rated_torque(100_000, 2.0)  # 100 Nm: 0.1 Nm steps, 20 of them
    assert huge.status is Status.FAIL and "in only 20 steps" in huge.why


def test_packaged_eds_carries_every_mapped_object():
    (c,) = list(doctor.check_eds(doctor.default_eds()))
    assert c.status is Status.PASS and "all 7 mapped objects fit" in c.why
    mapped = {(e.index, e.subindex) for es in doctor.mapped_objects().values() for e in es}
    assert {(0x6040, 0), (0x6071, 0), (0x6041, 0), (0x6064, 0), (0x6077, 0)} <= mapped


def _edited_eds(tmp_path, section, key=None, value=None):
    text = configs.path("drive.eds").read_text()
    lines, out, inside = text.splitlines(), [], False
    for line in lines:
        if line.startswith("["):
            inside = line.strip() == f"[{section}]"
            if inside and key is None:
                continue  # drop the section header: its keys fall into the section before
        if inside and key is not None and line.startswith(f"{key}="):
            line = f"{key}={value}"
        out.append(line)
    p = tmp_path / "maker.eds"
    p.write_text("\n".join(out) + "\n")
    return str(p)


@pytest.mark.parametrize(
    ("section", "key", "value", "text"),
    [
        ("6071", None, None, "0x6071 sub 0 (RPDO1_LAYOUT) missing"),
        ("6064", "PDOMapping", "0", "0x6064 sub 0 (TPDO1_LAYOUT) not PDO-mappable"),
        (
            "6077",
            "DataType",
            "0x0004",
            "0x6077 sub 0 (TPDO1_LAYOUT) is 32 bits, the driver maps 16",
        ),
        ("6040", "AccessType", "ro", "0x6040 sub 0 (RPDO1_LAYOUT) access ro"),
    ],
)
def test_eds_problems_name_the_object(tmp_path, section, key, value, text):
    (c,) = list(doctor.check_eds(_edited_eds(tmp_path, section, key, value)))
    assert c.status is Status.FAIL and text in c.why


def test_unreadable_eds_fails(tmp_path):
    (c,) = list(doctor.check_eds(str(tmp_path / "none.eds")))
    assert c.status is Status.FAIL and "driver.eds" in c.fix


class RecordingBus(can.BusABC):
    """Wraps the hub bus and keeps every frame the doctor sends."""

    def __init__(self, inner):
        self.inner = inner
        self.sent: list[can.Message] = []
        self.shut = 0
        super().__init__(channel="rec")

    def send(self, msg, timeout=None):
        self.sent.append(msg)
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout):
        return self.inner.recv(timeout), False

    def shutdown(self):
        self.shut += 1
        self.inner.shutdown()
        super().shutdown()


def _probe_in_process(tree, *overrides, position_counts=0):
    cfg = load_config(RIG, ["driver.can.interface=virtual-hub", *overrides])
    stack = build_can_stack(load_config(None))
    # the virtual drive samples 0x6064 at SYNC (0 before the first); a real drive's is live
    stack.drive.position = position_counts
    bus = RecordingBus(stack.controller_bus)
    rep = run_doctor(cfg, tree.host(), probe=True, open_bus=lambda c: bus)
    return rep, bus, stack


def test_probe_reads_the_drive_and_writes_nothing(tree):
    rep, bus, stack = _probe_in_process(tree)
    for name in ("python-can bus", "drive answers SDO", "0x6502 supported modes",
                 "0x6076 rated torque", "EDS"):  # fmt: skip
        assert by_name(rep, name).status is Status.PASS, by_name(rep, name)
    assert "0x1000 = 0x00020192 (CiA 402)" in by_name(rep, "drive answers SDO").why
    assert by_name(rep, "0x6064 start position").status is Status.PASS
    # only SDO upload requests (command byte 0x40) to node 1: no NMT, SYNC, RPDO, download
    assert bus.sent and {(m.arbitration_id, m.data[0]) for m in bus.sent} == {(0x601, 0x40)}
    assert stack.drive.state.name == "SWITCH_ON_DISABLED"
    assert bus.shut == 1 and not rep.failed


def test_probe_of_an_absent_node_fails_in_one_line(tree):
    rep, _, _ = _probe_in_process(tree, "driver.node_id=5", "driver.sdo_timeout_s=0.02")
    c = by_name(rep, "drive answers SDO")
    assert c.status is Status.FAIL and "node 5: 0x1000 not read" in c.why
    assert "driver.node_id" in c.fix and rep.failed


def test_probe_reads_where_the_arm_is(tree):
    quarter = 131072 // 4  # +pi/2 with the 17-bit encoder; q_ref holds 0 by default
    rep, _, _ = _probe_in_process(tree, position_counts=quarter)
    c = by_name(rep, "0x6064 start position")
    assert c.status is Status.WARN and "32768 counts = +1.5708 rad" in c.why
    assert "the arm moves 1.571 rad at once" in c.why
    assert "reference.offset_rad=1.5708" in c.fix
    rep, _, _ = _probe_in_process(tree, "reference.offset_rad=1.5708", position_counts=quarter)
    assert by_name(rep, "0x6064 start position").status is Status.PASS
    rep, _, _ = _probe_in_process(tree, "controller.soft_limit_rad=1.0", position_counts=-quarter)
    c = by_name(rep, "0x6064 start position")
    assert c.status is Status.FAIL and "-1.5708 rad, beyond" in c.why
    assert "the first tick faults" in c.why and rep.failed


def test_probe_of_a_tiny_torque_limit(tree):
    rep, _, _ = _probe_in_process(tree, "controller.torque_limit_nm=0.05")
    c = by_name(rep, "0x6076 rated torque")
    assert c.status is Status.FAIL and "in only 50 steps" in c.why


# --------------------------------------------------------------------------- command


def test_cli_json_and_exit_status(tree, capsys):
    tree.can0()
    code = main(["doctor", "--config", str(RIG), "--root", str(tree.root), "--json"])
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


@pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs pseudo-terminals")
def test_probe_over_a_pty_against_the_virtual_rig(tmp_path):
    from rt_ctrl.sim_plant.serve import spawn

    status = tmp_path / "status.jsonl"
    proc, info = spawn(HIL, tmp_path, "sync", status_file=status)
    try:
        out = subprocess.run(
            [sys.executable, "-m", "rt_ctrl", "doctor", "--config", str(HIL), "--probe",
             "--json", "--set", f"driver.can.channel={info['can_link']}"],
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
