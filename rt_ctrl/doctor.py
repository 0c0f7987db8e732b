"""Preflight of the lab PC for a run configuration: ``rt-ctrl doctor``.

Each check returns :class:`Check` (PASS, WARN or FAIL, one line of why, one
line of fix). Host checks read files below a root (``/`` on the machine; a fake
/proc and /sys tree in tests) through :class:`Host`, whose command runner (for
``ip -details -json link show``) and ``uname -v`` are injectable too. Device
paths from the configuration (the slcan tty, the encoder port) are checked as
given. :func:`probe_drive` reads the drive's identity objects by SDO and
checks the driver's PDO objects against the drive's EDS, without enabling it.

FAIL means the run as configured will not work (or not safely); WARN means it
will work with less margin than it should have.
"""

from __future__ import annotations

import configparser
import enum
import json
import math
import os
import subprocess
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can

from rt_ctrl import configs
from rt_ctrl.config import Config
from rt_ctrl.config_checks import parse_cpu_list
from rt_ctrl.drivers import canopen_codec as co
from rt_ctrl.drivers import cia402 as ds
from rt_ctrl.drivers.sdo_client import SdoClient
from rt_ctrl.errors import DriverError, RtCtrlError


class Status(enum.Enum):
    PASS = "PASS"
    WARN = "WARN"
    FAIL = "FAIL"


@dataclass(frozen=True)
class Check:
    """One check's verdict: ``why`` says what was found, ``fix`` what to do (empty on PASS)."""

    name: str
    status: Status
    why: str
    fix: str = ""

    def to_json(self) -> dict[str, str]:
        return {"name": self.name, "status": self.status.value, "why": self.why, "fix": self.fix}


def _pass(name: str, why: str) -> Check:
    return Check(name, Status.PASS, why)


def _warn(name: str, why: str, fix: str) -> Check:
    return Check(name, Status.WARN, why, fix)


def _fail(name: str, why: str, fix: str) -> Check:
    return Check(name, Status.FAIL, why, fix)


ARPHRD_CAN = 280  #: /sys/class/net/<if>/type of a CAN interface (linux/if_arp.h)
CAP_IPC_LOCK = 14  #: capability bits (linux/capability.h)
CAP_SYS_NICE = 23
MIN_TXQUEUELEN = 100  #: frames; the kernel's default for CAN is 10: a few stalled ticks fill it
MAX_LATENCY_TIMER_MS = 1  #: a USB-serial adapter holds replies this long; above 1 ms, late
PROFILE_402 = 0x0192  #: low 16 bits of 0x1000 of a CiA 402 drive

#: The arm moving more than this to q_ref at the first tick is worth a warning [rad].
START_MOVE_WARN_RAD = 0.05


def _run_command(cmd: list[str]) -> str | None:
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout if out.returncode == 0 else None


@dataclass
class Host:
    """Where host facts come from: files under ``root``, ``uname -v`` and a command runner."""

    root: Path = Path("/")
    uname_version: str | None = None  #: None: os.uname().version
    run: Callable[[list[str]], str | None] = _run_command

    def path(self, p: str) -> Path:
        return self.root / p.lstrip("/")

    def read(self, p: str) -> str | None:
        try:
            return self.path(p).read_text(encoding="utf-8", errors="replace").strip()
        except OSError:
            return None

    def uname_v(self) -> str:
        return self.uname_version if self.uname_version is not None else os.uname().version


# --------------------------------------------------------------------------- host


def check_kernel(host: Host) -> Check:
    name = "kernel preemption"
    fix = (
        "boot a PREEMPT_RT kernel (Debian/Ubuntu: apt install linux-image-rt-amd64, "
        "or Ubuntu Pro's real-time kernel); docs/lab.md step 1"
    )
    if host.read("/sys/kernel/realtime") == "1":
        return _pass(name, "PREEMPT_RT (/sys/kernel/realtime = 1)")
    version = host.uname_v()
    if "PREEMPT_RT" in version:
        return _pass(name, f"PREEMPT_RT (uname -v: {version})")
    config = _kernel_config(host)
    if config.get("CONFIG_PREEMPT_RT") == "y":
        return _pass(name, "PREEMPT_RT (CONFIG_PREEMPT_RT=y in /proc/config.gz)")
    if "PREEMPT" in version or config.get("CONFIG_PREEMPT") == "y":
        model = "PREEMPT_DYNAMIC" if "PREEMPT_DYNAMIC" in version else "PREEMPT"
        return _warn(name, f"{model}, not PREEMPT_RT: expect stalls of milliseconds", fix)
    return _warn(name, f"no kernel preemption (uname -v: {version})", fix)


