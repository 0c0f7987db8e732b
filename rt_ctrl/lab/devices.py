"""The devices of a run configuration, for ``rt-ctrl doctor``: ports, the CAN bus, the drive.

The slcan tty and the encoder port are checked as the configuration gives them,
a socketcan interface through /sys and ``ip -details -json link show``;
:func:`probe_drive` reads the drive's identity objects by SDO and checks the
driver's PDO objects against the drive's EDS, without enabling it.
"""

from __future__ import annotations

import configparser
import json
import math
import os
from collections.abc import Callable, Iterator

import can

from rt_ctrl import configs
from rt_ctrl.config import Config
from rt_ctrl.config.checks import protections
from rt_ctrl.drivers import canopen_codec as co
from rt_ctrl.drivers import cia402 as ds
from rt_ctrl.drivers import sdo_codec
from rt_ctrl.drivers.rundir import resolve
from rt_ctrl.drivers.sdo_client import SdoClient
from rt_ctrl.errors import DriverError, RtCtrlError
from rt_ctrl.lab.host import (
    ARPHRD_CAN,
    MAX_LATENCY_TIMER_MS,
    MIN_TXQUEUELEN,
    START_MOVE_WARN_RAD,
    Check,
    Host,
    _fail,
    _pass,
    _warn,
)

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
        yield from check_tty(host, "CAN (slcan)", resolve(d.can.channel))
    else:
        yield _pass("CAN interface", f"{d.can.interface}: checked by opening it")
    if d.position_source == "encoder":
        yield from check_tty(host, "encoder", resolve(d.encoder.port))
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
_EDS_BITS = {
    sdo_codec.DT_BOOLEAN: 1,
    sdo_codec.DT_INTEGER8: 8,
    sdo_codec.DT_INTEGER16: 16,
    sdo_codec.DT_INTEGER32: 32,
    sdo_codec.DT_UNSIGNED8: 8,
    sdo_codec.DT_UNSIGNED16: 16,
    sdo_codec.DT_UNSIGNED32: 32,
}


def default_eds() -> str:
    return str(configs.path("drive.eds"))


def mapped_objects(cycle_counter_object: int = 0) -> dict[str, list[co.PdoEntry]]:
    """The driver's PDO layouts: name -> entries. Without a cycle counter every
    ``*_LAYOUT`` of canopen_codec; with one (safety.cycle_counter_object), TPDO1 and TPDO2
    as :func:`~rt_ctrl.drivers.canopen_codec.tagged_layouts` maps them."""
    out = {
        name: list(v.entries)
        for name, v in sorted(vars(co).items())
        if name.endswith("_LAYOUT") and isinstance(v, co.PdoLayout)
    }
    if cycle_counter_object:
        t1, t2 = co.tagged_layouts(cycle_counter_object)
        out["TPDO1_LAYOUT"], out["TPDO2_LAYOUT"] = list(t1.entries), list(t2.entries)
    return out


def check_eds(eds_path: str, cycle_counter_object: int = 0) -> Iterator[Check]:
    """The objects the driver maps exist in the EDS, are mappable, and have the right width
    (with a cycle counter: the counter object too, and the SYNC counter 0x1019)."""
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
    if cycle_counter_object and f"{ds.OD_SYNC_COUNTER_OVERFLOW:04X}" not in sections:
        problems.append("0x1019 (SYNC counter overflow) missing: no SYNC counter")
    for layout, entries in mapped_objects(cycle_counter_object).items():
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
            "this drive's EDS, or change the mapping (docs/protocol.md); a drive without a "
            "cycle counter object: safety.cycle_counter_object: 0",
        )
    else:
        yield _pass(name, f"{os.path.basename(eds_path)} ({product}): all {n} mapped objects fit")


def check_protections(cfg: Config) -> Iterator[Check]:
    """What guards a run with this configuration, and what it lacks (WARN where a
    protection is absent): the second opinion on the position, the cycle counter, the
    supervision's blind window, the torque-off bound after a controller death."""
    p = protections(cfg)
    pos = str(p["position_check"])
    if pos.startswith("absent"):
        yield _warn(
            "second opinion on the position", pos,
            "with driver.position_source: encoder the serial encoder is checked against the "
            "drive's 0x6064 every tick (docs/faults.md)",
        )  # fmt: skip
    else:
        yield _pass("second opinion on the position", pos)
    counter = str(p["cycle_counter"])
    if counter.startswith("absent"):
        yield _warn(
            "freshness (cycle counter)", counter,
            "map the drive's SYNC counter object: safety.cycle_counter_object (docs/protocol.md)",
        )  # fmt: skip
    else:
        yield _pass("freshness (cycle counter)", counter)
    window, dl = p["supervision_window_ms"], p["drive_deadline_ms"]
    if window is None:
        yield _warn(
            "supervision window", "the drive objects are not read back (supervision_poll_ms 0)",
            "set driver.supervision_poll_ms (docs/faults.md)",
        )  # fmt: skip
    else:
        yield _pass(
            "supervision window",
            f"0x6076, 0x6007, 0x1400 sub 5, 0x1016 sub 1 each read back within {window:g} ms, "
            f"inside the drive's own deadline of {dl:g} ms",
        )
    bound, travel = p["torque_off_after_death_ms"], p["coast_travel_rad"]
    if bound is not None and travel is not None:
        yield _pass(
            "torque off after a controller death",
            f"within {bound:g} ms (the drive's deadline and a period); the arm travels at "
            f"most {travel:.3g} rad in that time",
        )


def probe_drive(bus: can.BusABC, cfg: Config) -> Iterator[Check]:
    """SDO reads of 0x1000, 0x6502 and 0x6076; nothing is written, the drive stays disabled."""
    d = cfg.driver
    sdo = SdoClient(bus, d.node_id, d.sdo_timeout_s)
    nid = d.node_id

    def read(index: int) -> int:
        value = sdo.read(index, 0, sdo_codec.DT_UNSIGNED32)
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
    if dev & 0xFFFF != ds.PROFILE_402:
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
        pos = sdo.read(ds.OD_POSITION_ACTUAL, 0, sdo_codec.DT_INTEGER32)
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