def _kernel_config(host: Host) -> dict[str, str]:
    import gzip

    try:
        with gzip.open(host.path("/proc/config.gz"), "rt", encoding="utf-8") as fh:
            text = fh.read()
    except (OSError, EOFError):
        return {}
    out = {}
    for line in text.splitlines():
        key, sep, value = line.partition("=")
        if sep and key.startswith("CONFIG_"):
            out[key] = value
    return out


def _limits(host: Host) -> dict[str, tuple[str, str]]:
    """/proc/self/limits: name -> (soft, hard) as written ('unlimited' or a number)."""
    text = host.read("/proc/self/limits") or ""
    out = {}
    for line in text.splitlines()[1:]:
        parts = line.split()
        # the name is several words; soft, hard and (maybe) units follow
        for i in range(len(parts) - 1):
            if parts[i] in ("unlimited",) or (parts[i].isascii() and parts[i].isdigit()):
                out[" ".join(parts[:i])] = (parts[i], parts[i + 1])
                break
    return out


def _capabilities(host: Host) -> int:
    for line in (host.read("/proc/self/status") or "").splitlines():
        if line.startswith("CapEff:"):
            try:
                return int(line.split()[1], 16)
            except (IndexError, ValueError):
                return 0
    return 0


def check_rtprio(host: Host, cfg: Config) -> Check:
    name = "RLIMIT_RTPRIO"
    want = cfg.loop.rt.priority
    soft = _limits(host).get("Max realtime priority", ("0", "0"))[0]
    limit = 99 if soft == "unlimited" else int(soft)
    fix = (
        "tools/rt-ctrl.service (LimitRTPRIO=98), or '<user> - rtprio 98' in "
        "/etc/security/limits.conf and log in again"
    )
    if _capabilities(host) >> CAP_SYS_NICE & 1:
        return _pass(name, f"CAP_SYS_NICE: any SCHED_FIFO priority (limit {soft})")
    if want == 0:
        if limit == 0:
            return _warn(name, "0: SCHED_FIFO is not allowed (loop.rt.priority is 0 too)", fix)
        return _pass(name, f"{limit} (loop.rt.priority is 0: not used)")
    if limit >= want:
        return _pass(name, f"{limit} >= loop.rt.priority {want}")
    bad = _fail if cfg.loop.rt.require else _warn
    return bad(name, f"{limit} < loop.rt.priority {want}: SCHED_FIFO will be refused", fix)


def check_memlock(host: Host, cfg: Config) -> Check:
    name = "RLIMIT_MEMLOCK"
    soft = _limits(host).get("Max locked memory", ("0", "0"))[0]
    fix = (
        "tools/rt-ctrl.service (LimitMEMLOCK=infinity), or '<user> - memlock unlimited' in "
        "/etc/security/limits.conf and log in again"
    )
    if _capabilities(host) >> CAP_IPC_LOCK & 1:
        return _pass(name, f"CAP_IPC_LOCK: no limit on locked memory (limit {soft})")
    if soft == "unlimited":
        return _pass(name, "unlimited")
    text = f"{int(soft) >> 20} MiB"
    if not cfg.loop.rt.lock_memory:
        return _warn(name, f"{text}: too small to lock the process (loop.rt.lock_memory off)", fix)
    bad = _fail if cfg.loop.rt.require else _warn
    # the controller maps well over 100 MiB (numpy, matplotlib, python-can): a finite limit
    # refuses mlockall, or with MCL_FUTURE makes a later allocation fail mid-run
    return bad(name, f"{text}: mlockall of the controller needs unlimited", fix)


def check_governor(host: Host) -> Check:
    name = "CPU frequency governor"
    cpu_dir = host.path("/sys/devices/system/cpu")
    govs = {}
    for p in sorted(cpu_dir.glob("cpu[0-9]*/cpufreq/scaling_governor")):
        govs[p.parent.parent.name] = p.read_text(errors="replace").strip()
    if not govs:
        return _pass(name, "no cpufreq scaling exposed (fixed clock, or a VM)")
    slow = {c: g for c, g in govs.items() if g != "performance"}
    if not slow:
        return _pass(name, f"performance on all {len(govs)} CPUs")
    shown = ", ".join(f"{c} {g}" for c, g in list(slow.items())[:4])
    return _warn(
        name,
        f"not performance: {shown}{' ...' if len(slow) > 4 else ''}: clock changes add latency",
        "cpupower frequency-set -g performance (docs/lab.md step 2)",
    )


def check_smt(host: Host) -> Check:
    name = "SMT (hyper-threading)"
    active = host.read("/sys/devices/system/cpu/smt/active")
    if active is None:
        return _pass(name, "no SMT control exposed")
    if active == "0":
        return _pass(name, "off")
    return _warn(
        name,
        "on: the loop's CPU shares its core with a sibling thread",
        "turn SMT off in the BIOS or with 'nosmt' on the kernel command line",
    )


def _cmdline_cpus(cmdline: str, key: str) -> frozenset[int] | None:
    for word in cmdline.split():
        if word.startswith(key + "="):
            value = word.split("=", 1)[1]
            # isolcpus may carry flags first: isolcpus=domain,managed_irq,2-3
            parts = [p for p in value.split(",") if p and p[0] in "0123456789"]
            try:
                return parse_cpu_list(",".join(parts)) if parts else frozenset()
            except ValueError:
                return frozenset()
    return None


def check_isolation(host: Host, cfg: Config) -> Check:
    name = "isolcpus / nohz_full"
    cmdline = host.read("/proc/cmdline") or ""
    iso = _cmdline_cpus(cmdline, "isolcpus")
    nohz = _cmdline_cpus(cmdline, "nohz_full")
    fix_boot = (
        "isolcpus=N nohz_full=N rcu_nocbs=N on the kernel command line, and loop.rt.cpus: 'N' "
        "(docs/lab.md step 2)"
    )
    if not iso:
        return _warn(
            name, "no CPU isolated: the loop shares its CPU with everything else", fix_boot
        )
    mine = parse_cpu_list(cfg.loop.rt.cpus) if cfg.loop.rt.cpus else None
    iso_text = ",".join(map(str, sorted(iso)))
    nohz_text = ",".join(map(str, sorted(nohz))) if nohz else "none"
    if mine is None:
        return _warn(
            name,
            f"isolcpus {iso_text} (nohz_full {nohz_text}) but loop.rt.cpus is not set",
            f"loop.rt.cpus: '{min(iso)}' (or --cpus {min(iso)})",
        )
    if not mine <= iso:
        return _warn(
            name,
            f"loop.rt.cpus {cfg.loop.rt.cpus} is not within isolcpus {iso_text}",
            f"loop.rt.cpus: '{min(iso)}'",
        )
    return _pass(name, f"loop.rt.cpus {cfg.loop.rt.cpus} within isolcpus {iso_text}")


def check_rt_settings(cfg: Config) -> Check:
    name = "loop.rt settings"
    rt = cfg.loop.rt
    if cfg.loop.clock != "realtime":
        return _pass(
            name, f"loop.clock is {cfg.loop.clock}: the run is not paced by the wall clock"
        )
    missing = [
        k for k, on in (("priority", rt.priority), ("lock_memory", rt.lock_memory)) if not on
    ]
    if missing:
        return _warn(
            name,
            f"a realtime loop without {' and '.join(missing)}: it runs at the scheduler's mercy",
            "loop.rt: {priority: 80, lock_memory: true, freeze_gc: true} "
            "(or --rt-priority 80 --lock-memory --freeze-gc)",
        )
    return _pass(name, f"SCHED_FIFO {rt.priority}, memory locked, cpus {rt.cpus or 'all'}")


# --------------------------------------------------------------------------- devices


def latency_timer_ms(host: Host, port: str) -> int | None:
    """The USB-serial latency timer [ms] of ``port`` (None: not a USB-serial adapter)."""
    dev = os.path.basename(os.path.realpath(port))
    text = host.read(f"/sys/bus/usb-serial/devices/{dev}/latency_timer")
    try:
        return int(text) if text is not None else None
    except ValueError:
        return None


def check_tty(host: Host, what: str, port: str) -> Iterator[Check]:
    """A serial device: it exists, we may open it, and its USB latency timer is 1 ms."""
    name = f"{what} port"
    if not port:
        yield _fail(name, "no device configured", f"set the {what} port in the config")
        return
    if not os.path.exists(port):
        yield _fail(
            name,
            f"{port} does not exist",
            "plug the adapter in; see tools/99-rt-ctrl.rules for a stable name",
        )
        return
    if not os.access(port, os.R_OK | os.W_OK):
        yield _fail(
            name,
            f"{port} exists but this user may not open it",
            "add the user to the dialout group (usermod -aG dialout $USER) and log in again",
        )
        return
    yield _pass(name, f"{port} exists and is readable and writable")
    timer = latency_timer_ms(host, port)
    tname = f"{what} USB latency timer"
    if timer is None:
        yield _pass(tname, f"{port} is not a USB-serial adapter: no latency timer")
    elif timer > MAX_LATENCY_TIMER_MS:
        dev = os.path.basename(os.path.realpath(port))
        yield _warn(
            tname,
            f"{timer} ms: each reply waits up to {timer} ms in the adapter",
            f"echo 1 > /sys/bus/usb-serial/devices/{dev}/latency_timer, for good: "
            "tools/99-rt-ctrl.rules",
        )
    else:
        yield _pass(tname, f"{timer} ms")


def _ip_link(host: Host, ifname: str) -> dict | None:
    out = host.run(["ip", "-details", "-json", "link", "show", ifname])
    if not out:
        return None
    try:
        data = json.loads(out)
    except ValueError:
        return None
    return data[0] if isinstance(data, list) and data and isinstance(data[0], dict) else None


def _obj(x: object) -> dict:
    """``x`` if it is a JSON object, else an empty one (``ip`` output is taken as it comes)."""
    return x if isinstance(x, dict) else {}


def check_socketcan(host: Host, cfg: Config) -> Iterator[Check]:
    """The socketcan interface: exists, is CAN, is up, bitrate, error state, txqueuelen."""
    c = cfg.driver.can
    ifname = c.channel
    base = f"/sys/class/net/{ifname}"
    fix_up = f"sudo tools/can-up.sh {ifname} {c.bitrate}"
    if not ifname or not host.path(base).is_dir():
        yield _fail("CAN interface", f"{ifname or '(no channel)'} does not exist", fix_up)
        return
    kind = host.read(base + "/type")
    if kind != str(ARPHRD_CAN):
        yield _fail(
            "CAN interface",
            f"{ifname} is not a CAN interface (type {kind}, CAN is {ARPHRD_CAN})",
            "set driver.can.channel to the CAN interface (ip -details link show)",
        )
        return
    oper = (host.read(base + "/operstate") or "unknown").lower()
    if oper not in ("up", "unknown"):
        yield _fail("CAN interface", f"{ifname} is {oper}", fix_up)
    else:
        yield _pass("CAN interface", f"{ifname} is a CAN interface, {oper}")
    data = _obj(_obj(_ip_link(host, ifname)).get("linkinfo")).get("info_data")
    data = _obj(data)
    rate = _obj(data.get("bittiming")).get("bitrate")
    if not isinstance(rate, int) or isinstance(rate, bool):
        yield _warn(
            "CAN bitrate",
            "unknown (no 'ip -details -json link show' output with bit timing)",
            f"check by hand: ip -details link show {ifname}",
        )
    elif rate != c.bitrate:
        yield _fail(
            "CAN bitrate",
            f"{ifname} runs at {rate} bit/s, driver.can.bitrate is {c.bitrate}",
            fix_up,
        )
    else:
        yield _pass("CAN bitrate", f"{rate} bit/s as configured")
    state = data.get("state")
    berr = _obj(data.get("berr_counter"))
    counters = f" (tx errors {berr.get('tx')}, rx errors {berr.get('rx')})" if berr else ""
    restart = data.get("restart_ms")
    if not isinstance(state, str):
        yield _warn("CAN error state", "unknown", f"check by hand: ip -details link show {ifname}")
    elif state == "ERROR-ACTIVE":
        yield _pass("CAN error state", f"ERROR-ACTIVE{counters}, restart-ms {restart}")
    elif state in ("ERROR-WARNING", "ERROR-PASSIVE"):
        yield _warn(
            "CAN error state",
            f"{state}{counters}: frames are failing on the bus",
            "check termination (120 ohm at both ends), wiring and that the bitrates agree",
        )
    else:
        yield _fail(
            "CAN error state",
            f"{state}{counters}: the controller does not take part in the bus",
            f"fix the bus, then ip link set {ifname} type can restart (or restart-ms 100)",
        )
    qlen = host.read(base + "/tx_queue_len")
    if qlen is not None and qlen.isascii() and qlen.isdigit() and int(qlen) < MIN_TXQUEUELEN:
        yield _warn(
            "CAN txqueuelen",
            f"{qlen}: a short stall of the bus fills it and send() fails (ENOBUFS)",
            f"ip link set {ifname} txqueuelen 1000 (tools/can-up.sh does)",
        )
    elif qlen is not None:
        yield _pass("CAN txqueuelen", qlen)


def check_transport(host: Host, cfg: Config) -> Iterator[Check]:
    d = cfg.driver
    if d.kind != "cia402":
        yield _pass("transport", f"driver.kind {d.kind}: the virtual rig in this process")
        return
    if d.can.interface == "socketcan":
        yield from check_socketcan(host, cfg)
    elif d.can.interface in ("slcan", "rtslcan"):
        yield from check_tty(host, "CAN (slcan)", d.can.channel)
    else:
        yield _pass("CAN interface", f"{d.can.interface}: checked by opening it")
    if d.position_source == "encoder":
        yield from check_tty(host, "encoder", d.encoder.port)
    else:
        yield _pass("encoder port", "not used: the position comes from the drive (0x6064)")


def check_open_bus(
    cfg: Config, open_bus: Callable[[Config], can.BusABC]
) -> tuple[Check, can.BusABC | None]:
    """Open the configured python-can bus; (check, bus or None)."""
    c = cfg.driver.can
    try:
        bus = open_bus(cfg)
    except (RtCtrlError, can.CanError, OSError, ValueError, ImportError) as exc:
        return (
            _fail(
                "python-can bus",
                f"cannot open {c.interface} {c.channel!r}: {exc}",
                "fix the checks above; is another process holding the port?",
            ),
            None,
        )
    return _pass("python-can bus", f"opened {c.interface} {c.channel!r}"), bus


# --------------------------------------------------------------------------- probe

#: EDS data types and their widths [bits] (CiA 306).
_EDS_BITS = {co.DT_BOOLEAN: 1, co.DT_INTEGER8: 8, co.DT_INTEGER16: 16, co.DT_INTEGER32: 32,
             co.DT_UNSIGNED8: 8, co.DT_UNSIGNED16: 16, co.DT_UNSIGNED32: 32}  # fmt: skip


def default_eds() -> str:
    return str(configs.path("drive.eds"))


def mapped_objects() -> dict[str, list[co.PdoEntry]]:
    """The driver's PDO layouts (every ``*_LAYOUT`` of canopen_codec): name -> entries."""
    return {
        name: list(v.entries)
        for name, v in sorted(vars(co).items())
        if name.endswith("_LAYOUT") and isinstance(v, co.PdoLayout)
    }


def check_eds(eds_path: str) -> Iterator[Check]:
    """The objects the driver maps exist in the EDS, are mappable, and have the right width."""
    name = "EDS"
    parser = configparser.RawConfigParser(inline_comment_prefixes=(";",), strict=False)
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    try:
        with open(eds_path, encoding="utf-8", errors="replace") as fh:
            parser.read_file(fh)
    except (OSError, configparser.Error) as exc:
        yield _fail(name, f"cannot read {eds_path}: {exc}", "set driver.eds to the drive's EDS")
        return
    sections = {s.upper(): s for s in parser.sections()}
    problems = []
    n = 0
    for layout, entries in mapped_objects().items():
        rx = layout.startswith("RPDO")
        for e in entries:
            n += 1
            key = f"{e.index:04X}" if e.subindex == 0 else f"{e.index:04X}SUB{e.subindex:X}"
            sec = sections.get(key) or (
                sections.get(f"{e.index:04X}SUB0") if not e.subindex else None
            )
            where = f"0x{e.index:04X} sub {e.subindex} ({layout})"
            if sec is None:
                problems.append(f"{where} missing")
                continue
            obj = parser[sec]
            if obj.get("PDOMapping", "0").strip() not in ("1", "0x1", "0x01"):
                problems.append(f"{where} not PDO-mappable")
            try:
                bits = _EDS_BITS.get(int(obj.get("DataType", "0"), 0))
            except ValueError:
                bits = None
            if bits != e.bits:
                problems.append(f"{where} is {bits} bits, the driver maps {e.bits}")
            access = obj.get("AccessType", "").strip().lower()
            if rx and access not in ("rw", "wo", "rww"):
                problems.append(f"{where} access {access}: an RPDO object must be writable")
            if not rx and access not in ("ro", "rw", "rwr", "const"):
                problems.append(f"{where} access {access}: a TPDO object must be readable")
    product = parser.get("DeviceInfo", "ProductName", fallback="?")
    if problems:
        yield _fail(
            name,
            f"{os.path.basename(eds_path)} ({product}): " + "; ".join(problems),
            "the drive cannot carry the driver's PDOs as mapped: check driver.eds names "
            "this drive's EDS, or change the mapping (docs/protocol.md)",
        )
    else:
        yield _pass(name, f"{os.path.basename(eds_path)} ({product}): all {n} mapped objects fit")


def probe_drive(bus: can.BusABC, cfg: Config) -> Iterator[Check]:
    """SDO reads of 0x1000, 0x6502 and 0x6076; nothing is written, the drive stays disabled."""
    d = cfg.driver
    sdo = SdoClient(bus, d.node_id, d.sdo_timeout_s)
    nid = d.node_id

    def read(index: int) -> int:
        value = sdo.read(index, 0, co.DT_UNSIGNED32)
        if not isinstance(value, int):  # pragma: no cover - decode_value of U32 is an int
            raise DriverError(f"0x{index:04X}: expected an integer, got {value!r}")
        return value

    try:
        dev = read(ds.OD_DEVICE_TYPE)
    except DriverError as exc:
        yield _fail(
            "drive answers SDO",
            f"node {nid}: 0x1000 not read: {exc}",
            "check driver.node_id, the bitrate, the wiring and that the drive is powered",
        )
        return
    if dev & 0xFFFF != PROFILE_402:
        yield _fail(
            "drive answers SDO",
            f"node {nid}: 0x1000 = 0x{dev:08X}, not a CiA 402 drive (profile 0x{dev & 0xFFFF:04X})",
            "check driver.node_id names the drive",
        )
        return
    yield _pass("drive answers SDO", f"node {nid}: 0x1000 = 0x{dev:08X} (CiA 402)")
    try:
        modes = read(ds.OD_SUPPORTED_MODES)
        if modes & ds.SUPPORTED_MODE_CST_BIT:
            yield _pass("0x6502 supported modes", f"0x{modes:08X}: cyclic synchronous torque")
        else:
            yield _fail(
                "0x6502 supported modes",
                f"0x{modes:08X}: no cyclic synchronous torque (bit 9)",
                "the driver needs CST (mode 10); check the drive's firmware or licence",
            )
    except DriverError as exc:
        yield _fail("0x6502 supported modes", f"not read: {exc}", "the drive must have 0x6502")
    try:
        rated = read(ds.OD_RATED_TORQUE)
    except DriverError as exc:
        yield _fail("0x6076 rated torque", f"not read: {exc}", "the drive must have 0x6076")
    else:
        yield check_rated_torque(rated, cfg.controller.torque_limit_nm)
    if d.position_source != "drive":
        yield _pass("0x6064 start position", "not read: the position comes from the encoder")
        return
    try:
        pos = sdo.read(ds.OD_POSITION_ACTUAL, 0, co.DT_INTEGER32)
    except DriverError as exc:
        yield _fail("0x6064 start position", f"not read: {exc}", "the drive must have 0x6064")
    else:
        yield check_start_position(int(pos), cfg)


#: Commands are per mille of 0x6076; fewer steps than this up to the torque limit is too coarse.
MIN_TORQUE_STEPS = 100


def check_rated_torque(rated_mnm: int, limit_nm: float) -> Check:
    """0x6076 [mNm] against controller.torque_limit_nm: the limit must fit 0x6072 (UINT16
    per mille) and the per-mille step must resolve it."""
    name = "0x6076 rated torque"
    fix = "check 0x6076 in the drive's parameters (mNm) and controller.torque_limit_nm"
    if rated_mnm in (0, 0xFFFFFFFF):
        return _fail(name, f"{rated_mnm} mNm: not a torque", fix)
    rated_nm = rated_mnm / 1000.0
    step_nm = rated_nm / 1000.0
    max_pm = limit_nm / rated_nm * 1000.0
    if max_pm > 0xFFFF:
        return _fail(
            name,
            f"{rated_nm:g} Nm: the limit {limit_nm:g} Nm is {max_pm:.0f} per mille, "
            "over 0x6072's 65535",
            fix,
        )
    steps = limit_nm / step_nm
    if steps < MIN_TORQUE_STEPS:
        return _fail(
            name,
            f"{rated_nm:g} Nm: a command step of {step_nm * 1000:g} mNm resolves the "
            f"{limit_nm:g} Nm limit in only {steps:.0f} steps",
            fix,
        )
    return _pass(
        name,
        f"{rated_nm:g} Nm: limit {limit_nm:g} Nm = {max_pm:.0f} per mille, "
        f"step {step_nm * 1000:g} mNm",
    )


def check_start_position(counts: int, cfg: Config) -> Check:
    """Where the arm is (0x6064 [counts]) against the soft limit and q_ref at the start.

    The firmware takes the first reading as the absolute position, so this is the
    q of the first tick.
    """
    name = "0x6064 start position"
    q = counts * 2.0 * math.pi / cfg.encoder.counts_per_rev
    soft = cfg.controller.soft_limit_rad
    ref = cfg.reference.offset_rad
    where = f"{counts} counts = {q:+.4f} rad"
    if abs(q) > soft:
        return _fail(
            name,
            f"{where}, beyond controller.soft_limit_rad {soft:g}: the first tick faults",
            "move the arm inside the soft limit, or home the drive so 0x6064 = 0 where it rests",
        )
    if abs(ref - q) > START_MOVE_WARN_RAD:
        return _warn(
            name,
            f"{where}; q_ref starts at {ref:+.4f} rad: the arm moves {abs(ref - q):.3f} rad "
            "at once",
            f"for a first run set reference.offset_rad={q:.4f} (hold where it is)",
        )
    return _pass(name, f"{where}, within {abs(ref - q):.4f} rad of q_ref, inside +-{soft:g} rad")


# --------------------------------------------------------------------------- all


@dataclass
class Report:
    checks: list[Check] = field(default_factory=list)

    @property
    def failed(self) -> bool:
        return any(c.status is Status.FAIL for c in self.checks)

    def counts(self) -> dict[str, int]:
        return {s.value: sum(c.status is s for c in self.checks) for s in Status}

    def to_json(self) -> dict[str, object]:
        return {
            "ok": not self.failed,
            "counts": self.counts(),
            "checks": [c.to_json() for c in self.checks],
        }

    def format(self) -> str:
        lines = []
        for c in self.checks:
            lines.append(f"{c.status.value}  {c.name}: {c.why}")
            if c.fix:
                lines.append(f"      fix: {c.fix}")
        n = self.counts()
        lines.append(f"{n['PASS']} pass, {n['WARN']} warn, {n['FAIL']} fail")
        return "\n".join(lines)


def run_doctor(
    cfg: Config,
    host: Host | None = None,
    *,
    probe: bool = False,
    open_bus: Callable[[Config], can.BusABC] | None = None,
) -> Report:
    """Every check for ``cfg``. ``open_bus`` (the CLI gives rt_ctrl.app.open_can_bus) opens
    the bus to see that python-can can; with ``probe`` the drive is read by SDO and the
    driver's PDO objects are checked in ``driver.eds``."""
    host = host or Host()
    rep = Report()
    add = rep.checks.append
    add(check_kernel(host))
    add(check_rtprio(host, cfg))
    add(check_memlock(host, cfg))
    add(check_governor(host))
    add(check_smt(host))
    add(check_isolation(host, cfg))
    add(check_rt_settings(cfg))
    transport = list(check_transport(host, cfg))
    rep.checks.extend(transport)
    if cfg.driver.kind != "cia402":
        return rep
    bus: can.BusABC | None = None
    if any(c.status is Status.FAIL for c in transport):
        add(_fail("python-can bus", "not opened: a device check above failed", "fix that first"))
    elif open_bus is not None:
        check, bus = check_open_bus(cfg, open_bus)
        add(check)
    try:
        if probe:
            if bus is not None:
                rep.checks.extend(probe_drive(bus, cfg))
            else:
                add(_fail("drive answers SDO", "not probed: no bus", "fix the bus first"))
            rep.checks.extend(check_eds(cfg.driver.eds or default_eds()))
    finally:
        if bus is not None:
            bus.shutdown()
    return rep
